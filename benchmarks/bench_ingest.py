"""Ingest throughput against polars.read_csv of the same file, measured side by side in the same run,
on every built-in text format.

For each shape and size swept (100 MB by default), writes a clean log and a copy with 1 % garbage
lines, then times `polars.read_csv` of the file (the baseline, in a fresh process after importing
polars: only the read is timed) and the ingest stage's own command, ``allanflow ingest`` (text to
samples.parquet + rejects.csv), in a fresh process, wall time. The command's start-up (the interpreter,
its imports, the stage's fixed costs) is subtracted: the same command on the file's first 200 lines,
timed in the same rounds (its median is subtracted from each run). The contenders run interleaved,
--repeat times each (a busy spell on the shared machine hits them alike); each figure is given as best
and median, and the stage's ratio to the baseline by median is the figure the README quotes. The same
ratio of CPU seconds (every thread's; polars' read alone, the stage's net of its start-up's) follows
it: on a shared machine it swings far less than the wall time.

Shapes: ``mpu`` an MPU6050 serial CSV (raw integer counts, 10 columns, format mpu6050-serial);
``beedata`` a BeeData export (key/value header block, CRLF, t and three accelerations in g);
``float`` a generic CSV of float text in m/s^2 and rad/s (7 columns, format csv with columns:);
``mpuwrap`` the MPU6050 log with a 16-bit millis() stamp that wraps every 65.5 s, so every chunk goes
through the time base's unwrap. (A numba kernel, ingest.unwrap_kernel, ran here as a further contender
up to commit 19f8a4a: in a fresh process it took 17-54 % longer than the numpy unwrap, numba's import
included, and was removed.)
``--before DIR`` adds the stage of another checkout (its ``workflow`` folder), to show a change is not
slower there.

    nice python benchmarks/bench_ingest.py [--sizes 100,300] [--shapes mpu,beedata,float,mpuwrap]
        [--repeat 3] [--dir /tmp/allanflow-bench] [--before /path/to/checkout]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import polars as pl

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import Timing, interleaved, machine_line, ratio_line  # noqa: E402

MPU_SENSOR = {"format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250}
FLOAT_SENSOR = {
    "format": "csv",
    "columns": {"t": "time_s", "ax": "ax", "ay": "ay", "az": "az", "gx": "gx", "gy": "gy", "gz": "gz"},
}
SENSORS = {
    "mpu": MPU_SENSOR,
    "mpuwrap": MPU_SENSOR,
    "hoststamp": MPU_SENSOR,
    "i2cdevlib": MPU_SENSOR | {"rate_hz": 100.0},
    "numbers": MPU_SENSOR,
    "float": FLOAT_SENSOR,
    "beedata": {"format": "beedata"},
    "phyphox": {"format": "csv", "preset": "phyphox"},
    "phyphoxcomma": {"format": "csv", "preset": "phyphox"},
    "sensorlogger": {"format": "csv", "preset": "sensor-logger"},
    "arduino": {"format": "csv", "preset": "arduino"},
}
SHAPES = ",".join(SENSORS)
BYTES_PER_LINE = {
    "mpu": 48,
    "mpuwrap": 45,
    "hoststamp": 63,
    "i2cdevlib": 28,
    "numbers": 31,
    "float": 63,
    "beedata": 36,
    "phyphox": 64,
    "phyphoxcomma": 64,
    "sensorlogger": 77,
    "arduino": 63,
}  # about (measured), so that a file is at least its size
HEADER_LINES = {"beedata": 6}  # lines before the column names (polars skips them)
# how polars.read_csv is told the file's layout (the baseline reads every line's fields)
POLARS_OPTIONS = {
    "i2cdevlib": {"separator": "\t", "has_header": False},
    "numbers": {"separator": " ", "has_header": False},
    "phyphoxcomma": {"separator": ";", "decimal_comma": True},
    "arduino": {"has_header": False},
}
GARBAGE = "FIFO overflow! \x13\x7f"
STARTUP_LINES = 200  # the start-up file: the first lines of the log, through the same command


def mpu_frame(n: int, rng: np.random.Generator, wrap_ms: int | None = None) -> pl.DataFrame:
    counts = rng.normal(0, 60, size=(n, 6)).astype(np.int64) + np.array([0, 0, 16384, 0, 0, 0])
    time_ms = np.arange(n) * 10
    return pl.DataFrame(
        {
            "sample": np.arange(n),
            "time_ms": time_ms % wrap_ms if wrap_ms else time_ms,
            "dt_ms": np.full(n, 10),
            "ax_raw": counts[:, 0],
            "ay_raw": counts[:, 1],
            "az_raw": counts[:, 2],
            "temp_raw": np.full(n, -1200),
            "gx_raw": counts[:, 3],
            "gy_raw": counts[:, 4],
            "gz_raw": counts[:, 5],
        }
    )


def float_frame(n: int, rng: np.random.Generator) -> pl.DataFrame:
    accel = rng.normal(0, 0.02, size=(n, 3)) + np.array([0.0, 0.0, 9.80665])
    gyro = rng.normal(0, 0.001, size=(n, 3))
    text = {f"a{x}": accel[:, i] for i, x in enumerate("xyz")} | {f"g{x}": gyro[:, i] for i, x in enumerate("xyz")}
    frame = pl.DataFrame({"time_s": np.arange(n) * 0.005, **text})
    return frame.select(pl.col("time_s").round(3), *(pl.col(c).round(6) for c in text))


def beedata_frame(n: int, rng: np.random.Generator) -> pl.DataFrame:
    accel = rng.normal(0, 0.002, size=(n, 3)) + np.array([0.0, 0.0, 1.0])  # in g
    frame = pl.DataFrame({"t": np.arange(n) * 0.01, "x": accel[:, 0], "y": accel[:, 1], "z": accel[:, 2]})
    return frame.select(pl.col("t").round(3), *(pl.col(c).round(6) for c in "xyz"))


MPU_BANNER = "Initializing I2C devices...\nTesting device connections...\nMPU6050 connection successful\n"
PHYPHOX_NAMES = ["Time (s)", *(f"Acceleration {x} (m/s^2)" for x in "xyz"), *(f"Gyroscope {x} (rad/s)" for x in "xyz")]


def header_of(shape: str, frame: pl.DataFrame) -> str:
    """The log's lines before its rows: BeeData's own header block (as the simulator writes it, English),
    the i2cdevlib sketch's banner, the apps' header rows."""
    if shape == "beedata":
        from allanflow.study.recordings import beedata_text

        small = pl.DataFrame({"t": np.arange(3) * 0.01, "ax": [0.0] * 3, "ay": [0.0] * 3, "az": [9.8] * 3})
        head = beedata_text(small, language="en", unit="g", faults=False).split("\r\n")[: HEADER_LINES["beedata"] + 1]
        return "\r\n".join(head) + "\r\n"
    if shape == "i2cdevlib":
        return MPU_BANNER
    if shape in ("numbers", "arduino"):
        return "# logger=bench\n"
    if shape == "hoststamp":
        return "10:00:00.000 -> " + ",".join(frame.columns) + "\n"
    if shape.startswith("phyphox"):
        separator = ";" if shape == "phyphoxcomma" else ","
        return separator.join(f'"{name}"' for name in PHYPHOX_NAMES) + "\n"
    if shape == "sensorlogger":
        return "time,seconds_elapsed,z,y,x\n"
    return "# logger=bench\n" + ",".join(frame.columns) + "\n"


def frame_of(shape: str, n: int) -> pl.DataFrame:
    rng = np.random.default_rng(0)
    if shape in ("float", "phyphox", "phyphoxcomma", "arduino"):
        return float_frame(n, rng)
    if shape == "beedata":
        return beedata_frame(n, rng)
    if shape == "sensorlogger":
        accel = beedata_frame(n, rng)
        stamp = pl.lit(1_700_000_000_000_000_000, dtype=pl.Int64) + pl.int_range(n, dtype=pl.Int64) * 10_000_000
        return accel.select(
            stamp.alias("time"), pl.col("t").alias("seconds_elapsed"), *(pl.col(c) * 9.80665 for c in "zyx")
        )
    return mpu_frame(n, rng, wrap_ms=1 << 16 if shape == "mpuwrap" else None)


def lines_of(shape: str, frame: pl.DataFrame) -> pl.Series:
    """The log's data lines (as the logger prints them) of the shape's table."""
    text = [pl.col(c).cast(pl.Utf8) for c in frame.columns]
    if shape == "i2cdevlib":
        counts = [pl.col(c).cast(pl.Utf8) for c in ("ax_raw", "ay_raw", "az_raw", "gx_raw", "gy_raw", "gz_raw")]
        line = pl.concat_str([pl.lit("a/g:"), *counts], separator="\t")
    elif shape == "numbers":
        counts = [
            pl.col(c).cast(pl.Utf8) for c in ("time_ms", "ax_raw", "ay_raw", "az_raw", "gx_raw", "gy_raw", "gz_raw")
        ]
        line = pl.concat_str(counts, separator=" ")
    elif shape == "hoststamp":
        nanoseconds = (pl.col("time_ms") + 36_000_000) * 1_000_000
        stamp = nanoseconds.cast(pl.Time).dt.to_string("%H:%M:%S%.3f")
        line = pl.concat_str([stamp, pl.lit(" -> "), pl.concat_str(text, separator=",")])
    elif shape == "phyphoxcomma":
        line = pl.concat_str([t.str.replace(".", ",", literal=True) for t in text], separator=";")
    elif shape == "arduino":
        time_ms = (pl.col("time_s") * 1000).round().cast(pl.Int64).cast(pl.Utf8)
        line = pl.concat_str([time_ms, *text[1:]], separator=",")
    else:
        line = pl.concat_str(text, separator=",")
    return frame.select(line.alias("line"))["line"]


def write_logs(folder: Path, shape: str, size_mb: int) -> tuple[Path, Path, Path]:
    """A clean log of about ``size_mb`` MB, a copy with every 100th data line replaced by garbage, and
    the start-up file (the clean log's first lines); kept from an earlier run when there and large enough."""
    names = ("clean", "garbage", "startup")
    paths = tuple(folder / f"{shape}_{size_mb}mb_{name}.csv" for name in names)
    if all(p.exists() for p in paths) and paths[0].stat().st_size >= size_mb * 1e6:
        return paths
    n = int(size_mb * 1e6 / BYTES_PER_LINE[shape])
    frame = frame_of(shape, n)
    header = header_of(shape, frame)
    newline = "\r\n" if shape == "beedata" else "\n"
    lines = lines_of(shape, frame)
    bodies = (lines, lines.clone().scatter(np.arange(50, n, 100), GARBAGE), lines.head(STARTUP_LINES))
    for path, body in zip(paths, bodies):
        with open(path, "wb") as out:
            out.write(header.encode())
            pl.DataFrame({"line": body}).write_csv(
                out, include_header=False, quote_style="never", line_terminator=newline
            )
    return paths


POLARS = """
import json, sys, time
import polars as pl
path, options = sys.argv[1], json.loads(sys.argv[2])
start, cpu = time.perf_counter(), time.process_time()
rows = pl.read_csv(path, comment_prefix="#", **options).height
elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu  # every thread's CPU
# VmHWM: this process's own peak (ru_maxrss would also count the parent's memory at fork)
peak_kb = int(next(line for line in open("/proc/self/status") if line.startswith("VmHWM")).split()[1])
print(json.dumps({"s": elapsed, "cpu_s": cpu, "rows": rows, "rss_mb": peak_kb / 1024}))
"""
# the stage's command as its console script runs it
COMMAND = """
import sys
from allanflow.cli import main
sys.exit(main(sys.argv[1:]))
"""


def polars_run(path: Path, shape: str, sink: list[dict]) -> float:
    """polars.read_csv of the file in a fresh process; its figures go to ``sink``, its seconds are returned."""
    options = {"skip_rows": HEADER_LINES.get(shape, 0)} | POLARS_OPTIONS.get(shape, {})
    command = [sys.executable, "-c", POLARS, str(path), json.dumps(options)]
    out = subprocess.run(command, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    sink.append(result)
    return result["s"]


def command_run(path: Path, sensor: dict, tag: str, workflow: Path | None, sink: list[dict]) -> float:
    """``allanflow ingest`` of the file in a fresh process: its wall seconds (and rows, CPU seconds and peak
    RSS to ``sink``)."""
    env = os.environ | ({"PYTHONPATH": str(workflow)} if workflow else {})
    env.pop("ALLANFLOW_WORKER", None)
    settings = json.dumps({"sensor": sensor, "session": "bench"})
    samples, rejects = f"{path}.{tag}.parquet", f"{path}.r.csv"
    for output in (samples, rejects):  # as Snakemake removes a job's outputs before it runs: on ext4 a
        Path(output).unlink(missing_ok=True)  # rename over a file flushes the new one (auto_da_alloc)
    args = ["ingest", "--raw", str(path), "--settings", settings, "--samples", samples, "--rejects", rejects]
    started = time.perf_counter()
    done = subprocess.run(
        ["/usr/bin/time", "-f", "%M %U %S", sys.executable, "-c", COMMAND, *args],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"allanflow ingest of {path} failed: {done.stderr[-2000:]}")
    rows = pl.scan_parquet(samples).select(pl.len()).collect().item()
    peak_kb, user_s, system_s = done.stderr.strip().splitlines()[-1].split()
    sink.append({"rows": rows, "rss_mb": int(peak_kb) / 1024, "cpu_s": float(user_s) + float(system_s)})
    return wall


def bench_file(path: Path, startup: Path, shape: str, repeat: int, before: Path | None) -> tuple[dict, dict]:
    """The contenders on one file, interleaved: their timings (the commands' with start-up subtracted)
    and the figures of every run."""
    sensor = SENSORS[shape]
    stages = {"ingest stage": ("this", None)}
    if before:
        stages["stage before"] = ("before", before)
    figures: dict[str, list[dict]] = {
        name: [] for name in ["polars.read_csv", *stages, *(n + " start-up" for n in stages)]
    }
    contenders = {"polars.read_csv": lambda: polars_run(path, shape, figures["polars.read_csv"])}
    for name, (tag, workflow) in stages.items():
        contenders[name] = lambda g=tag, w=workflow, n=name: command_run(path, sensor, g, w, figures[n])
        contenders[name + " start-up"] = lambda g=tag, w=workflow, n=name: command_run(
            startup, sensor, g, w, figures[n + " start-up"]
        )
    timings = interleaved(contenders, repeat)
    net = {"polars.read_csv": timings["polars.read_csv"]}
    for name in stages:
        start_up = timings[name + " start-up"].median
        net[name] = Timing(tuple(r - start_up for r in timings[name].runs))
        net[name + " start-up"] = timings[name + " start-up"]
    return net, figures


def cpu_line(name: str, figures: dict[str, list[dict]]) -> str:
    """The stage's CPU seconds net of its start-up against polars.read_csv's, by median: far steadier than
    wall time on a shared machine, where a busy spell stretches the wall but not the work."""
    median = {key: statistics.median(run["cpu_s"] for run in runs) for key, runs in figures.items()}
    net = median[name] - median[name + " start-up"]
    baseline = median["polars.read_csv"]
    return f"{name}: {net:.2f} CPU s net of start-up against polars.read_csv's {baseline:.2f}: {baseline / net:.2f}x by median"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100", help="file sizes in MB, comma-separated")
    parser.add_argument("--shapes", default=SHAPES, help=f"file shapes, comma-separated (default {SHAPES})")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--dir", default="/tmp/allanflow-bench")
    parser.add_argument("--before", type=Path, help="a checkout whose stage runs as a further contender")
    args = parser.parse_args()
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    before = args.before.resolve() / "workflow" if args.before else None
    print(machine_line())
    rows = []
    for shape in args.shapes.split(","):
        for size_mb in (int(s) for s in args.sizes.split(",")):
            clean, dirty, startup = write_logs(folder, shape, size_mb)
            command_run(clean, SENSORS[shape], "this", None, [])  # the page cache warm for all alike
            for label, path in (("clean", clean), ("1 % garbage", dirty)):
                mb = path.stat().st_size / 1e6
                timings, figures = bench_file(path, startup, shape, args.repeat, before)
                last = {name: runs[-1] for name, runs in figures.items()}
                baseline = timings["polars.read_csv"]
                print(f"{shape} {mb:.0f} MB {label}: {last['ingest stage']['rows']:,} samples")
                for name, timing in timings.items():
                    rss = f"  peak RSS {last[name]['rss_mb']:5.0f} MB" if not name.endswith("start-up") else ""
                    print(f"  {name:28s} {timing.text()}  {mb / timing.median:6.0f} MB/s by median{rss}")
                for name in [n for n in timings if n != "polars.read_csv" and not n.endswith("start-up")]:
                    print("  " + ratio_line(name, timings[name], baseline, "polars.read_csv"))
                    print("  " + cpu_line(name, figures))
                    rows.append((shape, f"{mb:.0f} MB", label, name, mb / baseline.median, mb / timings[name].median))
    print("\nshape    size     text          stage                        polars MB/s  stage MB/s  stage/polars")
    for shape, size, label, name, polars_mbs, ours_mbs in rows:
        print(
            f"{shape:8s} {size:8s} {label:13s} {name:28s} {polars_mbs:11.0f} {ours_mbs:11.0f} {ours_mbs / polars_mbs:9.2f}"
        )


if __name__ == "__main__":
    main()
