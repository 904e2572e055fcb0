"""The workflow itself, run through Snakemake's CLI on a temporary copy of the repository with tiny data."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import polars as pl
import pytest
import yaml
from allanflow.stats.simulate import PROFILES, simulate_session
from allanflow.study.recordings import write_mpu6050_log
from conftest import (
    SESSION_FILES,
    assert_every_stage_job_served,
    assert_outputs_match_schemas,
    make_project,
    scheduled,
    snakemake,
)


def test_builds_every_contract_output(built):
    for session in ("m1", "m2", "b1"):
        for name in SESSION_FILES:
            assert (built / "results" / session / name).is_file(), (session, name)
    assert (built / "results" / "comparison" / "report.html").is_file()
    table = pl.read_csv(built / "results" / "comparison" / "noise_table.csv")
    assert table.columns == ["session", "sensor", "axis", "term", "value", "lo", "hi", "unit", "identifiable"]
    assert table.height == (6 + 6 + 3) * 5


def test_every_session_file_validates_against_its_published_schema(built, repo):
    assert (
        assert_outputs_match_schemas(built / "results", repo) == 3 * 6
    )  # checks, qc, noise, trimmed and allan metadata


def test_outputs_hold_computed_values(built):
    qc = json.loads((built / "results" / "m1" / "qc.json").read_text())
    assert qc["status"] in ("pass", "warn") and qc["warmup_s"] == 120
    assert {"status", "rate_hz", "n_samples", "warmup_s", "checks"} <= set(qc)
    assert qc["rate_hz"] == pytest.approx(5.0, rel=1e-6)
    samples = pl.read_parquet(built / "results" / "m1" / "samples.parquet")
    rejects = pl.read_csv(built / "results" / "m1" / "rejects.csv")
    assert samples.height == 6000 and rejects.height == 5  # planted faults of the simulator's log
    allan = pl.read_parquet(built / "results" / "m1" / "allan.parquet")
    assert set(allan["axis"]) == {"ax", "ay", "az", "gx", "gy", "gz"}
    noise = json.loads((built / "results" / "b1" / "noise.json").read_text())
    n = noise["axes"]["az"]["N"]
    assert n["unit"] == "m/s^1.5" and n["value"] == pytest.approx(PROFILES["a302ex"].accel["az"].N, rel=0.2)


def test_second_run_does_nothing(built):
    result = snakemake(built, "-n")
    assert "Nothing to be done" in result.stdout + result.stderr


def test_label_is_escaped_in_reports(built):
    for page in ("m1/report.html", "comparison/report.html"):
        html = (built / "results" / page).read_text()
        assert "<script>alert(1)</script>" not in html
        assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
        assert "http://" not in html.replace("http://www.w3.org", "") and "https://" not in html


def with_a_new_session(built, tmp_path):
    """A copy of the built project with one more session, m3 (a copy of m2's log), not yet run."""
    root = tmp_path / "copy"
    shutil.copytree(built, root, symlinks=True)
    config = yaml.safe_load((root / "config.yaml").read_text())
    shutil.copy(root / "raw" / "m2.log", root / "raw" / "m3.log")
    config["sessions"]["m3"] = {"sensor": "mpu", "raw": "raw/m3.log"}
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    return root


def test_new_session_schedules_only_its_jobs_and_the_comparison(built, tmp_path):
    root = with_a_new_session(built, tmp_path)
    counts = scheduled(snakemake(root, "-n"))
    session_jobs = ("ingest", "checks", "trim", "allan", "fit", "export", "report")
    expected = dict.fromkeys((*session_jobs, "compare_inputs", "compare"), 1)
    assert counts == expected | {"all": 1}


def test_failed_session_fails_the_run_and_the_summary_says_why(built, tmp_path, repo):
    """A broken log beside good ones: every session completes, the end-of-run screen names the failed
    one and its reason, the exit status is non-zero (fail_run_on: fail); a 5-minute record runs with its
    own min_kept_s: 120."""
    root = tmp_path / "broken"
    shutil.copytree(built, root, symlinks=True)
    shutil.rmtree(root / "results")
    (root / "raw" / "m2.log").write_bytes(b"\x00\x01garbage" * 1000)
    write_mpu6050_log(root / "raw" / "short.log", simulate_session(PROFILES["mpu6050"], 300, 5.0, seed=4), seed=4)
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["sessions"]["short"] = {"sensor": "mpu", "raw": "raw/short.log", "warmup": 30, "min_kept_s": 120}
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    result = snakemake(root)
    assert result.returncode == 1, result.stderr[-2000:]
    qc = json.loads((root / "results" / "m2" / "qc.json").read_text())
    assert qc["status"] == "fail" and "raw/m2.log" in qc["reasons"][0]
    assert qc["stage"] == "ingest"  # where it failed travels on past the checks and the trim
    screen = result.stdout
    assert "m2               FAIL" in screen and f"why: {qc['reasons'][0]}" in screen
    assert "exit status 1 (fail_run_on: fail)" in screen
    for session in ("m1", "b1"):  # the other sessions: complete and unchanged
        for name in SESSION_FILES:
            assert (root / "results" / session / name).read_bytes() == (built / "results" / session / name).read_bytes()
    short = json.loads((root / "results" / "short" / "qc.json").read_text())
    assert short["status"] != "fail", short["reasons"]
    assert json.loads((root / "results" / "short" / "noise.json").read_text())["axes"]["az"]["N"]["value"] > 0
    assert "short" in screen and "results/short/report.html" in screen
    comparison = (root / "results" / "comparison" / "report.html").read_text()
    assert "m2" in comparison and "fail" in comparison
    assert assert_outputs_match_schemas(root / "results", repo) == 4 * 6 + 1  # m2's failed samples.parquet too


def test_bad_config_stops_before_any_job_with_one_line(built, tmp_path):
    root = tmp_path / "badcfg"
    shutil.copytree(built, root, symlinks=True)
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["sessions"]["m1"]["raw"] = "raw/nowhere.log"
    config["sessions"]["m2"]["sensor"] = "mpu6051"
    text = yaml.safe_dump(config)
    (root / "config.yaml").write_text(text)
    result = snakemake(root, "-n")
    assert result.returncode != 0
    output = [line for line in (result.stdout + result.stderr).splitlines() if not line.startswith("Using ")]
    lines = text.splitlines()
    raw, sensor = lines.index("    raw: raw/nowhere.log") + 1, lines.index("    sensor: mpu6051") + 1
    known = ", ".join(sorted(config["sensors"]))
    assert output == [  # beside the profile's note: a line a problem
        f"config.yaml:{raw}: sessions.m1.raw: file not found: raw/nowhere.log",
        f"config.yaml:{sensor}: sessions.m2.sensor: unknown sensor 'mpu6051' (known: {known})",
    ]


def test_outputs_are_byte_identical_across_runs(built, tmp_path, repo):
    again = make_project(tmp_path / "again", repo)
    assert snakemake(again).returncode == 0
    for session in ("m1", "m2", "b1"):
        for name in SESSION_FILES:
            assert (built / "results" / session / name).read_bytes() == (
                again / "results" / session / name
            ).read_bytes(), name
    for name in ("report.html", "noise_table.csv"):
        assert (built / "results/comparison" / name).read_bytes() == (again / "results/comparison" / name).read_bytes()


def test_lint_is_clean(repo):
    result = subprocess.run(["snakemake", "--lint"], cwd=repo, capture_output=True, text=True, timeout=300)
    assert "Congratulations" in result.stdout + result.stderr, result.stdout[-2000:]


def test_demo_data_are_reproduced_by_the_simulator(repo, tmp_path):
    result = subprocess.run(
        ["allanflow", "simulate", "--demo", str(tmp_path)], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr
    for path in sorted((repo / "raw").iterdir()):
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name


def test_snakemake_report_builds(built, tmp_path):
    result = subprocess.run(
        ["snakemake", "--report", str(tmp_path / "report.html")], cwd=built, capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "report.html").stat().st_size > 10_000


@pytest.mark.slow
def test_demo_reproduces_the_studys_ranking(repo, tmp_path):
    """The bundled demo is the study's experiment: its comparison says the A302EX is noisier in N on X
    and Y, as the study does, with Table 2's values printed beside this run's; every file it hands on
    validates against its published schema."""
    root = tmp_path / "demo"
    root.mkdir()
    for name in ("Snakefile", "config.yaml"):
        shutil.copy(repo / name, root / name)
    for name in ("workflow", "raw"):
        shutil.copytree(repo / name, root / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    result = snakemake(root)
    assert result.returncode == 0, result.stderr[-3000:]
    html = (root / "results" / "comparison" / "report.html").read_text()
    assert "The study&#39;s Table 2, replayed" in html or "The study's Table 2, replayed" in html
    assert "N on X: <b>reproduced</b>" in html and "N on Y: <b>reproduced</b>" in html
    assert ">2.1063<" in html and ">0.1422<" in html  # Table 2's N of the A302EX and MPU6050 on X, as printed
    session = (root / "results" / "mpu6050_a" / "report.html").read_text()
    assert "Beside the study" in session and ">0.1422<" in session
    assert assert_outputs_match_schemas(root / "results", repo) == 5 * 6  # every session's six contracts


def test_every_check_a_session_reports_can_be_overridden_by_policy(built):
    """qc.policy names are validated against the schema's list: each check the stages write must be on it."""
    import re

    from allanflow.runtime.config import schema

    pattern = schema()["properties"]["qc"]["properties"]["policy"]["propertyNames"]["pattern"]
    names = {c["name"] for qc in (built / "results").glob("*/qc.json") for c in json.loads(qc.read_text())["checks"]}
    assert names and all(re.fullmatch(pattern, name) for name in names), sorted(
        n for n in names if not re.fullmatch(pattern, n)
    )


def test_a_local_run_serves_every_stage_job_from_the_worker(built):
    # the jobs that start while the worker imports wait for it; the comparison comes last
    lines = assert_every_stage_job_served(built / "results")
    assert lines[-1].startswith("compare\tcomparison\t")


def dry_run_with_package(root, package) -> subprocess.CompletedProcess:
    """``snakemake -n`` in ``root`` with the allanflow package imported from ``package``'s folder."""
    env = dict(os.environ, PYTHONPATH=str(package.parent))
    return subprocess.run(["snakemake", "--cores", "2", "-n"], cwd=root, env=env, capture_output=True, text=True)


def test_results_made_by_other_code_are_rerun(built, tmp_path, repo):
    package = tmp_path / "site" / "allanflow"
    shutil.copytree(repo / "workflow" / "allanflow", package, ignore=shutil.ignore_patterns("__pycache__"))
    same = dry_run_with_package(built, package)
    assert "Nothing to be done" in same.stdout + same.stderr, same.stderr[-2000:]  # a copy is the same code
    with open(package / "report" / "plots.py", "a") as source:
        source.write("\n# an edit\n")
    counts = scheduled(dry_run_with_package(built, package))
    per_session = {"ingest": 3, "checks": 3, "trim": 3, "allan": 3, "fit": 3, "export": 3, "report": 3}
    assert counts == per_session | {"compare": 1, "all": 1}


def test_theo1_in_the_kinds_extends_the_fit_beyond_the_last_oadev_tau(built, tmp_path):
    root = tmp_path / "theo1"
    shutil.copytree(built, root, symlinks=True)
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["allan"]["kinds"] = ["theo1"]
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    result = snakemake(root)
    assert result.returncode == 0, result.stderr[-3000:]
    for session in ("m1", "m2", "b1"):
        oadev = pl.read_parquet(root / "results" / session / "allan.parquet")
        theo1 = pl.read_parquet(root / "results" / session / "allan_theo1.parquet")
        quality = json.loads((root / "results" / session / "noise.json").read_text())["fit_quality"]
        for axis, axis_quality in quality.items():
            beyond = theo1.filter((pl.col("axis") == axis) & (pl.col("tau_s") > oadev["tau_s"].max()))
            assert beyond.height > 0 and axis_quality["tau_max_s"] == pytest.approx(beyond["tau_s"].max())


def test_a_local_run_wakes_its_scheduler_only_when_a_job_ends(built, tmp_path):
    # Snakemake's default job rate limiter would add a wake-up per second for every finished job (see
    # workflow/rules/scheduler.smk); with one core, jobs are always waiting, so each wake-up is a pass
    # that logs its ready jobs
    root = with_a_new_session(built, tmp_path)
    result = subprocess.run(
        ["snakemake", "--cores", "1", "--verbose"], cwd=root, capture_output=True, text=True, timeout=900
    )
    assert result.returncode == 0, result.stderr[-3000:]
    jobs = result.stderr.count("\nrule ") + result.stderr.count("\nlocalrule ")
    passes = result.stderr.count("Ready jobs:")
    assert jobs >= 9 and passes <= jobs + 2, (jobs, passes)


@pytest.mark.slow
def test_a_package_edited_while_a_run_is_under_way_leaves_no_result_of_the_edited_code(built, tmp_path, repo):
    # the DAG (and every job's recorded params) holds the digest of the code at the start; the edit lands
    # after that, before any job runs: each job must fail rather than write results under the old digest,
    # so that once the edit is reverted a rerun recomputes them (and equals a fresh run)
    root = tmp_path / "project"
    shutil.copytree(built, root, symlinks=True, ignore=shutil.ignore_patterns("results", ".snakemake"))
    package = tmp_path / "site" / "allanflow"
    shutil.copytree(repo / "workflow" / "allanflow", package, ignore=shutil.ignore_patterns("__pycache__"))
    snakefile = (root / "Snakefile").read_text()
    plots = package / "report" / "plots.py"
    with open(root / "Snakefile", "a") as edit_after_the_dag:
        edit_after_the_dag.write(f"\nopen({str(plots)!r}, 'a').write('\\nPNG_COMPRESS_LEVEL = 4\\n')\n")
    env = dict(os.environ, PYTHONPATH=str(package.parent))
    edited = subprocess.run(["snakemake", "--cores", "2"], cwd=root, env=env, capture_output=True, text=True)
    assert edited.returncode != 0, edited.stderr[-2000:]
    log = (root / "results" / "logs" / "ingest" / "m1.log").read_text()
    assert "the allanflow package changed while this run was under way" in log, log
    assert not list((root / "results").glob("*/report.html"))
    (root / "Snakefile").write_text(snakefile)
    shutil.copy(repo / "workflow" / "allanflow" / "report" / "plots.py", plots)
    rerun = subprocess.run(["snakemake", "--cores", "2"], cwd=root, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    for session in ("m1", "m2", "b1"):
        for name in SESSION_FILES:
            fresh, again = built / "results" / session / name, root / "results" / session / name
            assert again.read_bytes() == fresh.read_bytes(), (session, name)
