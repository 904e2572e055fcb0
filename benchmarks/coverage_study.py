"""Coverage of the fit's 95 % intervals (and bounds) on records simulated from the study's Table 2.

For each row of Table 2 (sensor, axis) it simulates ``--trials`` seeded records as the study kept them
(2 h at a 0.257 s interval, 28,016 samples, all five terms planted at the row's values in consistent SI),
fits them, and prints per term how often the truth lies inside the 95 % interval, or under the upper
bound where the term is marked unidentifiable, how often the term was identifiable, and the median and
16-84 % spread of estimate / truth; then the share of all (axis, term) truths covered, and of trials with
N within 10 % of the planted value.

    python benchmarks/coverage_study.py [--trials 100] [--boot 100] [--rows MPU6050:X A302EX:Z]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from allanflow import study
from allanflow.allan import allan_deviation
from allanflow.fit import N_BOOT, bootstrap_ratios, point_fit, profile_intervals
from allanflow.simulate import TERMS, NoiseTerms, noise_series

N_SAMPLES = int(round(study.RECORD_S / study.SAMPLE_INTERVAL_S))


def covered(fitted: dict, truth: float) -> bool:
    """The truth inside the interval, or under the bound of a term marked unidentifiable."""
    if not fitted["identifiable"]:
        return truth <= fitted["hi"]
    return fitted["lo"] <= truth <= fitted["hi"]


def run_rows(rows: list[tuple[str, str]], trials: int, boot: int) -> dict[tuple[str, str], dict[str, dict]]:
    """Per row and term: hits, identifiable count and estimate/truth ratios over the trials.

    Each trial's rows are fitted together as the axes of one session are (fit.fit_session): one bootstrap
    simulation serves them all, and each row still gets exactly the intervals it gets alone
    (tests/test_fit.py); every row's record has its own seed.
    """
    rate = 1.0 / study.SAMPLE_INTERVAL_S
    truths = {r: NoiseTerms(**study.table2_si(r[0])[study.AXES[r[1]]]) for r in rows}
    out = {r: {t: {"hits": 0, "identified": 0, "ratios": []} for t in TERMS} for r in rows}
    for trial in range(trials):
        tables = []
        for k, r in enumerate(rows):
            y = noise_series(N_SAMPLES, rate, truths[r], np.random.default_rng([20_000 + trial, k]))
            table = allan_deviation(y, rate, taus=10)
            tables.append(table.rename({"dev": "adev", "dev_lo": "adev_lo", "dev_hi": "adev_hi"}))
        fits = [point_fit(t) for t in tables]
        fitted = [profile_intervals(f, ratio) for f, ratio in zip(fits, bootstrap_ratios(fits, boot, trial))]
        print(f"trial {trial + 1}/{trials}", file=sys.stderr, flush=True)
        for r, result in zip(rows, fitted):
            for term in TERMS:
                value, c = getattr(truths[r], term), result[term]
                out[r][term]["hits"] += covered(c, value)
                out[r][term]["identified"] += c["identifiable"]
                out[r][term]["ratios"].append(c["value"] / value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--boot", type=int, default=N_BOOT)
    rows = [f"{s}:{a}" for (s, a) in study.table2()]
    parser.add_argument("--rows", nargs="*", default=rows, help="sensor:axis rows of Table 2")
    args = parser.parse_args()
    start = time.perf_counter()
    total_hits = total = n_close = 0
    print(f"{args.trials} trials per row, {args.boot} bootstrap draws; cell: covered/trials (identifiable), "
          "estimate/truth median [16-84 %]")  # fmt: skip
    rows = [tuple(row.split(":")) for row in args.rows]
    results = run_rows(rows, args.trials, args.boot)
    for (sensor, axis), result in results.items():
        cells = []
        for term in TERMS:
            r = result[term]
            ratios = np.array(r["ratios"])
            lo, med, hi = np.percentile(ratios, [16, 50, 84])
            cells.append(f"{term} {r['hits']:3d}/{args.trials} ({r['identified']:3d}) {med:5.2f} [{lo:4.2f},{hi:4.2f}]")
            total_hits += r["hits"]
            total += args.trials
        close = int(np.sum(np.abs(np.array(result["N"]["ratios"]) - 1) <= 0.10))
        n_close += close
        print(f"{sensor:7s} {axis}  " + "  ".join(cells) + f"  | N within 10 %: {close}/{args.trials}", flush=True)
    print(f"all (axis, term) truths covered: {total_hits}/{total} = {total_hits / total:.1%}; "
          f"N within 10 %: {n_close}/{args.trials * len(args.rows)}; {time.perf_counter() - start:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()
