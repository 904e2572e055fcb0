"""The workflow under hostile input and faults: each edit reruns only what reads it, bad names and numbers
stop with one line, one failing job does not stop the others, faults are not cached as data, memory stays
bounded, a late failure shows to the end, and a comparison of 1,000 sessions fits the OS's limits."""

from __future__ import annotations

import gzip
import json
import re
import resource
import shutil
import subprocess
from pathlib import Path

import polars as pl
import pytest
import yaml
from conftest import SESSION_FILES, make_project, scheduled, snakemake

ARG_MAX_STRLEN = 128 * 1024  # Linux refuses a single argument (bash -c "<command>") longer than this


def copy_of(built: Path, root: Path) -> Path:
    shutil.copytree(built, root, symlinks=True)
    return root


def edited(root: Path, edit) -> dict[str, int]:
    config = yaml.safe_load((root / "config.yaml").read_text())
    edit(config)
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    return scheduled(snakemake(root, "-n"))


def test_each_edit_reruns_only_the_stages_that_read_it(built, tmp_path):
    root = copy_of(built, tmp_path / "edits")
    original = (root / "config.yaml").read_text()
    cases = [
        (lambda c: c.setdefault("fit", {}).update(seed=7), {"fit": 3, "export": 3, "report": 3, "compare": 1}),
        (
            lambda c: c["qc"].update(spike_mads=9.0),
            {"checks": 3, "trim": 3, "allan": 3, "fit": 3, "export": 3, "report": 3, "compare": 1},
        ),
        (
            lambda c: c["sensors"]["bee"].update(gravity=9.8),
            {
                "ingest": 1,
                "checks": 1,
                "trim": 1,
                "allan": 1,
                "fit": 1,
                "export": 1,
                "report": 1,
                "compare_inputs": 1,
                "compare": 1,
            },
        ),
        (
            lambda c: c["allan"].update(kinds=["modified"]),
            {"allan": 3, "fit": 3, "export": 3, "report": 3, "compare": 1},
        ),
        (lambda c: c["sessions"]["m2"].update(label="bench 2"), {"compare_inputs": 1, "report": 1, "compare": 1}),
        (lambda c: c["sensors"]["mpu"].update(model="MPU-6050 rev C"), {"report": 2}),
    ]
    for edit, expected in cases:
        (root / "config.yaml").write_text(original)
        counts = edited(root, edit)
        counts.pop("all", None)
        assert counts == expected, (expected, counts)


def test_extra_allan_kinds_are_declared_outputs(built, tmp_path):
    root = copy_of(built, tmp_path / "kinds")
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["allan"]["kinds"] = ["modified", "total"]
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    result = snakemake(root, "--allowed-rules", "allan", "--", "results/m2/allan_total.parquet")
    assert result.returncode == 0, result.stderr[-2000:]
    for kind in ("modified", "total"):
        table = pl.read_parquet(root / "results" / "m2" / f"allan_{kind}.parquet")
        assert table.height > 0 and set(table["axis"]) == {"ax", "ay", "az", "gx", "gy", "gz"}


BAD_CONFIGS = [
    (lambda t: t.replace("  m2:", "  ..:"), "sessions: id '..' may only hold"),
    (lambda t: t.replace("  m2:", "  '-h':"), "sessions: id '-h' may only hold"),
    (lambda t: t.replace("  m2:", '  "m2\\n":'), "sessions: id 'm2\\n' may only hold"),
    (lambda t: t.replace("  m2:", "  comparison:"), "sessions: id 'comparison' is reserved"),
    (lambda t: t.replace("  m2:", "  12:"), "sessions: key 12 must be a string"),
    (lambda t: t.replace("  m2:", "  m1:"), "config.yaml:"),  # a duplicate key
    (lambda t: t.replace("warmup: 120", "warmup: .nan"), "sessions.m1.warmup: nan is not a finite number"),
    (lambda t: t.replace("raw: raw/m2.log", "raw: raw"), "sessions.m2.raw: raw is a directory"),
    (lambda t: t.replace("raw: raw/m2.log", "raw: raw/{session}.log"), "sessions.m2.raw: 'raw/{session}.log'"),
    (lambda t: t.replace("min_kept_s: 300", "min_kept_s: 300\n  policy: {gap: fail}"), "qc.policy: unknown name 'gap'"),
]


@pytest.mark.parametrize(("edit", "message"), BAD_CONFIGS)
def test_bad_names_paths_and_numbers_stop_with_one_line(built, tmp_path, edit, message):
    root = copy_of(built, tmp_path / "bad")
    text = (root / "config.yaml").read_text()
    assert edit(text) != text
    (root / "config.yaml").write_text(edit(text))
    result = snakemake(root, "-n")
    lines = [line for line in (result.stdout + result.stderr).splitlines() if not line.startswith("Using ")]
    assert result.returncode != 0 and len(lines) == 1 and message in lines[0], lines[-5:]
    assert lines[0].startswith("config.yaml:")  # the file and line of the key


def test_a_failing_job_does_not_stop_the_other_sessions(built, tmp_path):
    root = copy_of(built, tmp_path / "keepgoing")
    for page in ("m1", "m2", "b1"):
        (root / "results" / page / "report.html").unlink()
    (root / "results" / "comparison" / "report.html").unlink()
    (root / "results" / "m2" / "rejects.csv").write_bytes(b"\x00 not a csv")  # read by m2's report only
    result = snakemake(root)  # the documented command, no flags: the profile beside the Snakefile applies
    assert "workflow specific profile profiles/default" in result.stdout + result.stderr
    assert result.returncode != 0  # the failure is loud ...
    assert not (root / "results" / "m2" / "report.html").exists()
    for page in ("m1/report.html", "b1/report.html", "comparison/report.html"):  # ... and the rest is done
        assert (root / "results" / page).is_file(), page
    assert "Traceback" in (root / "results" / "logs" / "report" / "m2.log").read_text()


def test_a_failure_after_trim_is_the_sessions_status_to_the_end(built, tmp_path):
    root = copy_of(built, tmp_path / "late")
    header = "sample,time_ms,dt_ms,ax_raw,ay_raw,az_raw,temp_raw,gx_raw,gy_raw,gz_raw\n"
    rows = "".join(f"{i},{i * 200},200,100,100,16400,-3900,5,5,5\n" for i in range(6000))
    (root / "raw" / "flat.log").write_text(header + rows)  # a stuck sensor: passes the trim, no noise to fit
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["sessions"]["flat"] = {"sensor": "mpu", "raw": "raw/flat.log", "warmup": 60}
    config["qc"]["policy"] = {"resolution": "warn", "stuck": "warn"}  # let the dead sensor through the checks
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    result = snakemake(root)
    assert result.returncode == 1, result.stderr[-2000:]  # every job ran; the failed session fails the run
    assert "flat" in result.stdout + result.stderr
    noise = json.loads((root / "results" / "flat" / "noise.json").read_text())
    assert noise["status"] == "fail" and noise["stage"] == "fit" and "zero" in noise["reason"]
    page = (root / "results" / "flat" / "report.html").read_text()
    assert re.search(r'class="badge fail">fail<', page) and "zero on every axis" in page
    comparison = (root / "results" / "comparison" / "report.html").read_text()
    assert "flat" in comparison and "fit: the Allan deviation is zero" in comparison


def assert_same_outputs(root, built):
    """Every session file of ``root`` equals the clean run's, byte for byte."""
    for session in ("m1", "m2", "b1"):
        for name in SESSION_FILES:
            assert (root / "results" / session / name).read_bytes() == (
                built / "results" / session / name
            ).read_bytes(), (session, name)


def small_disk():
    """Files of at most 256 KB: writing past that fails with EFBIG, as on a full disk."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 18, 1 << 18))


@pytest.mark.slow
def test_a_full_disk_fails_the_run_and_a_rerun_with_space_gives_the_clean_outputs(built, tmp_path, repo):
    root = make_project(tmp_path / "full", repo)
    result = subprocess.run(
        ["snakemake", "--cores", "2"], cwd=root, capture_output=True, text=True, timeout=900, preexec_fn=small_disk
    )
    assert result.returncode != 0
    assert not list((root / "results").rglob("*.partial"))
    for qc in (root / "results").glob("*/qc.json"):  # nothing cached as a failed session
        assert "File too large" not in qc.read_text()
    again = snakemake(root)
    assert again.returncode == 0, again.stderr[-2000:]
    assert_same_outputs(root, built)


def garbage_bomb(path: Path, good: bytes) -> None:
    """About 64 MB of one-character lines after a good log, in a gzip of a few hundred KB."""
    with gzip.open(path, "wb", compresslevel=9) as out:
        out.write(good)
        for _ in range(64):
            out.write(b"x\n" * (1 << 19))


def long_line_bomb(path: Path, good: bytes) -> None:
    """A good log with one 200 MB line in its middle, in a gzip of about 1 MB."""
    lines = good.split(b"\n")
    with gzip.open(path, "wb", compresslevel=9) as out:
        out.write(b"\n".join(lines[:3000]) + b"\n")
        for _ in range(200):
            out.write(b"7" * (1 << 20))
        out.write(b"\n" + b"\n".join(lines[3000:]))


@pytest.mark.slow
def test_memory_bombs_stay_bounded_and_say_why(tmp_path, repo):
    root = make_project(tmp_path / "bombs", repo)
    good = (root / "raw" / "m2.log").read_bytes()
    garbage_bomb(root / "raw" / "garbage.log.gz", good)
    long_line_bomb(root / "raw" / "longline.log.gz", good)
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["sessions"] = {
        "garbage": {"sensor": "mpu", "raw": "raw/garbage.log.gz"},
        "longline": {"sensor": "mpu", "raw": "raw/longline.log.gz"},
    }
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    result = snakemake(root)
    assert result.returncode == 1, result.stderr[-2000:]  # the garbage session fails the run (fail_run_on)
    peaks = {}
    for tsv in (root / "results" / "benchmarks").rglob("*.tsv"):
        peaks[f"{tsv.parent.name}/{tsv.stem}"] = pl.read_csv(tsv, separator="\t")["max_rss"][0]
    assert max(peaks.values()) < 1000, peaks  # MB
    profile = yaml.safe_load((root / "profiles" / "default" / "config.yaml").read_text())
    for job, peak in peaks.items():  # every stage within its profile's memory
        stage = job.split("/")[0]
        assert peak < profile["set-resources"].get(stage, profile["default-resources"])["mem_mb"], (job, peak)
    qc = json.loads((root / "results" / "garbage" / "qc.json").read_text())
    assert qc["status"] == "fail" and "limits.max_rejects" in qc["reasons"][0]
    rejects = pl.read_csv(root / "results" / "longline" / "rejects.csv")
    long_rows = rejects.filter(pl.col("reason").str.starts_with("line too long"))
    assert long_rows.height == 1 and "209,715,200 bytes" in long_rows["reason"][0]
    assert long_rows["line"][0] == 3001 and long_rows["text"][0].startswith("7777")
    longline = json.loads((root / "results" / "longline" / "qc.json").read_text())
    warned = [c["detail"] for c in longline["checks"] if c["status"] == "warn"]
    assert longline["status"] == "warn" and any("limits.max_line_bytes" in d for d in warned), warned
    print("peak RSS (MB) per job:", json.dumps(peaks, sort_keys=True))


def test_the_comparison_of_1000_sessions_fits_the_command_line(built, tmp_path):
    root = copy_of(built, tmp_path / "many")
    config = yaml.safe_load((root / "config.yaml").read_text())
    for i in range(1000):
        config["sessions"][f"unit_{i:04d}"] = {"sensor": "mpu", "raw": "raw/m2.log", "label": "L" * 900}
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    result = snakemake(root, "-n", "-p")
    assert result.returncode == 0, result.stderr[-2000:]
    commands = [line.split("Shell command: ", 1)[1] for line in result.stdout.splitlines() if "Shell command: " in line]
    assert any(c.startswith("allanflow compare ") for c in commands)
    assert max(len(c.encode()) for c in commands) < ARG_MAX_STRLEN / 16


def test_compare_reads_1000_sessions_from_its_file_list(built, tmp_path):
    sessions = []
    source = built / "results" / "m1"
    for i in range(1000):
        folder = tmp_path / f"s{i:04d}"
        folder.mkdir()
        qc = json.loads((source / "qc.json").read_text()) | {"session": f"s{i:04d}"}
        noise = json.loads((source / "noise.json").read_text()) | {"session": f"s{i:04d}"}
        (folder / "qc.json").write_text(json.dumps(qc))
        (folder / "noise.json").write_text(json.dumps(noise))
        (folder / "allan.parquet").symlink_to(source / "allan.parquet")
        sessions.append(
            {
                "session": f"s{i:04d}",
                "label": f"unit {i}",
                "qc": str(folder / "qc.json"),
                "noise": str(folder / "noise.json"),
                "allan": str(folder / "allan.parquet"),
            }
        )
    inputs = tmp_path / "inputs.json"
    inputs.write_text(json.dumps({"sessions": sessions}))
    html, csv = tmp_path / "comparison.html", tmp_path / "noise_table.csv"
    command = ["allanflow", "compare", f"--inputs={inputs}", f"--html={html}", f"--csv={csv}"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]
    assert pl.read_csv(csv)["session"].n_unique() == 1000
    assert "s0999" in html.read_text()


@pytest.mark.slow
def test_a_plain_rerun_after_kill_9_completes(built, tmp_path, repo):
    import os
    import signal
    import time

    root = make_project(tmp_path / "killed", repo)
    run = subprocess.Popen(
        ["snakemake", "--cores", "2"],
        cwd=root,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 600
    while not list((root / "results").glob("*/checks.json")) and time.monotonic() < deadline:
        time.sleep(0.5)
    os.killpg(run.pid, signal.SIGKILL)  # Snakemake and its jobs, as a power cut would
    run.wait()
    assert list((root / ".snakemake" / "locks").glob("*.lock"))  # what used to stop the next run
    again = snakemake(root)
    assert again.returncode == 0, again.stderr[-2000:]
    assert_same_outputs(root, built)
