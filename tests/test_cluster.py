"""A lab's batch on a real single-node SLURM cluster through the slurm profile: sessions grouped k to a
SLURM job (the profile's group-components), every stage of a group job served by the group's one warm
worker, every output equal to a local run's, byte for byte, and a session whose log fails ingest fails
as data while the other sessions of its group job complete; a group job cancelled while its worker
serves leaves no worker process, and the rerun completes with the local run's outputs.

Run with ALLANFLOW_WORKER=off in the environment, the same test measures the batch without the worker
(every stage its own process; the served assertions then assert that nothing was served)."""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import slurm
import yaml
from allanflow.runtime.job_client import COMMANDS
from allanflow.runtime.job_client import ENV as WORKER_ENV
from allanflow.stats.simulate import PROFILES, simulate_session
from allanflow.study.recordings import write_beedata, write_mpu6050_log

pytestmark = [pytest.mark.slow, pytest.mark.cluster]

# without slurmdbd the plugin's default status query (sacct) never answers, and its default 40 s before
# the first status check would make a short run take minutes; --jobs 2: the test node has 2 CPUs
SLURM_ARGS = [
    "--slurm-status-command",
    "squeue",
    "--slurm-init-seconds-before-status-checks",
    "1",
    "--slurm-no-account",
    "--latency-wait",
    "5",
    "--jobs",
    "2",
]
HARD_TIMEOUT_S = 900
BATCH = 20  # sessions of the batch, 10 min x 100 Hz each
BAD = "s07"  # its log is not a log: ingest fails it
KILLED = ("s00", "s01", "s02")  # the sessions of the group job that is cancelled
SUBMITTED = re.compile(r"submitted with SLURM jobid (\d+)")


def copy_workflow(root: Path, repo: Path) -> Path:
    root.mkdir(parents=True)
    shutil.copy(repo / "Snakefile", root / "Snakefile")
    shutil.copytree(repo / "profiles", root / "profiles")
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    shutil.copytree(repo / "workflow", root / "workflow", ignore=ignore)
    return root


def write_batch(raw: Path, sessions: int = BATCH, bad: str | None = BAD) -> dict[str, dict]:
    """``sessions`` simulated 10 min x 100 Hz logs in ``raw`` (every fifth one a BeeData export in
    GB18030, the others MPU6050 serial logs), ``bad`` garbage; returns their config entries."""
    raw.mkdir(parents=True)
    entries = {}
    for k in range(sessions):
        name = f"s{k:02d}"
        if k % 5 == 4:
            record = simulate_session(PROFILES["a302ex"], 600, 100.0, seed=k)
            path = write_beedata(raw / f"{name}.txt", record, encoding="gb18030", language="zh")
            sensor = "bee"
        else:
            record = simulate_session(PROFILES["mpu6050"], 600, 100.0, seed=k)
            path = write_mpu6050_log(raw / f"{name}.log", record, seed=k)
            sensor = "mpu"
        if name == bad:
            path.write_bytes(b"\x00\x01garbage" * 1000)
        entries[name] = {"sensor": sensor, "raw": f"raw/{path.name}", "warmup": 60}
    return entries


def batch_config(entries: dict[str, dict]) -> dict:
    return {
        "sensors": {
            "mpu": {"model": "MPU6050", "format": "mpu6050-serial", "accel_range_g": 2},
            "bee": {"model": "A302EX", "format": "beedata"},
        },
        "sessions": entries,
        "allan": {"taus": 5},
        "qc": {"min_kept_s": 300},
    }


def batch_project(root: Path, repo: Path, raw: Path, entries: dict[str, dict]) -> Path:
    """A copy of the workflow whose config holds ``entries``, with the logs of ``raw``."""
    copy_workflow(root, repo)
    shutil.copytree(raw, root / "raw")
    (root / "config.yaml").write_text(yaml.safe_dump(batch_config(entries), allow_unicode=True))
    return root


def outputs(root: Path) -> dict[str, bytes]:
    """Every result file except logs and benchmarks (which hold timings), by relative path."""
    results = root / "results"
    return {
        str(p.relative_to(results)): p.read_bytes()
        for p in sorted(results.rglob("*"))
        if p.is_file() and p.relative_to(results).parts[0] not in ("logs", "benchmarks")
    }


def run(root: Path, *args: str, env: dict | None = None) -> tuple[subprocess.CompletedProcess, float]:
    """The Snakemake run and its wall time (s)."""
    command = ["timeout", str(HARD_TIMEOUT_S), "snakemake", *args]
    start = time.perf_counter()
    result = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, timeout=HARD_TIMEOUT_S + 30)
    return result, time.perf_counter() - start


def profile_group_size(repo: Path) -> int:
    """k: the sessions one SLURM job runs, as the slurm profile sets it."""
    profile = yaml.safe_load((repo / "workflow" / "profiles" / "slurm" / "config.yaml").read_text())
    (k,) = (int(entry.split("=")[1]) for entry in profile["group-components"] if entry.startswith("session="))
    return k


def group_sessions(log: str) -> list[set[str]]:
    """The sessions of each group job, from Snakemake's log of the run (a 'Group job' line, then the
    member jobs with their wildcards)."""
    groups: list[set[str]] = []
    for line in log.splitlines():
        if "Group job session" in line:
            groups.append(set())
        elif groups and (found := re.search(r"wildcards: session=(\w+)", line)):
            groups[-1].add(found.group(1))
        elif line.startswith("rule ") or line.startswith("localrule "):
            groups.append(set())  # a job outside any group ends the listing of the last one
    return [g for g in groups if g]


def served_jobs(root: Path) -> dict[str, list[tuple[str, str]]]:
    """Per SLURM job, the (stage, session) its worker served with exit status 0, from the job logs."""
    served = {}
    for log in sorted((root / "results" / "logs" / "jobs").glob("*.log")):
        lines = [line.split("\t") for line in log.read_text().splitlines()]
        served[log.stem] = sorted((f[0], f[1]) for f in lines if f[0] in COMMANDS and f[2] == "exit 0")
    return served


def stage_jobs(root: Path) -> list[tuple[str, str]]:
    """Every (stage, session) job of the run: one benchmark file each."""
    benchmarks = root / "results" / "benchmarks"
    return sorted((s, tsv.stem) for s in COMMANDS for tsv in (benchmarks / s).glob("*.tsv") if s != "compare")


def job_cpu_s(root: Path, job: str) -> float:
    """The CPU seconds of a SLURM job: its Snakemakes' lines in its log (each with what it started)."""
    lines = (root / "results" / "logs" / "jobs" / f"{job}.log").read_text().splitlines()
    return sum(float(line.split("\t")[2].split()[1]) for line in lines if line.startswith("snakemake\t"))


def job_times(env: dict) -> dict[str, tuple[str, float]]:
    """Per SLURM job of the test cluster: its state and wall time (s), from squeue's start and end."""
    from datetime import datetime

    out = subprocess.run(["squeue", "-h", "-t", "all", "-o", "%i %T %S %e"], capture_output=True, text=True, env=env)
    times = {}
    for line in out.stdout.splitlines():
        job, state, start, end = line.split()
        wall = (datetime.fromisoformat(end) - datetime.fromisoformat(start)).total_seconds() if "T" in end else 0.0
        times[job] = (state, wall)
    return times


def worker_processes(root: Path) -> list[int]:
    """The processes running ``allanflow worker`` in the folder ``root`` (the workers of its jobs)."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
            cwd = os.readlink(proc / "cwd")
        except OSError:
            continue
        if len(argv) > 2 and argv[1].endswith(b"allanflow") and argv[2] == b"worker" and cwd == str(root):
            found.append(int(proc.name))
    return found


def session_status(root: Path, session: str) -> str:
    import json

    return json.loads((root / "results" / session / "qc.json").read_text())["status"]


def test_a_batch_on_slurm_submits_one_job_per_k_sessions_and_equals_a_local_run(tmp_path, repo):
    why = slurm.available()
    if why:
        pytest.skip(why)
    entries = write_batch(tmp_path / "raw")
    local = batch_project(tmp_path / "local", repo, tmp_path / "raw", entries)
    cluster = batch_project(tmp_path / "cluster", repo, tmp_path / "raw", entries)
    local_run, local_s = run(local, "--workflow-profile", "profiles/default")
    # the bad session fails the run (fail_run_on: fail) after every job succeeded
    assert local_run.returncode == 1 and "fail_run_on: fail" in local_run.stdout + local_run.stderr, local_run.stderr[
        -3000:
    ]
    serving = os.environ.get(WORKER_ENV) != "off"
    killed = batch_project(tmp_path / "killed", repo, tmp_path / "raw", {s: entries[s] for s in KILLED})
    with slurm.single_node_cluster() as cluster_env:
        env = {**os.environ, **cluster_env}
        load = os.getloadavg()[0]
        cluster_run, cluster_s = run(cluster, "--workflow-profile", "workflow/profiles/slurm", *SLURM_ARGS, env=env)
        load = (load + os.getloadavg()[0]) / 2
        times = job_times(env)
        print(
            f"\nworker {'on' if serving else 'off'}, load {load:.1f}: local {local_s:.0f} s, single-node SLURM "
            f"{cluster_s:.0f} s",
            file=sys.stderr,
        )
        assert cluster_run.returncode == 1, (cluster_run.stdout + cluster_run.stderr)[-5000:]  # fail_run_on: fail
        assert_batch(cluster, local, repo, cluster_run.stdout + cluster_run.stderr, times, serving)
        a_killed_group_job_leaves_no_worker_and_reruns_cleanly(killed, env, serving)
    by_session = {path: data for path, data in outputs(local).items() if path.split("/")[0] in KILLED}
    assert by_session and {p: d for p, d in outputs(killed).items() if p.split("/")[0] in KILLED} == by_session


def assert_batch(cluster: Path, local: Path, repo: Path, log: str, times: dict, serving: bool) -> None:
    """The batch's SLURM jobs (one per k sessions and the comparison, all completed, every stage of a
    group served by the group's worker), the bad session's group, and every output equal to the local
    run's; prints each job's wall and CPU."""
    assert "fail_run_on: fail" in log, log[-5000:]
    assert "Error in group" not in log and "Error in rule" not in log, log[-5000:]
    k = profile_group_size(repo)
    submitted = SUBMITTED.findall(log)
    assert len(submitted) == math.ceil(BATCH / k) + 1 <= 8, submitted  # the groups and the comparison
    assert {times[job][0] for job in submitted} == {"COMPLETED"}, times
    walls = [round(times[job][1]) for job in submitted]
    cpus = [round(job_cpu_s(cluster, job), 1) for job in submitted]
    print(f"SLURM jobs' wall {walls} s, CPU {cpus} s", file=sys.stderr)
    served = served_jobs(cluster)
    if serving:  # every stage job of a group served by its group job's worker, the comparison not
        assert sorted(j for job in submitted for j in served.get(job, [])) == stage_jobs(cluster), served
        assert sum(1 for job in submitted if served.get(job)) == math.ceil(BATCH / k)
    else:
        assert not any(served.values()), served

    groups = group_sessions(log)
    assert sorted(len(g) for g in groups) == sorted([k] * (BATCH // k) + ([BATCH % k] if BATCH % k else []))
    (with_bad,) = (g for g in groups if BAD in g)
    assert session_status(cluster, BAD) == "fail"
    assert all(session_status(cluster, s) != "fail" for s in with_bad - {BAD})
    assert all((cluster / "results" / s / "report.html").is_file() for s in with_bad)
    assert outputs(cluster) == outputs(local)


def a_killed_group_job_leaves_no_worker_and_reruns_cleanly(root: Path, env: dict, serving: bool) -> None:
    """A group job of three sessions, cancelled (scancel) once its worker has served the first session:
    no worker process of it survives, and the rerun completes with every session's outputs equal to
    the local run's (compared by the caller through ``root``)."""
    args = [
        "--workflow-profile",
        "workflow/profiles/slurm",
        *SLURM_ARGS,
        "--group-components",
        f"session={len(KILLED)}",
    ]
    command = ["timeout", str(HARD_TIMEOUT_S), "snakemake", *args]
    first = subprocess.Popen(command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline, done = time.monotonic() + HARD_TIMEOUT_S, []
    while time.monotonic() < deadline and first.poll() is None:
        done = stage_jobs(root) if not serving else [j for jobs in served_jobs(root).values() for j in jobs]
        if len(done) >= len(COMMANDS) - 1:  # the first session's seven stages
            break
        time.sleep(1)
    running = subprocess.run(["squeue", "-h", "-t", "running", "-o", "%i"], capture_output=True, text=True, env=env)
    jobs = running.stdout.split()
    assert len(done) >= len(COMMANDS) - 1 and len(jobs) == 1 and first.poll() is None, (done, jobs)
    assert bool(worker_processes(root)) == serving  # the group job's worker, serving its second session
    subprocess.run(["scancel", *jobs], env=env, check=True)
    log, _ = first.communicate(timeout=HARD_TIMEOUT_S)
    assert first.returncode != 0, log[-3000:]
    deadline = time.monotonic() + 60  # SIGTERM, then SIGKILL after SLURM's KillWait (30 s)
    while worker_processes(root) and time.monotonic() < deadline:
        time.sleep(1)
    assert not worker_processes(root)
    rerun, _ = run(root, *args, env=env)
    assert rerun.returncode == 0, (rerun.stdout + rerun.stderr)[-5000:]
    assert not worker_processes(root)
