"""Faults of the machine are never results, and messages say what happened: an OS error on output or
resources fails the job of every input format and caches nothing (a rerun completes); a UTF-16 or
UTF-32 log is read; a value out of range names its range; memory exhaustion names the stage and its
mem_mb; a read-only results/ is one line."""

from __future__ import annotations

import gzip

import pytest
from allanflow.errors import ConfigError
from allanflow.ingest.raw_logs import IngestError, ingest
from allanflow.runtime import config

MPU = {"format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250}
HEADER = "sample,time_ms,dt_ms,ax_raw,ay_raw,az_raw,temp_raw,gx_raw,gy_raw,gz_raw"
ROWS = [f"{i},{i * 10},10,{i % 7},-3,16384,-1000,1,2,131" for i in range(40)]
TEXT = "\n".join([HEADER, *ROWS]) + "\n"


# --- wide Unicode text ------------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-16-be", "utf-32", "utf-32-le", "utf-32-be"])
@pytest.mark.parametrize("gz", [False, True])
def test_a_log_in_utf16_or_utf32_with_a_bom_reads_as_its_utf8_copy(tmp_path, encoding, gz):
    bom = "" if encoding in ("utf-16", "utf-32") else "\ufeff"  # the plain codecs write their own
    data = (bom + TEXT.replace("\n", "\r\n")).encode(encoding)
    wide = tmp_path / "wide.log"
    wide.write_bytes(gzip.compress(data, mtime=0) if gz else data)
    plain = tmp_path / "plain.log"
    plain.write_text(TEXT.replace("\n", "\r\n"), encoding="utf-8", newline="")
    read, expected = ingest(wide, MPU), ingest(plain, MPU)
    assert read.samples.height == 40 and read.samples.equals(expected.samples)
    assert read.meta["n_lines"] == expected.meta["n_lines"] == 41


def test_a_utf16_log_without_a_bom_is_named_as_such(tmp_path):
    path = tmp_path / "nobom.log"
    path.write_bytes(TEXT.encode("utf-16-le"))
    with pytest.raises(IngestError) as err:
        ingest(path, MPU)
    assert str(err.value) == (
        f"{path}: binary file, expected a text log (mpu6050-serial); it looks like UTF-16 without a "
        "byte-order mark: convert it to UTF-8"
    )


def test_an_ingest_that_fails_leaves_no_reading_thread(tmp_path):
    # the pieces are read a piece ahead, on a thread: a failure must stop it there and then, not leave it
    # to the garbage collector (which finalizes at any moment, in any thread: a deadlock was seen)
    import threading

    path = tmp_path / "prose.log"
    path.write_text("no sensor wrote this line\n" * 1000)  # read whole, refused by the first piece's layout
    before = threading.active_count()
    with pytest.raises(IngestError) as err:
        ingest(path, MPU)
    assert threading.active_count() == before, str(err.value)


def test_an_ingest_refused_pieces_into_the_file_leaves_no_thread(tmp_path, monkeypatch):
    # later pieces are parsed on threads while the first are assembled: a refusal there stops them all
    import threading

    monkeypatch.setattr("allanflow.ingest.lines.CHUNK_BYTES", 1000)  # pieces of about 40 lines
    path = tmp_path / "long.log"
    path.write_text("\n".join([HEADER] + [f"{i},{i * 10},10,1,-3,16384,-1000,1,2,131" for i in range(4000)]) + "\n")
    before = threading.active_count()
    with pytest.raises(IngestError, match="record too large: more than 200 samples") as err:
        ingest(path, MPU, limits={"max_samples": 200})
    assert threading.active_count() == before, str(err.value)


def test_a_file_of_nul_bytes_is_named_as_such(tmp_path):
    path = tmp_path / "zeros.log"
    with open(path, "wb") as zeros:
        zeros.truncate(1 << 20)  # allocated, never written
    with pytest.raises(IngestError) as err:
        ingest(path, MPU)
    assert str(err.value) == (
        f"{path}: binary file, expected a text log (mpu6050-serial); it holds only NUL bytes (zeros), as a file "
        "allocated but never written does"
    )


def _spreadsheet(path) -> None:
    import zipfile

    with zipfile.ZipFile(path, "w") as book:  # the container of an .xlsx, holding the log's text
        book.writestr("xl/worksheets/sheet1.xml", TEXT)


@pytest.mark.parametrize(
    ("make", "kind"),
    [
        (_spreadsheet, "a zip archive (an .xlsx or .ods spreadsheet is one): export the sheet as CSV"),
        (lambda path: path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)) * 8), "a PNG image"),
        (
            lambda path: path.write_bytes(b"#ROSBAG V2.0\n" + b"\x07" * 4000),
            "a ROS 1 bag: set its sensor's format to rosbag",
        ),
        (lambda path: path.write_bytes(gzip.compress(b"%PDF-1.7\n" + TEXT.encode())), "a PDF document"),
    ],
)
def test_a_file_that_is_no_log_is_named_for_what_it_is(tmp_path, make, kind):
    path = tmp_path / "taken.log"
    make(path)
    with pytest.raises(IngestError) as err:
        ingest(path, MPU)
    assert str(err.value) == f"{path}: {kind}, not a text log (mpu6050-serial)"


def test_a_lone_surrogate_in_utf16_is_a_reject_not_a_fault(tmp_path):
    data = ("\ufeff" + TEXT).encode("utf-16-le")
    inside = data.index("5,50,".encode("utf-16-le")) + 4  # within the time stamp of sample 5
    path = tmp_path / "surrogate.log"
    path.write_bytes(data[:inside] + b"\x00\xd8" + data[inside:])  # a high surrogate with no low one
    result = ingest(path, MPU)
    assert result.samples.height == 39 and len(result.rejects) == 1


# --- config values ----------------------------------------------------------------------------------


def demo_config(tmp_path, qc: dict) -> dict:
    (tmp_path / "m.log").write_text(TEXT)
    return {
        "sensors": {"mpu": {"format": "mpu6050-serial", "accel_range_g": 2}},
        "sessions": {"m": {"sensor": "mpu", "raw": "m.log"}},
        "qc": qc,
    }


@pytest.mark.parametrize(
    ("qc", "message"),
    [
        (
            {"jitter_warn_share": 1.0e308},
            "config: qc.jitter_warn_share: 1e+308 is out of range, expected a number in [0, 1]",
        ),
        (
            {"jitter_warn_share": -0.5},
            "config: qc.jitter_warn_share: -0.5 is out of range, expected a number in [0, 1]",
        ),
        ({"gap_factor": 1}, "config: qc.gap_factor: 1 is out of range, expected a number in (1, inf)"),
        (
            {"gap_fill_max_samples": -1},
            "config: qc.gap_fill_max_samples: -1 is out of range, expected an integer in [0, inf)",
        ),
        (
            {"jitter_warn_share": "1e308"},
            "config: qc.jitter_warn_share: '1e308' is text to YAML, which reads an exponent as a number only "
            "with a decimal point and a signed exponent (write 1.0e+308)",
        ),
    ],
)
def test_a_value_out_of_range_names_its_range(tmp_path, qc, message):
    with pytest.raises(ConfigError) as err:
        config.validate(demo_config(tmp_path, qc), tmp_path)
    assert str(err.value) == message


def test_a_negative_warmup_names_the_range_of_the_number_and_the_word(tmp_path):
    cfg = demo_config(tmp_path, {})
    first = next(iter(cfg["sessions"]))
    cfg["sessions"][first]["warmup"] = -5
    with pytest.raises(ConfigError) as err:
        config.validate(cfg, tmp_path)
    assert str(err.value) == (
        f"config: sessions.{first}.warmup: -5 is out of range, expected a number in [0, 1000000000] or 'auto'"
    )


def test_the_yaml_spelling_the_message_suggests_is_read_as_a_number():
    import yaml

    assert yaml.safe_load("v: 1e308")["v"] == "1e308"
    assert yaml.safe_load(f"v: {config._yaml_float('1e308')}")["v"] == 1e308
    assert yaml.safe_load(f"v: {config._yaml_float('5e-3')}")["v"] == 0.005


# --- a file size limit while ingesting, every input format -----------------------------------------

FSIZE_LIMIT = 16 << 10  # bytes: the samples of every raw file below need more (60 kB and up)


def raw_file(folder, fmt: str):
    """A raw file of ``fmt`` (4,000 samples at 50 Hz) and its sensor settings."""
    import numpy as np
    from allanflow.ingest.bag_writer import write_imu_bag
    from allanflow.stats.simulate import PROFILES, simulate_session
    from allanflow.study.recordings import write_beedata, write_csv, write_mpu6050_log

    mpu = simulate_session(PROFILES["mpu6050"], 80, 50.0, seed=1)
    if fmt == "mpu6050-serial":
        return write_mpu6050_log(folder / "m.log", mpu, seed=1), MPU
    if fmt == "beedata":
        return write_beedata(folder / "b.txt", simulate_session(PROFILES["a302ex"], 80, 50.0, seed=2)), {
            "format": "beedata"
        }
    if fmt == "csv":
        columns = {name: name for name in ("t", "ax", "ay", "az", "gx", "gy", "gz")}
        return write_csv(folder / "c.csv", mpu), {"format": "csv", "columns": columns}
    storage = fmt.split(":")[1]
    n = mpu.height
    stamp = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 20_000_000
    accel, gyro = mpu.select("ax", "ay", "az").to_numpy(), mpu.select("gx", "gy", "gz").to_numpy()
    name = {"ros1": "imu.bag", "sqlite3": "imu_sqlite", "mcap": "imu_mcap"}[storage]
    return write_imu_bag(folder / name, storage, stamp + 1000, stamp, accel, gyro), {
        "format": "rosbag",
        "topic": "/imu/data",
    }


# the bag reader decodes BATCH_MESSAGES and hands on a row group every FRAME_ROWS samples; set small,
# these short bags are written while they are read, as a long bag is
SMALL_FRAMES = (
    "import sys, allanflow.ingest.rosbag as r, allanflow.cli as c; r.FRAME_ROWS = r.BATCH_MESSAGES = 500; "
    "sys.exit(c.main())"
)


def ingest_command(raw, sensor: dict, out) -> list[str]:
    import json
    import sys

    settings = json.dumps({"sensor": sensor, "session": "s", "sensor_id": "x"})
    command = [sys.executable, "-c", SMALL_FRAMES] if sensor["format"] == "rosbag" else ["allanflow"]
    return [
        *command,
        "ingest",
        f"--raw={raw}",
        f"--settings={settings}",
        f"--samples={out / 'samples.parquet'}",
        f"--rejects={out / 'rejects.csv'}",
    ]


def limited_file_size(limit: int):
    import resource

    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


@pytest.mark.parametrize("fmt", ["mpu6050-serial", "beedata", "csv", "rosbag:ros1", "rosbag:sqlite3", "rosbag:mcap"])
def test_a_file_size_limit_fails_the_ingest_and_a_rerun_completes(tmp_path, fmt):
    import os
    import subprocess

    from allanflow.files import read_table

    raw, sensor = raw_file(tmp_path, fmt)
    out = tmp_path / "out"
    out.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "ALLANFLOW_WORKER"}
    limited = subprocess.run(
        ingest_command(raw, sensor, out),
        capture_output=True,
        text=True,
        env=env,
        preexec_fn=limited_file_size(FSIZE_LIMIT),
        timeout=300,
    )
    assert limited.returncode == 1, limited.stderr[-2000:]
    assert "File too large" in limited.stderr and "not a problem of the input" in limited.stderr
    assert "broken bag" not in limited.stderr
    assert not list(out.glob("samples.parquet*"))  # nothing a rerun could take for a result
    rerun = subprocess.run(ingest_command(raw, sensor, out), capture_output=True, text=True, env=env, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    table, meta = read_table(out / "samples.parquet")
    assert meta["status"] == "pass" and table.height == 4000


# --- memory exhaustion --------------------------------------------------------------------------------


def test_memory_exhaustion_names_the_stage_and_its_mem_mb(tmp_path, monkeypatch, capsys):
    from allanflow import cli
    from allanflow.qc import checks

    def exhausted(*args, **kwargs):
        raise MemoryError

    (tmp_path / "profiles" / "default").mkdir(parents=True)
    (tmp_path / "profiles" / "default" / "config.yaml").write_text(
        "default-resources:\n  mem_mb: 1000\nset-resources:\n  checks:\n    mem_mb: 4000\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("ALLANFLOW_WORKER", raising=False)
    monkeypatch.setattr(checks, "run", exhausted)
    code = cli.main(["checks", "--samples=s.parquet", "--settings={}", "--out=checks.json"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "Traceback" not in err[0]
    assert err[0] == (
        "allanflow checks: out of memory (MemoryError); the workflow gives checks mem_mb=4000 "
        "(profiles/default/config.yaml): free memory, or cap the run at the machine's "
        "(snakemake --resources mem_mb=<free MB>)"
    )


def test_memory_exhausted_while_importing_is_still_named_in_one_line(tmp_path, monkeypatch, capsys):
    # under a tight address-space limit the MemoryError can come while a stage imports polars, and the
    # advice's own import of yaml then fails too: the line must come out all the same
    import builtins

    from allanflow import cli
    from allanflow.qc import checks

    real_import = builtins.__import__

    def exhausted(*args, **kwargs):
        def no_memory(name, *rest, **kw):
            if name == "yaml":
                raise MemoryError
            return real_import(name, *rest, **kw)

        monkeypatch.setattr(builtins, "__import__", no_memory)
        raise MemoryError

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("ALLANFLOW_WORKER", raising=False)
    monkeypatch.setattr(checks, "run", exhausted)
    code = cli.main(["checks", "--samples=s.parquet", "--settings={}", "--out=checks.json"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and err == [
        "allanflow checks: out of memory (MemoryError); checks's mem_mb: free memory, or cap the run at the "
        "machine's (snakemake --resources mem_mb=<free MB>)"
    ]


def test_a_library_the_loader_cannot_map_is_named_as_memory(tmp_path, monkeypatch):
    from allanflow import cli

    monkeypatch.chdir(tmp_path)  # no workflow profile here: the line names no figure

    try:
        raise ImportError("libscipy_openblas64_.so: failed to map segment from shared object")
    except ImportError as err:
        line = cli.fault_summary(err, "allan")
    assert line.startswith("out of memory loading a library (the loader's mmap failed); allan's mem_mb")
    assert cli.fault_summary(ValueError("a bug"), "allan") == "failed (traceback above); not a problem of the input"


# --- the end-of-run screen: a targeted run, a stopped run -------------------------------------------


def test_targets_in_one_session_folder_aim_at_that_session_only():
    from allanflow.report.summary import targeted

    sessions = ["a", "b", "c"]
    assert targeted([], sessions) == (sessions, frozenset())
    assert targeted(["results/b/qc.json"], sessions) == (["b"], frozenset({"b"}))
    assert targeted(["./results/c/noise.json", "results/a//qc.json"], sessions) == (["a", "c"], frozenset({"a", "c"}))
    for whole in (["all"], ["results/comparison/report.html"], ["results/b/qc.json", "all"]):
        assert targeted(whole, sessions) == (sessions, frozenset())


def test_a_stopped_run_says_exit_status_1_whatever_fail_run_on(tmp_path):
    import io

    from allanflow.report.summary import finish

    screen = io.StringIO()
    code = finish(tmp_path, ["a"], "never", stream=screen, stopped="the run was stopped")
    assert code == 1 and screen.getvalue().splitlines()[-1] == "  exit status 1 (the run was stopped)"


def project(tmp_path):
    from conftest import REPO, make_project

    return make_project(tmp_path / "project", REPO)


@pytest.mark.slow
def test_a_targeted_run_reports_only_its_session_and_succeeds(tmp_path):
    from conftest import snakemake

    root = project(tmp_path)
    result = snakemake(root, "results/m2/qc.json")
    assert result.returncode == 0, result.stderr[-3000:]
    screen = result.stdout[result.stdout.index("allanflow: ") :].splitlines()
    assert screen[0].startswith("allanflow: 1 session: ") and screen[0].endswith(", 0 fail")
    assert screen[1].split()[0] == "m2" and screen[-1] == "  exit status 0 (fail_run_on: fail)"
    assert "incomplete" not in result.stdout and " m1 " not in result.stdout


@pytest.mark.slow
def test_after_ctrl_c_the_screen_tells_the_true_exit_status(tmp_path):
    import os
    import signal
    import subprocess
    import time

    root = project(tmp_path)
    run = subprocess.Popen(
        ["snakemake", "--cores", "2"],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 600
    while not list((root / "results").glob("*/samples.parquet")) and time.monotonic() < deadline:
        time.sleep(0.2)
    os.killpg(run.pid, signal.SIGINT)  # what a terminal sends on Ctrl-C
    out, err = run.communicate(timeout=600)
    assert run.returncode == 1
    verdict = [line for line in out.splitlines() if line.startswith("  exit status")]
    # onerror's line, or, where the Ctrl-C landed in Snakemake's own work on a ready job (it then skips
    # its handlers), the line shown at the interpreter's exit
    assert verdict in (
        ["  exit status 1 (a job failed or the run was stopped: see results/logs and Snakemake's messages above)"],
        ["  exit status non-zero (the run was stopped or Snakemake failed: see Snakemake's messages above)"],
    ), out[-2000:] + err[-2000:]
    assert "Traceback (most recent call last)" not in err, err[-3000:]  # the worker, which the Ctrl-C reached too


PLANTED_FAILURE = """

def planted_failure(wildcards):
    if os.path.exists("results/m1/samples.parquet"):  # once m1 is ingested: while the run is under way
        raise RuntimeError("a params function that fails")
    return ""


rule planted:
    input:
        "results/m1/samples.parquet",
    output:
        "results/planted.txt",
    params:
        planted_failure,
    shell:
        "touch {output}"
"""


@pytest.mark.slow
def test_a_run_whose_scheduler_raises_still_shows_its_end(tmp_path):
    from conftest import snakemake

    root = project(tmp_path)
    with open(root / "Snakefile", "a") as snakefile:
        snakefile.write(PLANTED_FAILURE)
    result = snakemake(root, "results/planted.txt")
    assert result.returncode == 1 and "InputFunctionException in rule planted" in result.stderr, result.stderr[-3000:]
    screen = result.stdout[result.stdout.index("allanflow: ") :].splitlines()
    assert screen[-1] == (
        "  exit status non-zero (the run was stopped or Snakemake failed: see Snakemake's messages above)"
    )
    assert result.stdout.count("  exit status") == 1


# --- a results/ the run cannot write ----------------------------------------------------------------


def read_only_command(root, command: list[str], folder: str = "results") -> list[str]:
    """``command`` run in ``root`` with its ``folder`` read-only: a read-only bind mount for root (who
    writes where the permissions say no), the folder's permissions for anyone else."""
    import os
    import shlex
    import shutil

    path = (root / folder).resolve()
    if os.geteuid() != 0:
        path.chmod(0o500)
        return command
    if not shutil.which("unshare"):
        pytest.skip("root, and no unshare for a read-only mount")
    where = shlex.quote(str(path))
    mount = f"mount --bind {where} {where} && mount -o remount,bind,ro {where} && cd {shlex.quote(str(root))}"
    return ["unshare", "-m", "sh", "-c", f"{mount} && exec {shlex.join(command)}"]


def test_a_read_only_results_folder_stops_the_run_with_one_line(tmp_path):
    import os
    import subprocess

    root = project(tmp_path)
    (root / "results").mkdir()
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_RUNTIME_DIR", "ALLANFLOW_WORKER")} | {
        "TMPDIR": str(scratch)
    }
    probe = subprocess.run(read_only_command(root, ["touch", "results/probe"]), cwd=root, capture_output=True)
    if probe.returncode == 0 or b"Operation not permitted" in probe.stderr or b"permission denied" in probe.stderr:
        pytest.skip("no way to make results/ read-only here")
    result = subprocess.run(
        read_only_command(root, ["snakemake", "--cores", "2"]),
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = [line for line in (result.stdout + result.stderr).splitlines() if not line.startswith("Using ")]
    assert result.returncode == 1
    assert lines == [
        "allanflow: cannot write results/ (Read-only file system): the run writes every output there; make it "
        "writable, or run in a copy of the project"
    ] or lines == [
        "allanflow: cannot write results/ (Permission denied): the run writes every output there; make it "
        "writable, or run in a copy of the project"
    ], lines
    assert not list(scratch.iterdir())  # no worker folder, nothing else


def test_a_results_path_that_cannot_be_made_stops_the_run_with_one_line(tmp_path):
    import subprocess

    root = project(tmp_path)
    (root / "results").write_text("a file where the folder should be")
    result = subprocess.run(["snakemake", "--cores", "2"], cwd=root, capture_output=True, text=True, timeout=600)
    lines = [line for line in (result.stdout + result.stderr).splitlines() if not line.startswith("Using ")]
    assert result.returncode == 1 and lines == [
        "allanflow: cannot write results/ (not a folder): the run writes every output there; make it writable, "
        "or run in a copy of the project"
    ], lines


def test_a_read_only_project_stops_the_run_with_one_line(tmp_path):
    import subprocess

    root = project(tmp_path)
    probe = subprocess.run(read_only_command(root, ["touch", "probe"], folder="."), cwd=root, capture_output=True)
    if probe.returncode == 0 or b"Operation not permitted" in probe.stderr or b"permission denied" in probe.stderr:
        pytest.skip("no way to make the project read-only here")
    result = subprocess.run(
        read_only_command(root, ["snakemake", "--cores", "2"], folder="."),
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
    )
    # Snakemake's own word first: it cannot set up its log file there either
    lines = [
        line
        for line in (result.stdout + result.stderr).splitlines()
        if not line.startswith(("Using ", "Failed to setup log file: "))
    ]
    assert result.returncode == 1
    reasons = ("Read-only file system", "Permission denied")
    assert lines in [
        [
            f"allanflow: cannot write .snakemake/ in {root.resolve()} ({reason}): a run keeps its state there; "
            "make the project folder writable, or run in a copy of the project"
        ]
        for reason in reasons
    ], lines
