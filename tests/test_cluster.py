"""The demo on a real single-node SLURM cluster through Snakemake's slurm executor plugin: the outputs
equal those of a local run, byte for byte."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import slurm

pytestmark = [pytest.mark.slow, pytest.mark.cluster]

# without slurmdbd the plugin's default status query (sacct) never answers; the default 40 s before the
# first status check would make this small run take minutes
SLURM_ARGS = ["--slurm-status-command", "squeue", "--slurm-init-seconds-before-status-checks", "1",
              "--slurm-no-account", "--latency-wait", "5", "--jobs", "2"]  # fmt: skip
HARD_TIMEOUT_S = 900


def demo_project(root: Path, repo: Path) -> Path:
    root.mkdir(parents=True)
    shutil.copy(repo / "Snakefile", root / "Snakefile")
    shutil.copy(repo / "config.yaml", root / "config.yaml")
    shutil.copytree(repo / "raw", root / "raw")
    shutil.copytree(repo / "profiles", root / "profiles")
    shutil.copytree(repo / "workflow", root / "workflow", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    return root


def outputs(root: Path) -> dict[str, bytes]:
    """Every result file except logs and benchmarks (which hold timings), by relative path."""
    results = root / "results"
    return {
        str(p.relative_to(results)): p.read_bytes()
        for p in sorted(results.rglob("*"))
        if p.is_file() and p.relative_to(results).parts[0] not in ("logs", "benchmarks")
    }


def run(root: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    command = ["timeout", str(HARD_TIMEOUT_S), "snakemake", *args]
    return subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, timeout=HARD_TIMEOUT_S + 30)


def test_demo_on_slurm_equals_a_local_run(tmp_path, repo):
    why = slurm.available()
    if why:
        pytest.skip(why)
    local = demo_project(tmp_path / "local", repo)
    cluster = demo_project(tmp_path / "cluster", repo)
    result = run(local, "--workflow-profile", "profiles/default")
    assert result.returncode == 0, result.stderr[-3000:]
    with slurm.single_node_cluster() as cluster_env:
        env = {**os.environ, **cluster_env}
        result = run(cluster, "--workflow-profile", "workflow/profiles/slurm", *SLURM_ARGS, env=env)
        assert result.returncode == 0, result.stderr[-5000:]
        jobs = subprocess.run(["squeue", "-h", "-t", "all", "-o", "%T"], capture_output=True, text=True, env=env)
    states = jobs.stdout.split()
    assert len(states) >= 25 and set(states) == {"COMPLETED"}, states  # 4 sessions x 6 stages + compare
    assert outputs(cluster) == outputs(local)
