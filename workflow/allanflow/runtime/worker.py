"""A persistent worker for local runs: the stages' imports paid once per run, not once per job.

A run of many short sessions is bound by process start-up: every job is a fresh interpreter that imports
numpy, polars, pyarrow and its stage's pandera, numba, scipy or matplotlib before its first byte of work,
about as long as the work itself. The worker (``allanflow worker``, started by the workflow's
``onstart`` handler on a local run) imports every stage once and then serves each stage command a job
runs: ``allanflow <stage> ...`` connects to it, hands over its argument list, working folder,
environment and its three standard streams, and the worker forks a child that runs the command exactly
as the process itself would (the same :func:`allanflow.cli.main`, the same files, the same exit
status, the traceback in the job's log). The child is a copy of the warm process, so a job costs its
work; it is also a separate process, so a crash, a leak or a global setting of one job never reaches
another.

The job's own process waits for the child's exit status and forwards the signals it gets (Snakemake's
SIGTERM on Ctrl-C); a child whose job process has gone (killed with SIGKILL) terminates itself. Where
no worker answers, or one that runs other code, the command runs in its own process as always: the
worker only ever saves time.

The job's side is the ordinary console script (:func:`allanflow.cli.main`, through
:mod:`allanflow.runtime.job_client`), which asks the worker before it imports anything heavy. A served job is indistinguishable from its own process: the child takes the
job's arguments, working folder, environment, umask, resource limits and niceness. What a child cannot
reproduce, the worker refuses, and the job runs in its own process: another interpreter or package, code
edited on disk since the worker loaded it, variables that Python or the stages read when they start
(PYTHON*, the thread counts of the BLAS and numba, the locale, the dynamic loader's LD_*, glibc's
GLIBC_TUNABLES and MALLOC_*), a resource limit a fork cannot take on (an address-space, data or stack
limit, or a limit above the worker's own), or other credentials than the worker's (group ids,
capabilities, mount or user namespace: :func:`credentials`).

No other user can get a job served, nor serve one. The socket (mode 0600) lives in a folder only this
user can enter (mode 0700), in ``XDG_RUNTIME_DIR`` where that is this user's alone, else in the temporary
folder where no other user can replace an entry of it or of a folder above it: each is this user's or
root's, and writable by no group or other user unless sticky (else there is no worker, and the log says
why). The worker serves only from a real folder of its own with mode 0700, before and after it binds
the socket, and only connections whose peer (SO_PEERCRED) is its own user; a job connects only to a
socket of its own user in such a folder, listened on by its own user. A run removes the folders that runs
killed before their end left behind (this user's only, whose run has gone).

On a cluster, a group job's own Snakemake starts a worker that serves the stages of all its members
(:func:`wanted_in_job`), and lives no longer than that Snakemake, so no longer than the job: it is
stopped when that Snakemake exits and ends by itself when it is killed. Not used with ``--use-conda``
or containers (the jobs' environment is not the worker's): see ``workflow/rules/worker.smk``.
"""

from __future__ import annotations

import json
import os
import resource
import select
import signal
import socket
import stat
import struct
import sys
import threading
import time
from dataclasses import dataclass

from allanflow.runtime.job_client import (
    ENV,
    PASSED_SIGNALS,
    frame,
    identity,
    owned_private_folder,
    peer_uid,
    private_socket,
    process_state,
    read_exactly,
)

# what the stage commands import, loaded before the first fork (the stages import their heavy
# dependencies inside functions, so importing the modules alone would leave most of the cost)
PRELOAD = (
    "allanflow.cli",
    "allanflow.report.summary",
    "allanflow.files",
    "allanflow.ingest.raw_logs",
    "allanflow.qc.checks",
    "allanflow.qc.trim",
    "allanflow.qc.stretches",
    "allanflow.qc.temperature",
    "allanflow.stats.allan",
    "allanflow.stats.fit",
    "allanflow.stats.simulate",
    "allanflow.stats.spectrum",
    "allanflow.export.estimators",
    "allanflow.report.session_page",
    "allanflow.report.comparison",
    "allanflow.schemas",
    "allanflow.stats.allan_kernels",
    "pyarrow.parquet",
    "pandera.backends.polars.base",  # what pandera imports at its first validation of a polars frame
    "pandera.backends.polars.builtin_checks",
    "pandera.backends.polars.checks",
    "pandera.backends.polars.components",
    "pandera.backends.polars.container",
    "pandera.backends.polars.parsers",
    "pandera.backends.register_checks",
    "scipy.optimize",
    "scipy.signal",  # the fit's spectral cross-check (Welch)
    "allanflow.runtime.config",  # the export's defaults (and jsonschema)
    "matplotlib.backends.backend_agg",
    "jinja2",
    "encodings.unicode_escape",
    "multiprocessing.synchronize",  # what numba's threading layer imports (it starts in the child)
)
# the BLAS libraries read their thread counts at load time; a job's own process gets them from
# Snakemake (the rule's threads, 1 for every stage that uses BLAS)
BLAS_THREADS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "GOTO_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
# the variables Python or the stages read when they start (a child, started long before, cannot take
# them on): a job whose values differ from the worker's runs in its own process
STARTUP_VARIABLES = (
    "PYTHON",
    "NUMBA_",
    "POLARS_",
    "OMP_",
    "OPENBLAS_",
    "MKL_",
    "GOTO_",
    "VECLIB_",
    "NUMEXPR_",
    "MPL",
    "ARROW_",
    "LANG",
    "LC_",
    "LD_",  # the dynamic loader's: LD_PRELOAD, LD_LIBRARY_PATH, LD_BIND_NOW...
    "GLIBC_TUNABLES",
    "MALLOC_",  # glibc's malloc, read at its first allocation: MALLOC_ARENA_MAX, MALLOC_PERTURB_...
)
FIXED_RLIMITS = ("RLIMIT_AS", "RLIMIT_DATA", "RLIMIT_STACK")
POLL_S = 0.5  # how often the worker looks whether the run that started it is still alive
STOP_WAIT_S = 10.0
START_WAIT_S = 30.0  # for the worker's socket to listen: an interpreter's start and the CLI's imports
REQUEST_WAIT_S = 10.0  # for a connected job's request: the worker serves one at a time


def startup_variables(env: dict[str, str]) -> dict[str, str]:
    """The variables of ``env`` that Python or the stages read when they start (STARTUP_VARIABLES)."""
    return {name: value for name, value in env.items() if name.startswith(STARTUP_VARIABLES)}


# --- the worker's side -----------------------------------------------------------------------------


def serve(path: str, run_command, log_path: str | None = None) -> None:
    """Listen on the socket at ``path``, import every stage, then fork a child per job connecting to the
    socket, until the process that started the worker ends (or on SIGTERM or SIGINT); the jobs that
    connect during the imports wait in the socket's queue. The child runs ``run_command(argv)`` (the
    CLI's own entry point, handed in so that this module needs no import of the CLI) and exits with its
    status. One line per job goes to ``log_path``: the command, its exit status, CPU seconds and peak
    RSS of its child, or why the worker refused it. The socket's folder must be this user's alone (a
    real folder of this user, mode 0700) before and after the socket is bound in it, the socket this
    user's with mode 0600, and every connection must come from this user: otherwise the worker serves
    nothing (one line in the log). At its end the worker removes its socket's folder."""
    log = open(log_path, "a", buffering=1) if log_path else None
    folder = os.path.dirname(path) or "."
    own = private_folder_id(folder)
    if own is None:
        _refuse_to_serve(log, f"its folder {folder} is not a real folder of this user with mode 0700")
        return
    try:
        listener = bind_private(path)
    except OSError as error:  # a path too long for a socket's, say
        _refuse_to_serve(log, f"it cannot listen at {path} ({error.strerror or error})")
        return
    if private_folder_id(folder) != own or not _own_private_socket(path):
        listener.close()  # the folder was swapped or opened: nothing in it is this worker's to remove
        _refuse_to_serve(log, f"its folder {folder} or its socket changed while it was bound")
        return
    for name in BLAS_THREADS:
        os.environ.setdefault(name, "1")
    parent = os.getppid()
    variables = startup_variables(os.environ)  # as the worker started (its imports set some: OMP_WAIT_POLICY)
    running: dict[int, tuple[list[str], float]] = {}
    # SIGTERM (the run's stop) or SIGINT (a Ctrl-C reaches the run's whole process group): the loop ends
    # at its next pass, not in the middle of a fork; a child's own handlers replace these (become)
    stopped: list[int] = []
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda signum, frame: stopped.append(signum))
    global WARM
    try:
        warm_up()
        WARM = Warm(identity(), variables, code_version(), process_state())
        while os.getppid() == parent and not stopped:
            ready, _, _ = select.select([listener], [], [], POLL_S)
            if ready:
                _accept(listener, running, run_command, log)
            _reap(running, log)
    finally:
        listener.close()
        ours = private_folder_id(folder) == own
        if ours and os.path.exists(path):
            os.unlink(path)
        deadline = time.monotonic() + STOP_WAIT_S  # children still running end with their jobs
        while running and time.monotonic() < deadline:
            _reap(running, log)
            time.sleep(0.05)
        if ours:
            _remove_folder(folder)


def bind_private(path: str) -> socket.socket:
    """A socket listening at ``path`` with mode 0600 whatever the umask (it is never wider, not even
    between its bind and a chmod)."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    mask = os.umask(0o177)
    try:
        listener.bind(f"{path}~")  # one character more: a socket's path has at most 107
    finally:
        os.umask(mask)
    listener.listen(64)
    os.replace(f"{path}~", path)  # the socket is there once it listens
    return listener


def private_folder_id(folder: str) -> tuple[int, int] | None:
    """The (device, inode) of ``folder`` where it is a real folder (no symbolic link) of this user with
    mode 0700, else None."""
    try:
        info = os.lstat(folder)
    except OSError:
        return None
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.geteuid() or stat.S_IMODE(info.st_mode) != 0o700:
        return None
    return info.st_dev, info.st_ino


def _own_private_socket(path: str) -> bool:
    try:
        info = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISSOCK(info.st_mode) and info.st_uid == os.geteuid() and not info.st_mode & 0o177


def _refuse_to_serve(log, why: str) -> None:
    if log:
        log.write(f"worker\t\trefused: {why}: it serves no job, each runs in its own process\n")


@dataclass(frozen=True)
class Warm:
    """What the worker's warm state was made with, which a job must share to be served."""

    identity: str
    variables: dict
    code: dict
    state: dict


WARM: Warm | None = None


def code_version() -> dict[str, list[int]]:
    """The package's files on disk (path -> size, modification time in ns): a worker whose loaded code is
    no longer what is on disk (edited during the run) refuses every job."""
    import allanflow

    root = os.path.dirname(os.path.abspath(allanflow.__file__))
    files = {}
    for folder, subfolders, names in os.walk(root):
        subfolders[:] = [name for name in subfolders if name != "__pycache__"]
        for name in names:
            info = os.stat(os.path.join(folder, name))
            files[os.path.join(folder, name)] = [info.st_size, info.st_mtime_ns]
    return files


def refusal(request: dict, warm: Warm) -> str | None:
    """Why the worker cannot serve ``request`` as the job's own process would run (None: it can)."""
    if request.get("identity") != warm.identity:
        return "another interpreter or package"
    if code_version() != warm.code:
        return "the package's files changed on disk since the worker loaded them"
    changed = sorted(set(startup_variables(request["env"]).items()) ^ set(warm.variables.items()))
    if changed:
        return f"variables read at start-up differ: {', '.join(sorted({name for name, _ in changed}))}"
    for name, (soft, hard) in request["limits"].items():
        own_soft, own_hard = warm.state["limits"].get(name, (None, None))
        if (soft, hard) == (own_soft, own_hard):
            continue
        if name in FIXED_RLIMITS:
            return f"{name} differs from the worker's (a fork cannot take it on)"
        if _above(hard, own_hard):
            return f"{name} is above the worker's"
    if request["nice"] < warm.state["nice"]:
        return "a higher priority than the worker's"
    theirs, own = request.get("credentials", {}), warm.state["credentials"]
    differing = sorted(key for key in theirs.keys() | own.keys() if theirs.get(key) != own.get(key))
    if differing:
        return f"its {', '.join(differing)} differ from the worker's (a fork cannot take them on)"
    return None


def _above(limit: int, own: int) -> bool:
    """Whether a resource limit is higher than the worker's (RLIM_INFINITY is the highest)."""
    if own == resource.RLIM_INFINITY:
        return False
    return limit == resource.RLIM_INFINITY or limit > own


def _remove_folder(folder: str) -> None:
    import shutil

    shutil.rmtree(folder, ignore_errors=True)


def warm_up() -> None:
    """Import what the stage commands use and set up numba's typing once. Nothing here may start a
    thread pool (numba's parallel kernels, polars' or pyarrow's compute): a forked child would inherit
    the pool's state without its threads; the children load the kernels from numba's cache themselves."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    from PIL import Image

    Image.init()  # the image plugins, which the first savefig loads
    from allanflow.report import session_page

    session_page.warm_up()  # the page templates compiled, the fonts found, the mathtext grammar built
    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()  # numba's typing registries: a third of a second per process
    import gc

    # the warm objects move to the collector's permanent generation: a child's collections then never
    # walk them, and so never write to (and copy) the pages the children share with this process
    gc.collect()
    gc.freeze()
    keep_freed_memory()


def keep_freed_memory() -> None:
    """Let glibc's malloc keep the memory a child frees for its next allocations (up to arrays of 32 MB)
    instead of handing it back to the kernel: a stage's numpy temporaries, each a few MB, then reuse
    pages already mapped rather than fault in fresh zeroed ones (five in six of the checks' page faults,
    an eighth of its CPU). A child's memory goes back whole when it exits. Set here, before the forks,
    so every child inherits it; without glibc (musl, macOS) nothing changes."""
    import ctypes

    m_trim_threshold, m_mmap_threshold = -1, -3  # mallopt(3)
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    libc.mallopt(m_mmap_threshold, 32 << 20)
    libc.mallopt(m_trim_threshold, 64 << 20)  # what a child may keep beyond its live memory


def _accept(listener: socket.socket, running: dict, run_command, log=None) -> None:
    conn, _ = listener.accept()
    uid = peer_uid(conn)
    if uid != os.geteuid():  # another user: nothing of the connection is read (its descriptors neither)
        conn.close()
        if log:
            log.write(f"\t\trefused: a connection of another user (uid {uid})\n")
        return
    conn.settimeout(REQUEST_WAIT_S)
    try:
        messages, fds, _, _ = socket.recv_fds(conn, 1 << 22, 3)
        request = _parse_request(conn, messages)
    except (OSError, ValueError):
        conn.close()
        return
    try:
        why = "an incomplete request" if request is None or len(fds) != 3 else refusal(request, WARM)
    except (KeyError, TypeError, ValueError, AttributeError):
        why = "a malformed request"
    if why:
        for fd in fds:
            os.close(fd)
        try:
            conn.sendall(frame({"refused": why}))
        except OSError:
            pass
        conn.close()
        if log:
            argv = request.get("argv", []) if isinstance(request, dict) else []
            log.write(f"{' '.join(argv[:1])}\t{_session(argv)}\trefused: {why}\n")
        return
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        listener.close()
        _run_child(conn, fds, request, run_command)  # never returns
    for fd in fds:
        os.close(fd)
    conn.close()
    running[pid] = (request["argv"], time.monotonic())


def _parse_request(conn: socket.socket, first: bytes) -> dict | None:
    """The request whose first bytes came with the file descriptors (a long environment may need more reads)."""
    if len(first) < 4:
        return None
    size = struct.unpack("!I", first[:4])[0]
    body = first[4:]
    if len(body) < size:
        rest = read_exactly(conn, size - len(body))
        if rest is None:
            return None
        body += rest
    return json.loads(body)


def _run_child(conn: socket.socket, fds: list[int], request: dict, run_command) -> None:
    """In the forked child: become the job's process (its streams, folder, environment, umask, resource
    limits, niceness, ignored signals, arguments), run the command and send back its exit status."""
    code = 1
    done = threading.Event()  # set once the exit status is on its way: the job's process may then go
    try:
        conn.settimeout(None)
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        become(request)
        try:
            conn.sendall(frame({"pid": os.getpid()}))
        except OSError:  # the job's process is gone: it stopped waiting and ran the command itself
            os._exit(1)
        threading.Thread(target=_end_with_job, args=(conn, done), daemon=True).start()
        code = run_command(request["argv"])
    except SystemExit as stop:  # argparse: --help, or a bad option (its message is on stderr)
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
            done.set()
            conn.sendall(frame({"exit": code}))
        except BaseException:
            pass
        os._exit(code)


def become(request: dict) -> None:
    """Take on the job's process state (see :func:`process_state`), as far as :func:`refusal` let it in."""
    import tempfile

    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    tempfile.tempdir = None  # read TMPDIR again, as the job's own process would
    os.umask(request["umask"])
    for name, (soft, hard) in request["limits"].items():
        kind = getattr(resource, name)
        if resource.getrlimit(kind) != (soft, hard):
            resource.setrlimit(kind, (soft, hard))
    raise_by = request["nice"] - os.getpriority(os.PRIO_PROCESS, 0)
    if raise_by > 0:
        os.nice(raise_by)
    for signum in PASSED_SIGNALS:
        signal.signal(signum, signal.SIG_IGN if int(signum) in request["ignored"] else signal.SIG_DFL)
    if int(signal.SIGINT) not in request["ignored"]:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.argv = ["allanflow", *request["argv"]]


def _end_with_job(conn: socket.socket, done: threading.Event) -> None:
    """Terminate this child when the job's process goes away before its end (its end of the socket
    closes: killed with SIGKILL, which it cannot pass on)."""
    try:
        while conn.recv(1):
            pass
    except OSError:
        pass
    if not done.is_set():
        os.kill(os.getpid(), signal.SIGTERM)


def _reap(running: dict, log) -> None:
    """Collect the children that have ended, one log line each."""
    while running:
        pid, status, usage = os.wait4(-1, os.WNOHANG)
        if pid == 0:
            return
        argv, started = running.pop(pid, ([], time.monotonic()))
        if log:
            log.write(
                f"{' '.join(argv[:1])}\t{_session(argv)}\texit {os.waitstatus_to_exitcode(status)}\t"
                f"{time.monotonic() - started:.2f} s\tcpu {usage.ru_utime + usage.ru_stime:.2f} s\t"
                f"peak RSS {usage.ru_maxrss / 1024:.0f} MB\n"
            )


def _session(argv: list[str]) -> str:
    """The session a job's command line names (its first results/<session>/ path), for the log."""
    for arg in argv:
        value = arg.split("=", 1)[-1]
        if value.startswith("results/"):
            return value.split("/")[1]
    return ""


# --- the run's side (called from the workflow's onstart / onsuccess / onerror handlers) -----------

MIN_JOBS_IN_JOB = 4  # the worker's imports cost about as much CPU as a few stages' own start-up (a rough trial)


def wanted_in_job(remote: bool, deployment: object, argv: list[str], env: dict) -> bool:
    """Whether this Snakemake, running inside a cluster job, starts a worker for the job's stages.

    A SLURM group job runs ``python -m snakemake ... --mode remote`` (the group's Snakemake), which
    runs each member through ``srun`` in a Snakemake of its own, whose jobs inherit the environment:
    the first of them, the group's, starts the worker, and the member Snakemakes find its socket in
    their environment and start none; so a group job pays one worker's imports.

    Parameters
    ----------
    remote : bool
        Snakemake runs in remote mode, inside a cluster job (``workflow.remote_exec``).
    deployment : object
        ``workflow.deployment_settings.deployment_method``: any (conda, apptainer) means the jobs
        run in an environment that is not the worker's.
    argv : list of str
        This Snakemake's command line: the jobs it was started for follow ``--target-jobs``.
    env : dict
        Its environment: ``ALLANFLOW_WORKER`` is ``off``, or already the socket of an enclosing
        Snakemake's worker (one of this user's private folders), or neither.

    Returns
    -------
    bool
        True where a worker can serve the jobs as their own processes would, none serves them yet, and
        they are enough (MIN_JOBS_IN_JOB) to pay its start-up.
    """
    if not remote or deployment or env.get(ENV) == "off":
        return False
    if env.get(ENV) and private_socket(env[ENV]):
        return False
    return target_jobs(argv) >= MIN_JOBS_IN_JOB


def target_jobs(argv: list[str]) -> int:
    """How many jobs a Snakemake command line targets (the values of ``--target-jobs``, with which a
    cluster job's Snakemake is started); 0 without."""
    if "--target-jobs" not in argv:
        return 0
    count = 0
    for value in argv[argv.index("--target-jobs") + 1 :]:
        if value.startswith("-"):
            break
        count += 1
    return count


def job_log_path(env: dict, folder: str = "results/logs/jobs") -> str:
    """The log of one cluster job (its worker's lines, then the CPU of each of its Snakemakes): one file
    per job, so that the jobs of several nodes never append to one file on a shared file system; named
    by SLURM's job id, or by host and process where there is none."""
    job = env.get("SLURM_JOB_ID")
    name = job if job else f"{socket.gethostname()}.{os.getpid()}"
    return os.path.join(folder, f"{name}.log")


def end_in_job(workers: list, log_path: str, env: dict) -> None:
    """At the exit of a Snakemake inside a cluster job: stop its worker, if any, and append its CPU to
    the job's log, ``snakemake``, its step (SLURM's ``SLURM_STEP_ID``, empty in the batch step), and the
    CPU of this Snakemake with every process it started and waited for (its worker and the worker's
    children included; the member Snakemakes that ``srun`` starts write lines of their own). Summed,
    they are the CPU a group job costs, where the cluster keeps no accounting."""
    while workers:
        stop(workers.pop())
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    total = own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime
    os.makedirs(os.path.dirname(log_path) or ".", exist_ok=True)
    with open(log_path, "a", encoding="utf-8") as log:
        log.write(f"snakemake\t{env.get('SLURM_STEP_ID', '')}\tcpu {total:.2f} s\n")


class Worker:
    """A started worker: its process, socket folder and log."""

    def __init__(self, process, folder: str) -> None:
        self.process, self.folder = process, folder


def start(log_path: str) -> Worker | None:
    """Start ``allanflow worker`` (the executable the jobs run), wait until its socket listens (a
    fraction of a second: its imports come after) and point this process' environment, which every job
    inherits, to the socket. First it removes the folders of this user's workers whose runs have gone.
    None when no ``allanflow`` is on the PATH or no folder is safe (see :func:`socket_base`; the log
    then says why); a worker that does not come up leaves the jobs running in their own processes."""
    import shutil
    import subprocess
    import tempfile

    executable = shutil.which("allanflow")
    if executable is None:
        return None
    base, why = _choose_socket_base()
    if base is None:
        os.makedirs(os.path.dirname(log_path) or ".", exist_ok=True)
        with open(log_path, "a", encoding="utf-8") as log:
            _refuse_to_serve(log, f"no safe folder for its socket ({why})")
        return None
    remove_stale_folders(base)
    folder = tempfile.mkdtemp(prefix=FOLDER_PREFIX, dir=base)  # private (0700): only this user connects
    with open(os.path.join(folder, "run.host"), "w", encoding="utf-8") as fh:
        fh.write(socket.gethostname())  # before run.pid: a folder with a pid always names its node
    with open(os.path.join(folder, "run.pid"), "w", encoding="ascii") as fh:
        fh.write(str(os.getpid()))
    path = os.path.join(folder, "socket")
    os.makedirs(os.path.dirname(log_path) or ".", exist_ok=True)
    process = subprocess.Popen(
        [executable, "worker", f"--socket={path}", f"--log={log_path}"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + START_WAIT_S
    while not os.path.exists(path) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.environ[ENV] = path
    return Worker(process, folder)


FOLDER_PREFIX = "allanflow-worker-"


def socket_base() -> str | None:
    """Where the worker's folder goes: ``XDG_RUNTIME_DIR`` where it is this user's alone (0700), else the
    temporary folder where no other user can replace an entry of it (:func:`replaceable_by`); None:
    nowhere safe, no worker."""
    return _choose_socket_base()[0]


def _choose_socket_base() -> tuple[str | None, str]:
    """The folder for the worker's socket folder (None: none) and, without one, why the temporary folder
    cannot be it."""
    import tempfile

    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and owned_private_folder(runtime) and replaceable_by(runtime) is None:
        runtime = os.path.realpath(runtime)
        if _path_bytes(runtime) <= SOCKET_BASE_BYTES:
            return runtime, ""
    base = os.path.realpath(tempfile.gettempdir())
    why = replaceable_by(base)
    if not why and _path_bytes(base) > SOCKET_BASE_BYTES:
        why = f"{base}: a path of {_path_bytes(base)} bytes, too long for a socket's (at most {SOCKET_BASE_BYTES})"
    return (None, why) if why else (base, "")


def _path_bytes(path: str) -> int:
    return len(os.fsencode(path))


SOCKET_PATH_BYTES = 107  # a Unix socket's path: sockaddr_un's 108 bytes with the closing NUL
# what is left of it for the folder of the worker's: its own folder is the prefix and mkdtemp's random
# name (8 characters), the socket bound at "socket~" in it (a worker refuses a path that does not fit)
SOCKET_BASE_BYTES = SOCKET_PATH_BYTES - len(f"/{FOLDER_PREFIX}xxxxxxxx/socket~")


def replaceable_by(folder: str) -> str | None:
    """Why another user could replace an entry of ``folder`` (or ``folder`` itself, through a folder
    above it), or None when no one but this user and root can. Each folder of its real path, from the
    root down, must be owned by this user or by root (an owner may change any entry) and be writable
    by no group or other user unless it has the sticky bit (which lets only an entry's owner, the
    folder's owner and root rename or remove it)."""
    real = os.path.realpath(folder)
    parts = real.split(os.sep)
    for depth in range(1, len(parts) + 1):
        current = os.sep.join(parts[:depth]) or os.sep
        try:
            info = os.lstat(current)
        except OSError as error:
            return f"{current}: {error.strerror}"
        if not stat.S_ISDIR(info.st_mode):
            return f"{current} is not a folder"
        if info.st_uid not in (os.geteuid(), 0):
            return f"{current} belongs to another user (uid {info.st_uid})"
        if info.st_mode & 0o022 and not info.st_mode & stat.S_ISVTX:
            return f"{current} is writable by other users without the sticky bit"
    return None


def remove_stale_folders(base: str) -> list[str]:
    """Remove the worker folders in ``base`` that are this user's and whose run has gone (its process,
    named in run.pid, no longer exists; a folder without one: its socket answers no more and it is
    older than a minute); returns them. Another user's folders are never touched."""
    import shutil

    removed = []
    try:
        names = [name for name in os.listdir(base) if name.startswith(FOLDER_PREFIX)]
    except OSError:
        return removed
    for name in names:
        folder = os.path.join(base, name)
        if owned_private_folder(folder) and not _run_alive(folder):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _run_alive(folder: str) -> bool:
    try:
        with open(os.path.join(folder, "run.pid"), encoding="ascii") as fh:
            pid = int(fh.read().strip())
    except (OSError, ValueError):
        if time.time() - os.lstat(folder).st_mtime < 60:
            return True  # a run that is starting: its pid file comes right after the folder
        return _socket_answers(os.path.join(folder, "socket"))
    if _host(folder) not in (None, socket.gethostname()):
        return True  # a run on another node (a temporary folder shared between nodes): not ours to judge
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _host(folder: str) -> str | None:
    """The node whose run made a worker folder (None: a folder of a version that did not say)."""
    try:
        with open(os.path.join(folder, "run.host"), encoding="utf-8") as fh:
            return fh.read().strip()
    except OSError:
        return None


def _socket_answers(path: str) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        try:
            probe.connect(path)
        except OSError:
            return False
    return True


def stop(worker: Worker | None) -> None:
    """End the worker (it lets the children still running finish) and remove its socket folder."""
    import shutil
    import subprocess

    os.environ.pop(ENV, None)
    if worker is None:
        return
    worker.process.terminate()
    try:
        worker.process.wait(timeout=STOP_WAIT_S + 5)
    except subprocess.TimeoutExpired:
        worker.process.kill()
        worker.process.wait()
    if owned_private_folder(worker.folder):  # never what another user put in its place
        shutil.rmtree(worker.folder, ignore_errors=True)
