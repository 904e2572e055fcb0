"""Scale: wall time and peak RSS per stage for one very large session or for many ordinary ones.

Generates the workload with the simulator's noise model, writes it as mpu6050-serial logs (raw counts,
the csv-header dialect), builds a project in --dir (a copy of this workflow plus a config), runs
``snakemake --cores 2`` with the default profile and prints, per stage, the summed wall time and the
largest peak RSS of any of its jobs (from the rules' ``benchmark:`` files), then the total wall time, the
CPU seconds of the whole run and the machine (cores, load average before and after: a shared machine's
load slows every figure). A job served by the run's worker (allanflow.runtime.worker) is measured by the
worker's line for it in results/logs/worker.log (its benchmark file sees only the job's waiting process).

    python benchmarks/bench_scale.py large [--hours 24] [--rate-hz 1000]   # one 24 h x 1 kHz session
    python benchmarks/bench_scale.py many [--sessions 100] [--hours 2] [--rate-hz 100] [--mixed]
    python benchmarks/bench_scale.py dag [--sessions 1000]                 # time of `snakemake -n`

``--versus "ARGS"`` (many) runs the same workload a second time, from scratch, with ARGS added to
Snakemake's command line, and prints both runs and the ratio of their wall times: for instance
``--versus "--max-jobs-per-timespan 101/1s"`` keeps Snakemake's job rate limiter, which
workflow/rules/scheduler.smk drops only at its default limit.

Every output file's SHA-256 (results/, the logs and benchmark files aside) is written to
<dir>/<workload>/outputs.sha256; ``--baseline FILE`` compares this run's outputs with such a file
written by another version of the code, file by file, and prints what differs.

Not part of the test suite: the large run needs ~10 GB of disk and several minutes.
"""

from __future__ import annotations

import argparse
import hashlib
import resource
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "workflow"))

sys.path.insert(0, str(REPO / "benchmarks"))

from allanflow.stats.simulate import PROFILES, noise_series  # noqa: E402
from allanflow.units import MPU6050_ACCEL_LSB_PER_G, MPU6050_GYRO_LSB_PER_DPS, STANDARD_GRAVITY  # noqa: E402
from harness import machine_line  # noqa: E402

HEADER = ["sample", "time_ms", "dt_ms", "ax_raw", "ay_raw", "az_raw", "temp_raw", "gx_raw", "gy_raw", "gz_raw"]
STAGES = ("ingest", "checks", "trim", "allan", "fit", "export", "report", "compare")
BLOCK = 1 << 22  # samples generated and written at a time


def write_log(path: Path, hours: float, rate_hz: float, seed: int) -> int:
    """An MPU6050 serial log (csv-header dialect, raw counts at +-2 g / 250 deg/s) of a static sensor:
    white noise and a random walk per axis at the simulator's MPU6050 magnitudes, with a flicker
    floor on short records, written block by block so any length fits in memory. Returns bytes."""
    rng = np.random.default_rng(seed)
    n = int(hours * 3600 * rate_hz)
    profile = PROFILES["mpu6050"]
    terms = {**profile.accel, **profile.gyro}
    lsb = {a: MPU6050_ACCEL_LSB_PER_G[2] / STANDARD_GRAVITY for a in profile.accel}
    lsb |= {g: MPU6050_GYRO_LSB_PER_DPS[250] * 180 / np.pi for g in profile.gyro}
    walk = dict.fromkeys(terms, 0.0)
    period_ms = 1000.0 / rate_hz
    with open(path, "wb") as out:
        out.write(b"# logger=bench_scale\n" + ",".join(HEADER).encode() + b"\n")
        for start in range(0, n, BLOCK):
            size = min(BLOCK, n - start)
            k = np.arange(start, start + size)
            block = {"sample": k, "time_ms": np.round(k * period_ms).astype(np.int64) % (1 << 32)}
            block["dt_ms"] = np.full(size, int(round(period_ms)))
            for axis, t in terms.items():
                if n <= BLOCK:  # short records get the full model, flicker included
                    y = noise_series(n, rate_hz, t, rng)
                else:
                    rate_walk = walk[axis] + np.cumsum(rng.standard_normal(size) * t.K / np.sqrt(rate_hz))
                    walk[axis] = float(rate_walk[-1])  # carried into the next block
                    y = rng.standard_normal(size) * t.N * np.sqrt(rate_hz) + rate_walk
                y += STANDARD_GRAVITY if axis == profile.gravity_axis else 0.0
                block[f"{axis}_raw"] = np.clip(np.round(y * lsb[axis]), -32768, 32767).astype(np.int16)
            block["temp_raw"] = np.full(size, -1200, dtype=np.int16)
            pl.DataFrame(block).select(HEADER).write_csv(out, include_header=False)
    return path.stat().st_size


def make_project(folder: Path, sessions: dict[str, Path], warmup_step_s: int = 0) -> Path:
    """A project of the ``sessions`` (name -> log); session k's warm-up cut is k * ``warmup_step_s``
    seconds (0: none), so a step gives every session a record length of its own."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    shutil.copy(REPO / "Snakefile", folder / "Snakefile")
    shutil.copytree(REPO / "profiles", folder / "profiles")
    shutil.copytree(REPO / "workflow", folder / "workflow", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    (folder / "raw").mkdir()
    for name, log in sessions.items():
        (folder / "raw" / f"{name}.log").symlink_to(log.resolve())
    config = {
        "sensors": {
            "mpu": {"model": "MPU6050 (bench)", "format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250}
        },
        "sessions": {
            name: {"sensor": "mpu", "raw": f"raw/{name}.log", "warmup": k * warmup_step_s}
            for k, name in enumerate(sessions)
        },
        "allan": {"taus": 10},
    }
    (folder / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    return folder


def run_snakemake(project: Path, *args: str) -> tuple[float, float]:
    """Wall seconds and CPU seconds (user + system, every process of the run) of one Snakemake run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(
        ["snakemake", "--workflow-profile", "profiles/default", *args],
        cwd=project,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def worker_jobs(project: Path) -> dict[tuple[str, str], dict]:
    """Per (stage, session) served by the worker: its CPU seconds and peak RSS (MB), from its log (a job
    it refused ran in its own process, which the job's benchmark file measures)."""
    log = project / "results" / "logs" / "worker.log"
    jobs = {}
    for line in log.read_text().splitlines() if log.exists() else []:
        if "\trefused: " in line:
            continue
        stage, session, _, _, cpu, rss = line.split("\t")
        jobs[(stage, session)] = {"cpu_s": float(cpu.split()[1]), "max_rss_mb": float(rss.split()[2])}
    return jobs


def stage_table(project: Path) -> pl.DataFrame:
    """Per stage: jobs, summed wall time and CPU time (s) and the largest peak RSS (MB) of its jobs."""
    served = worker_jobs(project)
    rows = []
    for stage in STAGES:
        for tsv in sorted((project / "results" / "benchmarks" / stage).glob("*.tsv")):
            row = pl.read_csv(tsv, separator="\t").row(0, named=True)
            job = served.get((stage, "comparison" if stage == "compare" else tsv.stem))
            if stage == "compare" and tsv.stem == "inputs":
                job = None
            cpu, rss = (job["cpu_s"], job["max_rss_mb"]) if job else (row["cpu_time"], row["max_rss"])
            rows.append(
                {"stage": stage, "s": float(row["s"]), "cpu_s": float(cpu or 0.0), "max_rss_mb": float(rss or 0.0)}
            )
    frame = pl.DataFrame(rows)
    return (
        frame.group_by("stage", maintain_order=True)
        .agg(
            pl.len().alias("jobs"), pl.col("s").sum().alias("wall_s"), pl.col("cpu_s").sum(), pl.col("max_rss_mb").max()
        )
        .sort(pl.col("stage").replace_strict(list(STAGES), list(range(len(STAGES)))))
    )


def report(title: str, project: Path, total: tuple[float, float], machine_before: str) -> None:
    wall, cpu = total
    print(title)
    table = stage_table(project)
    for row in table.iter_rows(named=True):
        print(
            f"  {row['stage']:8s} {row['jobs']:4d} jobs  {row['wall_s']:8.1f} s  cpu {row['cpu_s']:7.1f} s"
            f"  peak RSS {row['max_rss_mb']:7.0f} MB"
        )
    served = len(worker_jobs(project))
    print(f"  jobs served by the worker: {served}" if served else "  no worker (every job its own process)")
    print(f"  total wall time {wall:.1f} s ({wall / 60:.1f} min) with --cores 2; CPU of the whole run {cpu:.1f} s")
    outside = cpu - float(table["cpu_s"].sum())
    print(f"  CPU outside the stages' work (Snakemake, the jobs' shells, their waiting processes): {outside:.1f} s")
    print(f"  before: {machine_before}")
    print(f"  after:  {machine_line()}")
    pages = sorted((project / "results").glob("*/report.html"))
    print(f"  largest HTML page {max(p.stat().st_size for p in pages) / 1e6:.2f} MB")


def output_manifest(project: Path) -> dict[str, str]:
    """SHA-256 of every file the run wrote under results/, by its path there (logs and benchmarks aside:
    they hold timings)."""
    results = project / "results"
    return {
        str(path.relative_to(results)): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(results.rglob("*"))
        if path.is_file() and path.relative_to(results).parts[0] not in ("logs", "benchmarks")
    }


def compare_outputs(project: Path, baseline: Path | None) -> None:
    """Write the run's manifest beside it; with a baseline manifest, say whether every file is the same."""
    manifest = output_manifest(project)
    (project / "outputs.sha256").write_text("".join(f"{h}  {p}\n" for p, h in manifest.items()))
    if baseline is None:
        print(f"  outputs: {len(manifest)} files, SHA-256 in {project / 'outputs.sha256'}")
        return
    expected = dict(reversed(line.split("  ", 1)) for line in baseline.read_text().splitlines())
    differ = sorted(p for p in manifest.keys() | expected.keys() if manifest.get(p) != expected.get(p))
    if differ:
        print(f"  outputs: {len(differ)} of {len(manifest)} files differ from {baseline}: {', '.join(differ[:10])}")
    else:
        print(f"  outputs: all {len(manifest)} files byte-identical to {baseline}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workload", choices=("large", "many", "dag"))
    parser.add_argument("--hours", type=float)
    parser.add_argument("--rate-hz", type=float)
    parser.add_argument("--sessions", type=int)
    parser.add_argument("--dir", type=Path, default=Path("/tmp/allanflow-scale"))
    parser.add_argument(
        "--mixed", action="store_true", help="many: cut session k's first 6k seconds, so no two records share a length"
    )
    parser.add_argument("--baseline", type=Path, help="an outputs.sha256 of another run to compare with")
    parser.add_argument("--versus", help="many: Snakemake options of a second run, compared side by side")
    args = parser.parse_args()
    data = args.dir / "data"
    data.mkdir(parents=True, exist_ok=True)
    if args.workload == "large":
        hours, rate = args.hours or 24.0, args.rate_hz or 1000.0
        log = data / f"large_{hours:g}h_{rate:g}hz.log"
        if not log.exists():
            start = time.perf_counter()
            size = write_log(log, hours, rate, seed=1)
            print(f"wrote {log} ({size / 1e9:.2f} GB) in {time.perf_counter() - start:.0f} s")
        project = make_project(args.dir / "large", {"large": log})
        machine = machine_line()
        total = run_snakemake(project, "--cores", "2")
        title = f"one session, {hours:g} h at {rate:g} Hz, 6 channels ({log.stat().st_size / 1e9:.2f} GB of text)"
        report(title, project, total, machine)
        compare_outputs(project, args.baseline)
    elif args.workload == "many":
        count, hours, rate = args.sessions or 100, args.hours or 2.0, args.rate_hz or 100.0
        logs = {}
        for i in range(count):
            logs[f"s{i:03d}"] = data / f"many_{hours:g}h_{rate:g}hz_{i:03d}.log"
            if not logs[f"s{i:03d}"].exists():
                write_log(logs[f"s{i:03d}"], hours, rate, seed=100 + i)
        mix = ", each cut to a length of its own" if args.mixed else ""
        title = f"{count} sessions of {hours:g} h at {rate:g} Hz{mix}"
        runs = [[]] + ([shlex.split(args.versus)] if args.versus else [])
        totals = []
        for extra in runs:
            project = make_project(args.dir / "many", logs, warmup_step_s=6 if args.mixed else 0)
            machine = machine_line()
            totals.append(run_snakemake(project, "--cores", "2", *extra))
            report(title + (f", with {' '.join(extra)}" if extra else ""), project, totals[-1], machine)
            compare_outputs(project, args.baseline)
        if args.versus:
            (wall, cpu), (versus_wall, versus_cpu) = totals
            print(f"with {args.versus} / without: wall {versus_wall / wall:.2f}, CPU {versus_cpu / cpu:.2f}")
    else:
        count = args.sessions or 1000
        log = data / "tiny.log"
        if not log.exists():
            write_log(log, 0.05, 10.0, seed=1)
        project = make_project(args.dir / "dag", {f"s{i:04d}": log for i in range(count)})
        total, _ = run_snakemake(project, "-n", "--cores", "2")
        print(f"DAG of {count} sessions ({count * 6 + 1} jobs) built by snakemake -n in {total:.1f} s")


if __name__ == "__main__":
    main()
