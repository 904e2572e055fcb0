"""False alarms of the fit's goodness-of-fit test on records where the five-term model holds.

For ``--trials`` seeded records of every row of the study's Table 2 (simulated as in
``coverage_study.py``), it fits each axis, draws ``--boot`` bootstrap records as the fit stage does, and
counts the good fits that a 99th-percentile threshold calls misfits: the stage's threshold (the scaled
chi-squared matched to the draws' mean and variance, ``fit.scaled_chi2_quantile``) beside the empirical
percentile of the same draws. A calibrated test flags 1 % of axes; it prints the per-axis share and the
share of sessions (the six rows of a trial) with any axis flagged.

    python benchmarks/gof_false_alarm.py [--trials 200] [--boot 40 60]
"""

from __future__ import annotations

import argparse

import numpy as np
from allanflow.stats import fit
from allanflow.stats.allan import allan_deviation
from allanflow.stats.simulate import NoiseTerms, noise_series
from allanflow.study import du2018
from coverage_study import N_SAMPLES

QUANTILE = fit.GOF_QUANTILE / 100


def trial_fits(trial: int) -> list[fit.PointFit]:
    """The point fits of one trial's records, one per row of Table 2."""
    rate = 1.0 / du2018.SAMPLE_INTERVAL_S
    fits = []
    for k, (sensor, axis) in enumerate(du2018.table2()):
        truth = NoiseTerms(**du2018.table2_si(sensor)[du2018.AXES[axis]])
        y = noise_series(N_SAMPLES, rate, truth, np.random.default_rng([20_000 + trial, k]))
        table = allan_deviation(y, rate, taus=10).rename({"dev": "adev"})
        fits.append(fit.point_fit(table.sort("tau_s")))
    return fits


def flagged(fits: list[fit.PointFit], boot: int, seed: int) -> dict[str, list[bool]]:
    """Per threshold, per fit: whether the fit's residual sum lies beyond it."""
    out = {"scaled chi-squared": [], "empirical percentile": []}
    groups: dict[int, list[fit.PointFit]] = {}
    for f in fits:  # as the stage draws: one bootstrap for the axes sharing taus
        groups.setdefault(f.tau.size, []).append(f)
    for group in groups.values():
        for f, ratios in zip(group, fit.bootstrap_ratios(group, boot, seed)):
            simulated = fit.refit_wrss(f, ratios)
            wrss = float(np.sum(((f.model - f.avar) / f.sigma) ** 2))
            out["scaled chi-squared"].append(wrss > fit.scaled_chi2_quantile(simulated, QUANTILE))
            out["empirical percentile"].append(wrss > np.percentile(simulated, 100 * QUANTILE))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--boot", type=int, nargs="*", default=[40, 60])
    args = parser.parse_args()
    counts = {(b, name): [0, 0] for b in args.boot for name in ("scaled chi-squared", "empirical percentile")}
    n_axes = 0
    for trial in range(args.trials):
        fits = trial_fits(trial)
        n_axes += len(fits)
        for boot in args.boot:
            for name, flags in flagged(fits, boot, trial).items():
                counts[boot, name][0] += sum(flags)
                counts[boot, name][1] += any(flags)
    print(f"{args.trials} trials of {n_axes // args.trials} axes, good fits flagged at the {QUANTILE:.0%} threshold:")
    for (boot, name), (axes, sessions) in counts.items():
        print(f"  {boot:3d} draws, {name:21s}: {axes / n_axes:6.2%} of axes, {sessions / args.trials:6.1%} of sessions")


if __name__ == "__main__":
    main()
