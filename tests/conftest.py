"""Shared fixtures: paths of the repository and of the shared reference data, a tiny project, and the
guard that no test changes the test process's environment except through monkeypatch."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from allanflow.stats.simulate import PROFILES, simulate_session
from allanflow.study.recordings import write_beedata, write_mpu6050_log

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REFDATA = SHARED / "refdata" / "stable32"
REALDATA = SHARED / "realdata" / "adis16405"


def environment_changes(before: dict[str, str], cwd: str, path: list[str]) -> list[str]:
    """What differs from a snapshot of the process's environment: a variable changed or removed, one of
    allanflow's or Python's added, the working folder, sys.path (a library's import may add a variable
    of its own with setdefault: that is not a test's doing; pytest sets PYTEST_CURRENT_TEST itself)."""
    changes = [
        f"{name} changed"
        for name in sorted(before.keys() - {"PYTEST_CURRENT_TEST"})
        if os.environ.get(name) != before[name]
    ]
    changes += [
        f"{name} added"
        for name in sorted(os.environ.keys() - before.keys())
        if name.startswith(("ALLANFLOW", "PYTHON"))
    ]
    changes += ["the working folder"] * (os.getcwd() != cwd) + ["sys.path"] * (sys.path != path)
    return changes


@pytest.fixture(scope="session", autouse=True)
def slurm_clients_without_a_controller():
    """Where SLURM's clients are installed (CI installs them for the cluster test), every command the
    suite starts sees an empty SLURM config, so that `scontrol` fails at once as on a machine without
    SLURM. The SLURM executor plugin runs ``scontrol show config`` when Snakemake imports it, at every
    start, and with no controller to answer it waits up to 10 s (docs/development/upstream-slurm-plugin.md).
    The cluster test gives its commands the config of the cluster it brings up."""
    if shutil.which("scontrol") is None:
        yield
        return
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SLURM_CONF", os.devnull)
        yield


@pytest.fixture(autouse=True)
def environment_unchanged(request):
    """Every later test (and every command it starts) must see the environment the suite started with:
    a test changes it only through monkeypatch, which undoes its changes before this check."""
    snapshot = (dict(os.environ), os.getcwd(), list(sys.path))
    yield
    changes = environment_changes(*snapshot)
    if changes:
        os.environ.clear()
        os.environ.update(snapshot[0])  # the next tests run as they would have
        os.chdir(snapshot[1])
        sys.path[:] = snapshot[2]
        pytest.fail(f"{request.node.nodeid} changed the test process's environment: {', '.join(changes)}")


@pytest.fixture
def short_tmp_path() -> Iterator[Path]:
    """A fresh folder in the temporary folder, for a worker's socket folder: a Unix socket's path has at
    most 107 bytes, and pytest's tmp_path can take 90 of them (more under pytest-xdist)."""
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="af-"))
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def refdata() -> Path:
    if not REFDATA.is_dir():
        pytest.skip("../shared/refdata is absent")
    return REFDATA


SESSION_FILES = [
    "samples.parquet",
    "rejects.csv",
    "qc.json",
    "allan.parquet",
    "noise.json",
    "kalibr_imu.yaml",
    "openvins_imu.yaml",
    "vins_imu.yaml",
    "orbslam3_imu.yaml",
    "discrete_noise.json",
    "report.html",
]


def make_project(root: Path, repo: Path) -> Path:
    """A copy of the workflow with three tiny sessions (20 min at 5 Hz) and a matching config."""
    root.mkdir(parents=True, exist_ok=True)
    shutil.copy(repo / "Snakefile", root / "Snakefile")
    shutil.copytree(repo / "profiles", root / "profiles")
    shutil.copytree(repo / "workflow", root / "workflow", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    (root / "raw").mkdir()
    mpu = simulate_session(PROFILES["mpu6050"], 1200, 5.0, seed=1)
    bee = simulate_session(PROFILES["a302ex"], 1200, 5.0, seed=2)
    write_mpu6050_log(root / "raw" / "m1.log.gz", mpu, seed=1)
    write_mpu6050_log(root / "raw" / "m2.log", simulate_session(PROFILES["mpu6050"], 1200, 5.0, seed=3), seed=3)
    write_beedata(root / "raw" / "b1.txt", bee, encoding="gb18030", language="zh")
    config = {
        "sensors": {
            "mpu": {"model": "MPU6050", "format": "mpu6050-serial", "accel_range_g": 2},
            "bee": {"model": "A302EX", "format": "beedata"},
        },
        "sessions": {
            "m1": {"sensor": "mpu", "raw": "raw/m1.log.gz", "warmup": 120, "label": "<script>alert(1)</script>"},
            "m2": {"sensor": "mpu", "raw": "raw/m2.log", "warmup": "auto"},
            "b1": {"sensor": "bee", "raw": "raw/b1.txt", "warmup": 60},
        },
        "allan": {"taus": 5},
        "qc": {"min_kept_s": 300},
    }
    (root / "config.yaml").write_text(yaml.safe_dump(config, allow_unicode=True))
    return root


def snakemake(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["snakemake", "--cores", "2", *args], cwd=root, capture_output=True, text=True, timeout=900)


def scheduled(result: subprocess.CompletedProcess) -> dict[str, int]:
    """Job counts from the 'Job stats' table of a dry run."""
    counts, in_table = {}, False
    for line in result.stdout.splitlines():
        if line.startswith("job ") and "count" in line:
            in_table = True
            continue
        if in_table:
            parts = line.split()
            if len(parts) == 2 and parts[1].isdigit() and parts[0] != "total":
                counts[parts[0]] = int(parts[1])
            elif parts and parts[0] == "total":
                break
    return counts


@pytest.fixture(scope="session")
def built(tmp_path_factory, repo):
    """The tiny project after one full ``snakemake --cores 2`` run (shared by workflow and browser tests)."""
    root = make_project(tmp_path_factory.mktemp("wf") / "project", repo)
    result = snakemake(root)
    assert result.returncode == 0, result.stderr[-3000:]
    return root


def assert_every_stage_job_served(results: Path) -> list[str]:
    """Every stage job of the run (one ``benchmark:`` file each) has its line in the worker's log, with
    exit status 0; returns the lines."""
    from allanflow.runtime.job_client import COMMANDS

    lines = (results / "logs" / "worker.log").read_text().splitlines()
    assert lines and all("\texit 0\t" in line for line in lines), lines
    served = sorted(tuple(line.split("\t")[:2]) for line in lines)
    jobs = sorted((stage, tsv.stem) for stage in COMMANDS for tsv in (results / "benchmarks" / stage).glob("*.tsv"))
    assert served == [job for job in jobs if job != ("compare", "inputs")]  # inputs: a rule's own Python
    return lines


def assert_outputs_match_schemas(results: Path, repo: Path) -> int:
    """Every session's JSON files and Parquet metadata validate against the schemas published in
    docs/schemas/ (with jsonschema, independently of the contracts that wrote them); returns how many
    documents were checked."""
    import jsonschema
    from allanflow.files import read_meta

    def schema(name: str) -> jsonschema.Draft202012Validator:
        return jsonschema.Draft202012Validator(json.loads((repo / "docs" / "schemas" / name).read_text()))

    by_file = {
        "checks.json": schema("checks.schema.json"),
        "qc.json": schema("qc.schema.json"),
        "noise.json": schema("noise.schema.json"),
        "discrete_noise.json": schema("discrete_noise.schema.json"),
    }
    trimmed, allan = schema("trimmed-metadata.schema.json"), schema("allan-metadata.schema.json")
    failure = schema("samples-failure-metadata.schema.json")
    checked = 0
    for folder in sorted(p for p in results.iterdir() if (p / "qc.json").is_file()):
        for name, validator in by_file.items():
            validator.validate(json.loads((folder / name).read_text()))
            checked += 1
        trimmed.validate(read_meta(folder / "trimmed.parquet"))
        for path in folder.glob("allan*.parquet"):
            allan.validate(read_meta(path))
            checked += 1
        samples = read_meta(folder / "samples.parquet")
        if samples.get("status") == "fail":
            failure.validate(samples)
            checked += 1
        checked += 1
    return checked
