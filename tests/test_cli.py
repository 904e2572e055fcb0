"""The command line: bad data is a failed session, a fault or a bug fails the job loudly."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess

from allanflow.runtime.package_digest import package_digest

SETTINGS = json.dumps({"session": "s", "sensor_id": "x", "sensor": {"format": "csv"}, "qc": {}, "warmup": "auto"})
INGEST = json.dumps({"session": "s", "sensor_id": "m", "sensor": {"format": "mpu6050-serial", "rate_hz": 100.0}})


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["allanflow", *args], capture_output=True, text=True, timeout=120)


def test_unexpected_error_fails_the_job_with_the_traceback_and_no_output(tmp_path):
    broken = tmp_path / "samples.parquet"
    broken.write_bytes(b"not parquet")
    out = tmp_path / "checks.json"
    result = run("checks", f"--samples={broken}", f"--settings={SETTINGS}", f"--out={out}")
    assert result.returncode == 1
    assert "Traceback" in result.stderr and "not a problem of the input" in result.stderr
    assert not out.exists() and not list(tmp_path.glob("*.partial"))


def test_a_full_disk_fails_the_job_and_leaves_no_partial_file(tmp_path):
    import resource

    raw = tmp_path / "raw.log"
    raw.write_text("ax_raw,ay_raw,az_raw\n" + "".join(f"{i % 97},{i % 89},16384\n" for i in range(300_000)))
    out = tmp_path / "out"
    out.mkdir()

    def small_disk():  # files of at most 16 KB: writes past that fail with EFBIG, as on a full disk
        resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 14, 1 << 14))  # samples.parquet takes 59 KB

    outputs = [f"--samples={out}/s.parquet", f"--rejects={out}/r.csv"]
    command = ["allanflow", "ingest", f"--raw={raw}", f"--settings={INGEST}", *outputs]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, preexec_fn=small_disk)
    assert result.returncode == 1 and "File too large" in result.stderr, result.stderr[-500:]
    assert not list(out.iterdir())  # neither a failed session nor a .partial: a rerun recomputes


def test_bad_input_is_a_failed_session_with_its_reason(tmp_path):
    fifo = tmp_path / "raw.log"
    os.mkfifo(fifo)  # would block a plain open() forever
    samples, rejects = tmp_path / "s.parquet", tmp_path / "r.csv"
    result = run("ingest", f"--raw={fifo}", f"--settings={INGEST}", f"--samples={samples}", f"--rejects={rejects}")
    assert result.returncode == 0, result.stderr
    from allanflow.files import read_meta

    meta = read_meta(samples)
    assert meta["status"] == "fail" and meta["stage"] == "ingest" and "a FIFO" in meta["reason"]


def test_values_starting_with_a_dash_are_values(tmp_path):
    raw = tmp_path / "-h"
    raw.write_text("ax_raw,ay_raw,az_raw\n" + "1,2,16384\n" * 20)
    samples = tmp_path / "--csv.parquet"
    result = run(
        "ingest", f"--raw={raw}", f"--settings={INGEST}", f"--samples={samples}", f"--rejects={tmp_path}/r.csv"
    )
    assert result.returncode == 0, result.stderr
    assert samples.is_file()


def recorded_arguments(monkeypatch) -> dict[str, list[argparse.Action]]:
    """Per command (its prog, e.g. "allanflow ingest") the actions allanflow's parser adds, recorded by
    wrapping argparse's public add_argument while the parser is built."""
    from allanflow.cli import parser

    added: dict[str, list[argparse.Action]] = {}
    add_argument = argparse.ArgumentParser.add_argument

    def record(self, *args, **kwargs):
        action = add_argument(self, *args, **kwargs)
        added.setdefault(self.prog, []).append(action)
        return action

    monkeypatch.setattr(argparse.ArgumentParser, "add_argument", record)
    parser()
    return added


def test_every_argument_is_documented(monkeypatch):
    added = recorded_arguments(monkeypatch)
    commands = {prog.split()[-1]: actions for prog, actions in added.items() if prog.count(" ") == 1}
    assert {"ingest", "checks", "trim", "allan", "fit", "report", "compare", "simulate", "validate"} <= set(commands)
    listing = run("--help")
    assert listing.returncode == 0 and all(name in listing.stdout for name in commands), listing.stdout
    for name, actions in commands.items():
        shown = run(name, "--help")
        assert shown.returncode == 0, shown.stderr
        for action in actions:
            assert action.help and action.help != argparse.SUPPRESS, (name, action.dest)
            # what the user reads: every option (or positional) is listed, with the start of its help text
            flags = action.option_strings or [action.metavar or action.dest]
            assert any(f"{flag} " in shown.stdout or f"{flag}\n" in shown.stdout for flag in flags), (name, flags)
            assert " ".join(action.help.split()[:3]) in " ".join(shown.stdout.split()), (name, flags, action.help)
    version = run("--version")
    assert version.returncode == 0 and version.stdout.startswith("allanflow ")


def ingest_command(tmp_path, *extra: str) -> list[str]:
    raw = tmp_path / "raw.log"
    raw.write_text("ax_raw,ay_raw,az_raw\n" + "".join(f"{i % 97},{i % 89},16384\n" for i in range(3000)))
    outputs = [f"--samples={tmp_path}/out/s.parquet", f"--rejects={tmp_path}/out/r.csv"]
    (tmp_path / "out").mkdir()
    return ["allanflow", "ingest", f"--raw={raw}", f"--settings={INGEST}", *outputs, *extra]


def test_a_stage_run_by_other_code_than_the_runs_fails_and_writes_nothing(tmp_path):
    # the run's DAG was built with code "0...0"; this job would run the installed code: results made by it
    # must not be kept under the run's digest (a package edited while a run is under way)
    result = subprocess.run(ingest_command(tmp_path, "--code=" + "0" * 64), capture_output=True, text=True)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"allanflow ingest: the allanflow package changed while this run was under way (the run started with "
        f"code 000000000000, this job found {package_digest()[:12]}): nothing written; rerun snakemake once "
        "the package is as you want it"
    ]
    assert not list((tmp_path / "out").iterdir())


def test_a_stage_run_by_the_runs_own_code_runs(tmp_path):
    result = subprocess.run(ingest_command(tmp_path, f"--code={package_digest()}"), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "out" / "s.parquet").is_file()


def test_the_package_digest_follows_the_code_not_an_editors_files(tmp_path, repo):
    package = tmp_path / "allanflow"
    shutil.copytree(repo / "workflow" / "allanflow", package, ignore=shutil.ignore_patterns("__pycache__"))
    digest = package_digest(package)
    (package / "stats" / ".fit.py.swp").write_bytes(b"an editor's swap file")
    assert package_digest(package) == digest
    with open(package / "stats" / "fit.py", "a") as source:
        source.write("\n# an edit\n")
    assert package_digest(package) != digest


def test_a_job_out_of_open_files_fails_with_one_line_naming_the_limit(tmp_path):
    # polars panics (pyo3's PanicException, a BaseException) when the machine refuses it a file
    import resource

    def few_files():
        resource.setrlimit(resource.RLIMIT_NOFILE, (6, 6))

    env = {"PATH": os.environ["PATH"], "ALLANFLOW_WORKER": "off"}
    result = subprocess.run(ingest_command(tmp_path), capture_output=True, text=True, preexec_fn=few_files, env=env)
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("allanflow ingest: the job's open files reached its limit: raise it (ulimit -n)"), last
    assert "Traceback" not in result.stderr
    assert not list((tmp_path / "out").iterdir())


def test_validate_reports_a_bad_config_in_one_line_a_problem(tmp_path):
    config = tmp_path / "config.yaml"
    config.write_text("sensors: {}\nsessions: {}\n")
    result = run("validate", str(config))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"allanflow: {config}:1: sensors: {{}} should be non-empty",
        f"allanflow: {config}:2: sessions: {{}} should be non-empty",
    ]


def test_validate_tells_each_problem_on_a_line_of_its_own(tmp_path):
    config = tmp_path / "config.yaml"
    sessions = "".join(f"  s{i}:\n    sensor: mpu\n    raw: raw/s{i}.log\n" for i in range(2))
    config.write_text(f"sensors:\n  mpu:\n    format: mpu6050-serial\nsessions:\n{sessions}")
    result = run("validate", str(config))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"allanflow: {config}:7: sessions.s0.raw: file not found: raw/s0.log",
        f"allanflow: {config}:10: sessions.s1.raw: file not found: raw/s1.log",
    ]


def test_validate_reads_the_projects_config_yaml_by_default(tmp_path):
    (tmp_path / "config.yaml").write_text("sensors: {}\nsessions: {}\n")
    result = subprocess.run(["allanflow", "validate"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2 and "cannot read" not in result.stderr and "config.yaml:" in result.stderr


def test_the_sensor_options_offer_the_schemas_choices():
    from allanflow.cli import SENSOR_CHOICES
    from allanflow.runtime.config import schema

    sensor = schema()["properties"]["sensors"]["additionalProperties"]["properties"]
    assert SENSOR_CHOICES == {key: sensor[key]["enum"] for key in SENSOR_CHOICES}
    every_enum = {key for key, node in sensor.items() if "enum" in node and key != "study"}
    assert set(SENSOR_CHOICES) == every_enum  # the study is the reports' business, set in config.yaml


def test_a_job_under_an_address_space_limit_below_its_stage_says_so_first(tmp_path):
    # the libraries' own allocators may abort the process (exit 134) before Python can name the stage
    import resource

    profile = tmp_path / "profiles" / "default"
    profile.mkdir(parents=True)
    (profile / "config.yaml").write_text("set-resources:\n  ingest:\n    mem_mb: 1000000\n")

    def small_address_space():
        resource.setrlimit(resource.RLIMIT_AS, (64 << 30, 64 << 30))  # 64 GB: enough, but below 1,000,000 MB

    env = {"PATH": os.environ["PATH"], "ALLANFLOW_WORKER": "off"}
    command = ingest_command(tmp_path)
    result = subprocess.run(
        command, cwd=tmp_path, env=env, capture_output=True, text=True, preexec_fn=small_address_space
    )
    assert result.returncode == 0, result.stderr
    assert result.stderr.splitlines()[0] == (
        "allanflow ingest: the job's address-space limit (ulimit -v) is 65536 MB, below the ingest stage's mem_mb "
        "of 1000000 MB in the workflow profile: it may run out of memory; raise the limit"
    )
