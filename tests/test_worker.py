"""The run's worker: a served stage command behaves as its own process would (outputs, exit status,
traceback, umask, resource limits), what a fork cannot reproduce runs in a process of its own (start-up
variables, an address-space limit, code edited on disk), the socket's folder is private and a new run
removes what killed runs left, and a job killed from outside takes its child with it."""

from __future__ import annotations

import io
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import time

import pytest
from allanflow.contracts import QC
from allanflow.runtime import job_client, worker
from allanflow.stats.fit import write_failed

SETTINGS = {
    "session": "s1",
    "sensor_id": "mpu",
    "export": {},
    "rostopic": "/imu0",
    "sensor": {"format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250},
}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A running worker: (its socket, its log, its process id, its folder)."""
    folder = tmp_path_factory.mktemp("worker")
    with pytest.MonkeyPatch.context() as patch:
        patch.delenv(worker.ENV, raising=False)  # start() sets it for the jobs; restored at the end
        started = worker.start(str(folder / "worker.log"))
        path = os.environ[worker.ENV]
        deadline = time.monotonic() + 120
        while not os.path.exists(path) and time.monotonic() < deadline and started.process.poll() is None:
            time.sleep(0.2)
        assert os.path.exists(path), "the worker did not come up"
        yield path, folder / "worker.log", started.process.pid, started.folder
        worker.stop(started)
    assert not os.path.exists(path) and not os.path.exists(started.folder)


def allanflow(
    args: list[str], cwd, socket_path: str | None, executable="allanflow", extra_env=None, **kwargs
) -> subprocess.Popen:
    # the BLAS thread counts as Snakemake sets them for a job of one thread (as the worker has them)
    env = {k: v for k, v in os.environ.items() if k != worker.ENV} | dict.fromkeys(worker.BLAS_THREADS, "1")
    env |= extra_env or {}
    if socket_path:
        env[worker.ENV] = socket_path
    return subprocess.Popen(
        [executable, *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs
    )


def export_args(folder) -> list[str]:
    write_failed(SETTINGS, "no Allan deviation to fit", str(folder / "noise.json"))
    QC.failed("s1", "mpu", "no Allan deviation to fit", stage="allan").write(folder / "qc.json")
    return ["export", "--noise=noise.json", "--qc=qc.json", f"--settings={json.dumps(SETTINGS)}", "--out-dir=."]


def log_lines(log) -> list[str]:
    return log.read_text().splitlines() if log.exists() else []


def wait_for_line(log, count: int) -> list[str]:
    deadline = time.monotonic() + 30
    while len(log_lines(log)) < count and time.monotonic() < deadline:
        time.sleep(0.1)
    return log_lines(log)


def test_a_served_command_writes_what_its_own_process_writes(served, tmp_path):
    path, log, _, _ = served
    results = {}
    for name, socket_path in (("alone", None), ("served", path)):
        folder = tmp_path / name
        folder.mkdir()
        before = len(log_lines(log))
        job = allanflow(export_args(folder), folder, socket_path)
        out, err = job.communicate(timeout=120)
        assert job.returncode == 0, err
        files = {p.name: p.read_bytes() for p in sorted(folder.iterdir())}
        results[name] = (files, err)
        served_lines = wait_for_line(log, before + 1)[before:] if socket_path else []
        assert len(served_lines) == (1 if socket_path else 0)
    assert results["served"] == results["alone"]
    assert results["served"][1].startswith("INFO allanflow: export:")


def test_a_bug_in_a_served_job_fails_it_with_its_traceback(served, tmp_path):
    path, log, _, _ = served
    before = len(log_lines(log))
    args = [*export_args(tmp_path)[:1], "--noise=missing.json", *export_args(tmp_path)[2:]]
    job = allanflow(args, tmp_path, path)
    _, err = job.communicate(timeout=120)
    assert job.returncode == 1
    assert "Traceback" in err and "FileNotFoundError" in err and "not a problem of the input" in err
    assert "\texit 1\t" in wait_for_line(log, before + 1)[-1]


def test_without_a_worker_the_command_runs_in_its_own_process(tmp_path):
    job = allanflow(export_args(tmp_path), tmp_path, str(tmp_path / "no-such-socket"))
    _, err = job.communicate(timeout=120)
    assert job.returncode == 0, err
    assert (tmp_path / "kalibr_imu.yaml").is_file()


def test_a_worker_of_another_package_refuses_the_job(served):
    path, log, _, _ = served
    before = len(log_lines(log))
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.connect(path)
        request = {"argv": ["export"], "cwd": "/", "env": {}, "identity": "another package"}
        socket.send_fds(sock, [job_client.frame(request)], [0, 1, 2])
        assert "refused" in job_client.read_frame(sock)
    assert "refused" in wait_for_line(log, before + 1)[-1]  # logged before the next test counts lines


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_a_job_stopped_from_outside_stops_its_child(served, tmp_path, how):
    path, log, pid, _ = served
    fifo = tmp_path / "inputs.json"
    os.mkfifo(fifo)  # the comparison blocks opening it: a job that runs until it is stopped
    before = len(log_lines(log))
    job = allanflow(["compare", f"--inputs={fifo}", "--html=c.html", "--csv=c.csv"], tmp_path, path)
    children = f"/proc/{pid}/task/{pid}/children"
    deadline = time.monotonic() + 60
    while not open(children).read().split() and time.monotonic() < deadline:
        time.sleep(0.1)  # until the worker has forked the job's child
    assert open(children).read().split()
    time.sleep(2.0)  # and the job's process has its pid to pass signals on to (a loaded machine is slow)
    job.send_signal(how)
    job.communicate(timeout=60)
    assert job.returncode != 0
    (line,) = wait_for_line(log, before + 1)[before:]
    assert line.startswith("compare") and f"\texit -{int(signal.SIGTERM)}\t" in line


def served_once(served, tmp_path, name: str, socket_path: str | None, **kwargs) -> tuple[subprocess.Popen, str, list]:
    """An export job run with the worker (or without: ``socket_path`` None): the job, its stderr, and the
    worker's log lines it added."""
    _, log, _, _ = served
    folder = tmp_path / name
    folder.mkdir()
    before = len(log_lines(log))
    job = allanflow(export_args(folder), folder, socket_path, **kwargs)
    _, err = job.communicate(timeout=120)
    added = wait_for_line(log, before + 1)[before:] if socket_path else []
    return job, err, added


def test_the_console_script_asks_the_worker_before_importing_anything_heavy():
    def modules(imports: str) -> set[str]:
        code = f"import sys{imports}; print(' '.join(sys.modules))"
        loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        return {m.split(".")[0] for m in loaded.split()}

    interpreter = modules("")  # what the interpreter's site itself loads (.pth files)
    client = modules(", allanflow.cli, allanflow.runtime.job_client") - interpreter
    assert {m for m in client if m not in sys.stdlib_module_names} == {"allanflow"}
    # nor the standard library's heavier modules, which only a job running in its own process needs
    assert not client & {"logging", "threading", "dataclasses", "inspect", "traceback"}


def test_a_served_job_writes_its_files_with_the_jobs_umask(served, tmp_path):
    path, *_ = served
    modes = {}
    for name, socket_path in (("alone", None), ("served", path)):
        job, err, added = served_once(served, tmp_path, name, socket_path, preexec_fn=lambda: os.umask(0o077))
        assert job.returncode == 0, err
        assert len(added) == (1 if socket_path else 0) and all("\texit 0\t" in line for line in added)
        written = [p for p in (tmp_path / name).iterdir() if p.name not in ("noise.json", "qc.json")]
        modes[name] = {p.name: p.stat().st_mode & 0o777 for p in written}
    assert modes["served"] == modes["alone"] and set(modes["served"].values()) == {0o600}


def test_a_served_job_fails_at_the_jobs_file_size_limit(served, tmp_path):
    path, *_ = served

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (40, 40))  # bytes: less than each export needs (79 and up)

    results = {}
    for name, socket_path in (("alone", None), ("served", path)):
        job, err, added = served_once(served, tmp_path, name, socket_path, preexec_fn=limited)
        results[name] = job.returncode
        assert "File too large" in err, err[-2000:]
        assert len(added) == (1 if socket_path else 0) and all("\texit 1\t" in line for line in added)
    assert results == {"alone": 1, "served": 1}


def test_a_job_with_an_address_space_limit_runs_in_its_own_process(served, tmp_path):
    path, *_ = served

    def limited():
        resource.setrlimit(resource.RLIMIT_AS, (16 << 30, 16 << 30))

    job, err, added = served_once(served, tmp_path, "as", path, preexec_fn=limited)
    assert job.returncode == 0, err
    assert added == ["export\t\trefused: RLIMIT_AS differs from the worker's (a fork cannot take it on)"]


STARTUP_VALUES = {
    "PYTHONPATH": "elsewhere",
    "PYTHONIOENCODING": "latin-1",
    "OMP_NUM_THREADS": "2",
    "NUMBA_NUM_THREADS": "2",
    "LD_PRELOAD": "libm.so.6",  # a library the interpreter loads anyway: the job's own process runs as ever
    "GLIBC_TUNABLES": "glibc.malloc.arena_max=2",
    "MALLOC_ARENA_MAX": "2",
}


@pytest.mark.parametrize("name", list(STARTUP_VALUES))
def test_a_job_with_other_start_up_variables_runs_in_its_own_process(served, tmp_path, name):
    path, *_ = served
    value = str(tmp_path / STARTUP_VALUES[name]) if name == "PYTHONPATH" else STARTUP_VALUES[name]
    job, err, added = served_once(served, tmp_path, "env", path, extra_env={name: value})
    assert job.returncode == 0, err
    assert added == [f"export\t\trefused: variables read at start-up differ: {name}"]


def test_a_worker_refuses_every_job_once_its_package_changed_on_disk():
    own = job_client.process_state()
    warm = worker.Warm(worker.identity(), worker.startup_variables(os.environ), worker.code_version(), own)
    request = {"identity": worker.identity(), **own}
    assert worker.refusal(request, warm) is None
    edited = {**warm.code}
    first = next(iter(edited))
    edited[first] = [edited[first][0], edited[first][1] - 1]  # as if the file was saved after the imports
    stale = worker.Warm(warm.identity, warm.variables, edited, own)
    assert worker.refusal(request, stale) == "the package's files changed on disk since the worker loaded them"


def state_with_other_groups() -> dict:
    """process_state() of a forked child that dropped its supplementary groups and took group 12345 (as
    `setpriv --regid=12345 --clear-groups` does)."""
    import json

    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never back into pytest
        try:
            os.close(read)
            os.setgroups([])
            os.setresgid(12345, 12345, 12345)
            os.write(write, json.dumps(job_client.process_state()).encode())
        finally:
            os._exit(0)
    os.close(write)
    with os.fdopen(read) as pipe:
        state = json.loads(pipe.read())
    os.waitpid(pid, 0)
    return state


@pytest.mark.skipif(os.geteuid() != 0, reason="changing one's group ids needs root")
def test_a_job_with_other_group_ids_is_refused_as_a_fork_cannot_take_them_on():
    own = job_client.process_state()
    warm = worker.Warm(worker.identity(), worker.startup_variables(os.environ), worker.code_version(), own)
    request = {"identity": worker.identity(), **own, "credentials": state_with_other_groups()["credentials"]}
    differing = "gid, groups" if os.getgroups() else "gid"  # the child has no supplementary group left
    assert worker.refusal(request, warm) == f"its {differing} differ from the worker's (a fork cannot take them on)"


def test_the_credentials_hold_what_a_process_may_do_beyond_its_user():
    credentials = job_client.process_state()["credentials"]
    assert credentials["gid"] == os.getegid() and credentials["groups"] == sorted(os.getgroups())
    if os.path.exists("/proc/self/status"):
        assert any(line.startswith("CapEff") for line in credentials["privileges"])
        assert credentials["ns_mnt"].startswith("mnt:[")


def test_the_socket_folder_prefers_the_users_runtime_folder(short_tmp_path, monkeypatch):
    runtime = short_tmp_path / "runtime"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    assert worker.socket_base() == str(runtime)
    runtime.chmod(0o755)  # not private: the temporary folder instead
    monkeypatch.setattr("tempfile.tempdir", None)
    monkeypatch.setenv("TMPDIR", str(short_tmp_path))
    assert worker.socket_base() == str(short_tmp_path)


def test_a_world_writable_temporary_folder_without_the_sticky_bit_gets_no_worker(tmp_path, short_tmp_path, monkeypatch):
    shared = short_tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(shared))
    monkeypatch.setattr("tempfile.tempdir", None)
    assert worker.socket_base() is None
    assert worker.start(str(tmp_path / "worker.log")) is None and not list(shared.iterdir())
    shared.chmod(0o1777)  # sticky: no other user can replace this user's folder
    monkeypatch.setattr("tempfile.tempdir", None)
    assert worker.socket_base() == str(shared)


def test_a_job_connects_only_to_a_socket_in_a_private_folder_of_its_user(served, tmp_path):
    path, *_ = served
    assert job_client.private_socket(path)
    folder = tmp_path / "open"
    folder.mkdir(mode=0o755)
    folder.chmod(0o755)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(folder / "socket"))
    try:
        assert not job_client.private_socket(str(folder / "socket"))
        folder.chmod(0o700)
        assert job_client.private_socket(str(folder / "socket"))
    finally:
        listener.close()


def test_a_new_run_removes_the_folders_that_killed_runs_left(tmp_path):
    gone = subprocess.Popen(["true"])
    gone.wait()
    folders = {}
    for name, pid in (("dead", gone.pid), ("alive", os.getpid())):
        folders[name] = tmp_path / f"{worker.FOLDER_PREFIX}{name}"
        folders[name].mkdir(mode=0o700)
        (folders[name] / "run.pid").write_text(str(pid))
    other = tmp_path / f"{worker.FOLDER_PREFIX}other"
    other.mkdir(mode=0o700)
    (other / "run.pid").write_text(str(gone.pid))
    if os.geteuid() == 0:
        os.chown(other, 65534, 65534)  # another user's: never touched
    else:
        other.chmod(0o750)  # not a private folder of this user: never touched
    assert worker.remove_stale_folders(str(tmp_path)) == [str(folders["dead"])]
    assert folders["alive"].is_dir() and other.is_dir() and not folders["dead"].exists()


def test_a_stopped_worker_leaves_no_folder(tmp_path, short_tmp_path, monkeypatch):
    runtime = short_tmp_path / "runtime"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    monkeypatch.delenv(worker.ENV, raising=False)
    started = worker.start(str(tmp_path / "worker.log"))
    assert started is not None and started.folder.startswith(str(runtime))
    worker.stop(started)
    assert not list(runtime.iterdir())


@pytest.mark.slow
def test_a_worker_whose_run_is_killed_removes_its_folder(tmp_path, short_tmp_path):
    runtime = short_tmp_path / "runtime"
    runtime.mkdir(mode=0o700)
    env = {k: v for k, v in os.environ.items() if k != worker.ENV} | {"XDG_RUNTIME_DIR": str(runtime)}
    code = (
        "import sys, time; from allanflow.runtime import worker; "
        "print(worker.start(sys.argv[1]).folder, flush=True); time.sleep(600)"
    )
    run = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path / "worker.log")], env=env, stdout=subprocess.PIPE, text=True
    )
    folder = run.stdout.readline().strip()
    assert folder.startswith(str(runtime)) and os.path.isdir(folder)
    run.kill()  # as kill -9 of Snakemake: no handler of the run's end
    run.wait()
    deadline = time.monotonic() + 120
    while os.path.exists(folder) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not os.path.exists(folder)


def test_a_malformed_request_is_refused_and_the_worker_goes_on(served, tmp_path):
    path, log, _, _ = served
    before = len(log_lines(log))
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.connect(path)
        request = {"argv": ["export"], "identity": worker.identity()}  # no environment, limits, umask...
        socket.send_fds(sock, [job_client.frame(request)], [0, 1, 2])
        assert job_client.read_frame(sock) == {"refused": "a malformed request"}
    assert wait_for_line(log, before + 1)[before:] == ["export\t\trefused: a malformed request"]
    job, err, added = served_once(served, tmp_path, "after", path)
    assert job.returncode == 0 and "\texit 0\t" in added[0], err


def test_a_cluster_jobs_snakemake_starts_a_worker_only_where_it_pays_and_none_serves_yet(tmp_path):
    group = [
        "python",
        "-m",
        "snakemake",
        "--target-jobs",
        "'ingest:session=s00'",
        "'checks:session=s00'",
        "'trim:session=s00'",
        "'allan:session=s00'",
        "--cores",
        "all",
        "--mode",
        "remote",
    ]
    single = ["python", "-m", "snakemake", "--target-jobs", "'compare:'", "--mode", "remote"]
    assert worker.target_jobs(group) == 4 and worker.target_jobs(single) == 1 and worker.target_jobs([]) == 0
    assert worker.wanted_in_job(True, None, group, {})
    assert not worker.wanted_in_job(True, None, single, {})  # one stage: its own process is cheaper
    assert not worker.wanted_in_job(False, None, group, {})  # not inside a cluster job
    assert not worker.wanted_in_job(True, "conda", group, {})
    assert not worker.wanted_in_job(True, None, group, {worker.ENV: "off"})
    folder = tmp_path / "enclosing"
    folder.mkdir(mode=0o700)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as listener:
        listener.bind(str(folder / "socket"))
        # the member Snakemake of a group job: the group's worker serves its jobs already
        assert not worker.wanted_in_job(True, None, group, {worker.ENV: str(folder / "socket")})
    # a socket path that is no private socket (a stale value): this Snakemake starts its own
    assert worker.wanted_in_job(True, None, group, {worker.ENV: str(tmp_path / "gone")})


def test_a_cluster_job_logs_to_a_file_of_its_own_with_each_snakemakes_cpu(tmp_path):
    assert worker.job_log_path({"SLURM_JOB_ID": "41"}) == "results/logs/jobs/41.log"
    assert worker.job_log_path({}).startswith(f"results/logs/jobs/{socket.gethostname()}.")
    log = tmp_path / "jobs" / "41.log"
    worker.end_in_job([], str(log), {"SLURM_STEP_ID": "3"})  # no worker: the member Snakemake
    worker.end_in_job([], str(log), {})
    lines = log.read_text().splitlines()
    assert [line.split("\t")[:2] for line in lines] == [["snakemake", "3"], ["snakemake", ""]]
    usage = resource.getrusage(resource.RUSAGE_SELF)
    assert 0 < float(lines[0].split("\t")[2].split()[1]) >= usage.ru_utime * 0.5


def test_a_worker_folder_of_a_run_on_another_node_is_never_removed(tmp_path):
    gone = subprocess.Popen(["true"])
    gone.wait()
    elsewhere, here = tmp_path / f"{worker.FOLDER_PREFIX}elsewhere", tmp_path / f"{worker.FOLDER_PREFIX}here"
    for folder, host in ((elsewhere, "another-node"), (here, socket.gethostname())):
        folder.mkdir(mode=0o700)
        (folder / "run.host").write_text(host)
        (folder / "run.pid").write_text(str(gone.pid))  # a shared temporary folder: a pid of its node
    assert worker.remove_stale_folders(str(tmp_path)) == [str(here)]
    assert elsewhere.is_dir()


OTHER_UID = 65534  # nobody
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="makes files and processes of another user")


def no_worker_with_temporary_folder(folder, tmp_path, monkeypatch) -> str:
    """With ``folder`` as the temporary folder (and no XDG_RUNTIME_DIR): asserts that no worker starts
    there and nothing is made in it; returns the worker log's line saying why."""
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr("tempfile.tempdir", None)
    before = sorted(folder.iterdir())
    assert worker.socket_base() is None
    log = tmp_path / "logs" / "worker.log"
    assert worker.start(str(log)) is None and sorted(folder.iterdir()) == before
    (line,) = log_lines(log)
    assert line.startswith("worker\t\trefused: no safe folder for its socket (")
    return line


def test_a_group_writable_temporary_folder_without_the_sticky_bit_gets_no_worker(tmp_path, monkeypatch):
    shared = tmp_path / "group"
    shared.mkdir()
    shared.chmod(0o2770)  # shared by a group (setgid), whose members could rename this user's folder
    line = no_worker_with_temporary_folder(shared, tmp_path, monkeypatch)
    assert f"{shared} is writable by other users without the sticky bit" in line


def test_a_private_folder_inside_a_group_writable_one_gets_no_worker(tmp_path, monkeypatch):
    shared = tmp_path / "group"
    shared.mkdir()
    shared.chmod(0o2770)
    inner = shared / "mine"
    inner.mkdir(mode=0o700)  # private, but a member of the group could rename it and put another there
    line = no_worker_with_temporary_folder(inner, tmp_path, monkeypatch)
    assert f"{shared} is writable by other users without the sticky bit" in line
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(inner))  # not the runtime folder either
    assert worker.socket_base() is None


@needs_root
@pytest.mark.parametrize("mode", [0o1777, 0o755])
def test_a_temporary_folder_of_another_user_gets_no_worker(tmp_path, monkeypatch, mode):
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    theirs.chmod(mode)
    os.chown(theirs, OTHER_UID, OTHER_UID)  # its owner may remove or rename anything in it, sticky or not
    line = no_worker_with_temporary_folder(theirs, tmp_path, monkeypatch)
    assert f"{theirs} belongs to another user (uid {OTHER_UID})" in line


def test_a_sticky_temporary_folder_of_root_or_this_user_is_used(short_tmp_path, monkeypatch):
    shared = short_tmp_path / "sticky"
    shared.mkdir()
    shared.chmod(0o1770)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(shared))
    monkeypatch.setattr("tempfile.tempdir", None)
    assert worker.replaceable_by(str(shared)) is None and worker.socket_base() == str(shared)


def test_a_folder_too_deep_for_a_sockets_path_is_passed_over(tmp_path, short_tmp_path, monkeypatch):
    room = worker.SOCKET_BASE_BYTES - len(str(short_tmp_path)) - 1  # a name's bytes in short_tmp_path
    if room < 2:
        pytest.skip(f"the temporary folder {short_tmp_path} is too deep for this test")
    fits, deep = short_tmp_path / ("d" * room), short_tmp_path / ("d" * (room + 1))  # 73 bytes, 74
    fits.mkdir(mode=0o700)
    deep.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(deep))
    monkeypatch.setenv("TMPDIR", str(fits))
    monkeypatch.setattr("tempfile.tempdir", None)
    assert worker.socket_base() == str(fits)  # the runtime folder is too deep: the temporary one
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(fits))
    monkeypatch.setenv("TMPDIR", str(short_tmp_path))
    monkeypatch.setattr("tempfile.tempdir", None)
    assert worker.socket_base() == str(fits)  # 73 bytes: the runtime folder itself
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    line = no_worker_with_temporary_folder(deep, tmp_path, monkeypatch)
    assert f"({deep}: a path of {worker.SOCKET_BASE_BYTES + 1} bytes, too long for a socket's (at most 73))" in line
    monkeypatch.delenv(worker.ENV, raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(fits))
    started = worker.start(str(tmp_path / "worker.log"))  # the socket bound at a path of 107 bytes
    try:
        assert started is not None and job_client.private_socket(os.environ[worker.ENV])
    finally:
        worker.stop(started)


def test_a_worker_that_cannot_listen_at_its_path_says_so_and_serves_nothing(tmp_path):
    folder = tmp_path / ("d" * 100)
    folder.mkdir(mode=0o700)
    log = tmp_path / "worker.log"
    done = subprocess.run(
        ["allanflow", "worker", f"--socket={folder / 'socket'}", f"--log={log}"], capture_output=True, text=True
    )
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    (line,) = log_lines(log)
    assert line.startswith(f"worker\t\trefused: it cannot listen at {folder / 'socket'} (")


def start_worker_process(socket_path, log, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        ["allanflow", "worker", f"--socket={socket_path}", f"--log={log}"],
        env={k: v for k, v in os.environ.items() if k != worker.ENV},
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def test_the_workers_socket_is_0600_whatever_the_umask(tmp_path):
    folder = tmp_path / "w"
    folder.mkdir(mode=0o700)
    path = folder / "socket"
    process = start_worker_process(path, tmp_path / "worker.log", preexec_fn=lambda: os.umask(0))
    try:
        deadline = time.monotonic() + 60
        while not path.exists() and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert path.is_socket() and path.stat().st_mode & 0o777 == 0o600
    finally:
        process.terminate()
        process.wait(timeout=60)


def folder_of_another_kind(tmp_path, kind: str):
    folder = tmp_path / kind
    if kind == "link":  # a symbolic link to a private folder of this user
        (tmp_path / "target").mkdir(mode=0o700)
        folder.symlink_to(tmp_path / "target")
    else:
        folder.mkdir(mode=0o700)
        if kind == "open":
            folder.chmod(0o755)
        else:
            os.chown(folder, OTHER_UID, OTHER_UID)
    return folder


@pytest.mark.parametrize("kind", ["open", "link", pytest.param("theirs", marks=needs_root)])
def test_a_worker_serves_only_from_a_private_folder_of_its_own(tmp_path, kind):
    folder = folder_of_another_kind(tmp_path, kind)
    log = tmp_path / "worker.log"
    process = start_worker_process(folder / "socket", log)
    try:
        _, err = process.communicate(timeout=60)  # a worker that serves runs until its parent ends
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert not list(folder.iterdir())
    assert log_lines(log) == [
        f"worker\t\trefused: its folder {folder} is not a real folder of this user with mode 0700: "
        "it serves no job, each runs in its own process"
    ]


def as_other_user(action) -> int:
    """Fork a child that becomes user OTHER_UID and exits with ``action()``'s status (2 on an error)."""
    pid = os.fork()
    if pid == 0:
        code = 2
        try:
            os.setgroups([])
            os.setresgid(OTHER_UID, OTHER_UID, OTHER_UID)
            os.setresuid(OTHER_UID, OTHER_UID, OTHER_UID)
            code = action()
        finally:
            os._exit(code)
    return pid


def exit_status(pid: int) -> int:
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])


@needs_root
def test_a_connection_of_another_user_is_closed_and_nothing_is_served(tmp_path, monkeypatch):
    own = job_client.process_state()
    warm = worker.Warm(worker.identity(), worker.startup_variables(os.environ), worker.code_version(), own)
    monkeypatch.setattr(worker, "WARM", warm)
    request = {"argv": ["export"], "identity": worker.identity(), **own}
    assert worker.refusal(request, warm) is None  # a request the worker would serve from this user
    address = f"\0allanflow-test-{os.getpid()}-{time.monotonic_ns()}"  # abstract: any user may connect
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(address)
    listener.listen(1)

    def connect_and_ask() -> int:
        listener.close()
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(30)
            sock.connect(address)
            try:
                socket.send_fds(sock, [job_client.frame(request)], [0, 1, 2])
                answer = job_client.read_frame(sock)
            except ConnectionError:  # closed with the request unread
                answer = None
            return 0 if answer is None else 1

    served = tmp_path / "served"
    client = as_other_user(connect_and_ask)
    running, log = {}, io.StringIO()
    try:
        worker._accept(listener, running, lambda argv: served.write_text("served") and 0, log)
    finally:
        listener.close()
        assert exit_status(client) == 0
    assert running == {} and not served.exists()
    assert log.getvalue() == f"\t\trefused: a connection of another user (uid {OTHER_UID})\n"


@needs_root
def test_a_job_hands_nothing_to_a_socket_another_user_listens_on(tmp_path, monkeypatch):
    folder = tmp_path / "w"
    folder.mkdir(mode=0o700)
    path = folder / "socket"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))  # this user's socket in this user's private folder, listened on by another
    ready_read, ready_write = os.pipe()
    got_read, got_write = os.pipe()

    def listen_and_count() -> int:
        listener.listen(1)
        os.write(ready_write, b"1")
        listener.settimeout(30)
        conn, _ = listener.accept()
        os.write(got_write, str(len(conn.recv(1 << 20))).encode())
        return 0

    fake = as_other_user(listen_and_count)
    try:
        assert os.read(ready_read, 1) == b"1"
        assert job_client.private_socket(str(path))
        monkeypatch.setenv(worker.ENV, str(path))
        assert job_client.forward(["export"]) is None  # the job runs itself
    finally:
        listener.close()
        assert exit_status(fake) == 0
    assert os.read(got_read, 64) == b"0"  # the job closed the connection without a byte of its request
    for fd in (ready_read, ready_write, got_read, got_write):
        os.close(fd)
