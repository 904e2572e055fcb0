"""The CPU per session of ingest, checks, trim, allan and export as the worker's children pay it: each
stage runs in a child forked from a process that imported every stage and warmed up as the worker does,
once with this code's fast paths (tables read once, medians by one selection, the settling fit's direct
Jacobian) and once with the code they replaced switched back in (the baseline, measured in the same
run, interleaved). Both write into folders of their own; every file must be byte-identical, and the
script says so or fails.

    nice python benchmarks/bench_stages.py --project /tmp/scale100mix/many --sessions s000 s001 [--repeat 3]

``--project`` is a folder where the pipeline has run (its ``config.yaml``, ``raw/`` and ``results/``),
e.g. the demo or the one ``bench_scale.py many`` makes; each stage reads that run's inputs to it.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import Timing, child_cpu, interleaved, like_worker, machine_line, ratio_line  # noqa: E402

STAGES = ("ingest", "checks", "trim", "allan", "export")


def curve_fit_settling(centres, means, p0, tau_min: float, tau_max: float):
    """What trim.settle_time called before trim.fit_settling."""
    import warnings

    import numpy as np
    from allanflow.trim import _settling
    from scipy.optimize import OptimizeWarning, curve_fit

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizeWarning)
        bounds = ([-np.inf, -np.inf, -np.inf, tau_min], [np.inf, np.inf, np.inf, tau_max])
        return curve_fit(_settling, centres, means, p0=p0, bounds=bounds, maxfev=5000)[0]


def longest_run_by_changes(values) -> tuple[int, int]:
    """checks.longest_run before it followed the repeats instead of the changes."""
    import numpy as np
    from allanflow.checks import STAT_CHUNK

    n = values.size
    if n == 0:
        return 0, 0
    best, best_start, open_start = 1, 0, 0
    for lo in range(1, n, STAT_CHUNK):
        hi = min(n, lo + STAT_CHUNK)
        changes = np.flatnonzero(values[lo:hi] != values[lo - 1 : hi - 1]) + lo
        starts = np.concatenate(([open_start], changes))
        lengths = np.diff(np.append(starts, hi))
        k = int(np.argmax(lengths))
        if lengths[k] > best:
            best, best_start = int(lengths[k]), int(starts[k])
        open_start = int(starts[-1])
    return best, best_start


def replaced() -> list[tuple[object, str, object]]:
    """(module, name, value): what the stages ran before the fast paths, to set in their place (every
    table read a column at a time, np.median, curve_fit, the runs followed by their changes)."""
    import numpy as np
    from allanflow import checks, io, timing, trim

    def np_median(values) -> float:
        return float(np.median(values))

    return [(io, "BATCH_ROWS", -1), (checks, "median", np_median), (timing, "median", np_median),
            (trim, "fit_settling", curve_fit_settling), (checks, "longest_run", longest_run_by_changes)]  # fmt: skip


def command(project: Path, config: dict, session: str, stage: str, out: Path) -> list[str]:
    """The stage's command line as its rule writes it, inputs from the project's run, outputs in ``out``."""
    from allanflow.config import stage_settings

    given = json.dumps(stage_settings(config, session, stage), sort_keys=True)
    r = project / "results" / session
    kinds = [str(out / f"allan_{kind}.parquet") for kind in config["allan"]["kinds"]]
    return {
        "ingest": ["ingest", f"--raw={project / config['sessions'][session]['raw']}", f"--settings={given}",
                   f"--samples={out}/samples.parquet", f"--rejects={out}/rejects.csv"],
        "checks": ["checks", f"--samples={r}/samples.parquet", f"--settings={given}", f"--out={out}/checks.json"],
        "trim": ["trim", f"--samples={r}/samples.parquet", f"--checks={r}/checks.json", f"--settings={given}",
                 f"--trimmed={out}/trimmed.parquet", f"--qc={out}/qc.json"],
        "allan": ["allan", f"--trimmed={r}/trimmed.parquet", f"--qc={r}/qc.json", f"--settings={given}",
                  f"--out={out}/allan.parquet", "--kinds-out", *kinds, "--threads=1"],
        "export": ["export", f"--noise={r}/noise.json", f"--qc={r}/qc.json", f"--settings={given}", f"--out-dir={out}"],
    }[stage]  # fmt: skip


def in_child(argv: list[str], baseline: bool) -> float:
    """Run one stage command in a forked child; its CPU seconds."""

    def run() -> int:
        from allanflow import cli

        for module, name, value in replaced() if baseline else ():
            setattr(module, name, value)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 2)  # the stage's log line
        return cli.main(argv, forward=False)

    return child_cpu(run, " ".join(argv[:1]))


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--project", type=Path, required=True)
    p.add_argument("--sessions", nargs="+", required=True)
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    import yaml
    from allanflow.config import resolved

    like_worker()
    project = a.project.resolve()
    config = resolved(yaml.safe_load((project / "config.yaml").read_text()))
    print(machine_line())
    totals = {"fast": 0.0, "baseline": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        for stage in STAGES:
            runs: dict[str, list[float]] = {"fast": [], "baseline": []}
            for session in a.sessions:
                outs = {name: Path(tmp) / name / session for name in runs}
                for out in outs.values():
                    out.mkdir(parents=True, exist_ok=True)
                argvs = {name: command(project, config, session, stage, out) for name, out in outs.items()}
                timings = interleaved(
                    {name: functools.partial(in_child, argvs[name], name == "baseline") for name in runs}, a.repeat
                )
                if digests(outs["fast"]) != digests(outs["baseline"]):
                    raise SystemExit(f"{stage} of {session}: the files differ from the baseline's")
                for name, timing in timings.items():
                    runs[name].append(timing.median)
            fast, baseline = Timing(tuple(runs["fast"])), Timing(tuple(runs["baseline"]))
            totals = {"fast": totals["fast"] + fast.median, "baseline": totals["baseline"] + baseline.median}
            print(f"{stage:7s} CPU per session (median over {len(a.sessions)} sessions of each one's median of "
                  f"{a.repeat}): fast {fast.median:.3f} s, baseline {baseline.median:.3f} s; "
                  + ratio_line("ratio", fast, baseline, "the baseline"))  # fmt: skip
    print(f"sum of the five stages per session: {totals['fast']:.3f} s against {totals['baseline']:.3f} s "
          f"({totals['baseline'] - totals['fast']:.3f} s less); every file byte-identical to the baseline's")  # fmt: skip


if __name__ == "__main__":
    main()
