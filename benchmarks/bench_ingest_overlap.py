"""What parsing two pieces of a text log at once buys the ingest stage: the stage's command
(``allanflow ingest``: text to samples.parquet + rejects.csv) on the logs of bench_ingest.py, each run
in a fresh process as Snakemake starts it, with the pieces parsed on two threads
(``ingest.lines.mapped_ahead``, as the stage runs) and one piece at a time (the same helper with one
thread), interleaved.

Prints per file the wall and CPU seconds (every thread's, the interpreter's start-up included) of each
by median and the median of the paired ratios (two threads / one, each round's pair run back to back:
a busy spell of the shared machine hits both alike).

    nice python benchmarks/bench_ingest_overlap.py [--shapes numbers,beedata] [--repeat 9]
        [--dir /tmp/allanflow-bench]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ingest import SENSORS, SHAPES, write_logs  # noqa: E402
from harness import machine_line  # noqa: E402

# the stage's command with the number of pieces parsed at once set (the benchmark's only change to it)
COMMAND = """
import functools, sys
from allanflow.ingest import lines, raw_logs
raw_logs.mapped_ahead = functools.partial(lines.mapped_ahead, workers=int(sys.argv[1]))
from allanflow.cli import main
sys.exit(main(sys.argv[2:]))
"""


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def ingest_once(path: Path, shape: str, workers: int, out: Path) -> tuple[float, float]:
    """Wall and CPU seconds of the stage's command on ``path`` with ``workers`` pieces parsed at once."""
    samples, rejects = out / "samples.parquet", out / "rejects.csv"
    settings = json.dumps({"sensor": SENSORS[shape], "session": "bench"})
    args = ["ingest", "--raw", str(path), "--settings", settings, "--samples", str(samples), "--rejects", str(rejects)]
    started, cpu = time.perf_counter(), children_cpu_s()
    subprocess.run([sys.executable, "-c", COMMAND, str(workers), *args], check=True, capture_output=True)
    figures = time.perf_counter() - started, children_cpu_s() - cpu
    samples.unlink()  # as Snakemake removes a job's outputs before it runs
    rejects.unlink()
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", default=SHAPES, help=f"file shapes, comma-separated (default {SHAPES})")
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--dir", default="/tmp/allanflow-bench")
    args = parser.parse_args()
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    print(machine_line())
    with tempfile.TemporaryDirectory() as out:
        for shape in args.shapes.split(","):
            clean, dirty, _ = write_logs(folder, shape, 100)
            for label, path in (("clean", clean), ("1 % garbage", dirty)):
                ingest_once(path, shape, 2, Path(out))  # the page cache warm for both
                runs: dict[int, list[tuple[float, float]]] = {1: [], 2: []}
                for round_ in range(args.repeat):
                    for workers in (2, 1) if round_ % 2 else (1, 2):
                        runs[workers].append(ingest_once(path, shape, workers, Path(out)))
                pairs = list(zip(runs[2], runs[1]))
                wall = statistics.median(two[0] / one[0] for two, one in pairs)
                cpu = statistics.median(two[1] / one[1] for two, one in pairs)
                medians = {w: [statistics.median(r[k] for r in runs[w]) for k in (0, 1)] for w in runs}
                print(
                    f"{shape} {label}: two pieces at once {medians[2][0]:.3f} s wall, {medians[2][1]:.3f} s CPU;"
                    f" one at a time {medians[1][0]:.3f} s, {medians[1][1]:.3f} s;"
                    f" paired ratio {wall:.2f}x the wall, {cpu:.2f}x the CPU",
                    flush=True,
                )


if __name__ == "__main__":
    main()
