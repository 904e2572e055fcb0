"""The fit held to references: a plain weighted NNLS written here, planted truths and their coverage, and
the same bytes from the same input and seed."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from allanflow.contracts import QC, AllanMeta
from allanflow.files import write_table
from allanflow.stats.allan import allan_deviation
from allanflow.stats.fit import design, fit_ieee, nnls_batch, point_fit, run
from allanflow.stats.simulate import TERMS, NoiseTerms, noise_series
from scipy.optimize import lsq_linear, nnls

POINT_FIT_RTOL = 1e-6  # the point fit against the reference below (two NNLS algorithms, one problem)


def adev_table(terms: NoiseTerms, hours: float, seed: int, rate: float) -> pl.DataFrame:
    y = noise_series(int(hours * 3600 * rate), rate, terms, np.random.default_rng(seed))
    return allan_deviation(y, rate, taus=10).rename({"dev": "adev", "dev_lo": "adev_lo", "dev_hi": "adev_hi"})


def reference_weighted_nnls(tau: np.ndarray, avar: np.ndarray, edf: np.ndarray, rounds: int = 4) -> np.ndarray:
    """The AVAR model (IEEE 952 Annex C) fitted for its non-negative squares by bounded-variable least
    squares (scipy's BVLS, another algorithm than the fit's), each point weighted by 1/(s sqrt(2/EDF)),
    s the data first, then ``rounds`` times the fitted model."""
    basis = np.column_stack([3 / tau**2, 1 / tau, np.full(tau.size, 2 * np.log(2) / np.pi), tau / 3, tau**2 / 2])
    rel = np.sqrt(2 / edf)
    s = avar * rel
    for _ in range(rounds + 1):
        a = basis / s[:, None]
        norms = np.linalg.norm(a, axis=0)
        x = lsq_linear(a / norms, avar / s, bounds=(0, np.inf), method="bvls", tol=1e-14).x / norms
        s = (basis @ x) * rel
    return x


@pytest.mark.parametrize(
    ("terms", "hours", "rate"),
    [
        (NoiseTerms(Q=2e-4, N=3.9e-3, B=3.9e-4, K=2e-5, R=1e-8), 2.0, 100.0),
        (NoiseTerms(N=3e-3, K=3e-5), 100.0, 2.0),
        (NoiseTerms(Q=1e-5, N=8.7e-5, B=2.4e-5, K=1e-6), 2.0, 100.0),
    ],
)
def test_point_fit_matches_a_plain_weighted_nnls(terms, hours, rate):
    table = adev_table(terms, hours, seed=7, rate=rate)
    fit = point_fit(table)
    expected = reference_weighted_nnls(fit.tau, fit.avar, fit.edf)
    assert np.allclose(fit.theta, expected, rtol=POINT_FIT_RTOL, atol=POINT_FIT_RTOL * expected.max() * 1e-6)
    assert np.array_equal(fit.theta > 0, expected > 0)


GUESSES = {
    "none": None,
    "the truth": np.array([1e-8, 5e-6, 2e-8, 2e-10, 1e-13]),
    "every term": np.ones(5),
    "no term": np.zeros(5),
    "per problem": np.random.default_rng(3).uniform(-1, 1, (80, 5)),
}


@pytest.mark.parametrize("guess", GUESSES.values(), ids=GUESSES)
def test_batched_nnls_matches_scipy_one_problem_at_a_time(guess):
    rng = np.random.default_rng(7)
    tau = np.geomspace(0.01, 3600, 50)
    basis = design(tau)
    theta = np.array([1e-8, 5e-6, 2e-8, 2e-10, 1e-13])
    draws = (basis @ theta) * rng.chisquare(20, (80, tau.size)) / 20  # many draws put some terms at 0
    sigma = draws * rng.uniform(0.1, 0.5, (80, 1))
    batch = nnls_batch(basis, draws, sigma, guess=guess)
    for x, d, s in zip(batch, draws, sigma):
        a = basis / s[:, None]
        norms = np.linalg.norm(a, axis=0)
        expected = nnls(a / norms, d / s)[0] / norms
        assert np.allclose(x, expected, rtol=1e-7, atol=1e-9 * theta)
    assert (batch == 0).any() and (batch > 0).any()


def test_a_guessed_face_solves_most_refits_without_the_one_at_a_time_fallback(monkeypatch):
    import scipy.optimize

    rng = np.random.default_rng(7)
    basis = design(np.geomspace(0.01, 3600, 50))
    theta = np.array([1e-8, 5e-6, 2e-8, 2e-10, 1e-13])
    draws = (basis @ theta) * rng.chisquare(200, (80, 50)) / 200  # close to the truth: mostly its face
    calls = []
    scipys = scipy.optimize.nnls
    monkeypatch.setattr(scipy.optimize, "nnls", lambda *a, **k: calls.append(1) or scipys(*a, **k))
    fitted = nnls_batch(basis, draws, draws * 0.1)
    assert len(calls) == 80  # no guess: every problem one at a time
    calls.clear()
    assert np.allclose(nnls_batch(basis, draws, draws * 0.1, guess=fitted), fitted, rtol=1e-9, atol=1e-12 * theta)
    assert len(calls) < 8  # each refit started on its own optimum's face: proved optimal there


@pytest.mark.parametrize("threshold", [0.0, -1e-15, 1e-300, -1.0])  # -1: below even the fit's own excess
def test_a_profile_bound_at_a_threshold_of_zero_is_found_beside_the_fit(threshold):
    from allanflow.stats.fit import _profile_bound, _wrss

    # one planted term, a short record: most terms are fitted at zero, where a threshold of 0 leaves no
    # sign change between the fit and the bracket's end for a root finder to use
    fit = point_fit(adev_table(NoiseTerms(N=3e-3), 0.5, seed=1, rate=100.0))
    best = _wrss(fit.basis, fit.avar, fit.sigma, fit.theta)
    for j in range(len(TERMS)):
        lo = _profile_bound(fit.weighted, fit.avar, j, fit.theta, best, threshold, upward=False)
        hi = _profile_bound(fit.weighted, fit.avar, j, fit.theta, best, threshold, upward=True)
        assert 0.0 <= lo <= fit.theta[j] <= hi


def test_planted_white_noise_and_random_walk_are_recovered_within_their_intervals():
    truth = NoiseTerms(N=3e-3, K=3e-5)
    fitted = fit_ieee(adev_table(truth, 100, seed=1, rate=2.0))
    for term in ("N", "K"):
        assert fitted[term]["identifiable"]
        assert fitted[term]["lo"] <= getattr(truth, term) <= fitted[term]["hi"]
        assert fitted[term]["value"] == pytest.approx(getattr(truth, term), rel=0.15)


@pytest.mark.slow
def test_intervals_cover_planted_truths_at_their_rate():
    """40 seeded 2 h records of the study's MPU6050 X row (all five terms, 3.9 Hz): each term's truth lies
    inside its 95 % interval (or under its bound, unidentifiable) in at least 33. The study's coverage
    (benchmarks/coverage_study.py) is 94 % over all terms and 89-90 % for K, whose 2 h record shows only
    its onset; at a true 90 %, fewer than 33 of 40 has probability 4 %."""
    from allanflow.stats.fit import bootstrap_ratios, profile_intervals
    from allanflow.study import du2018

    truth = NoiseTerms(**du2018.table2_si("MPU6050")["ax"])
    rate = 1 / du2018.SAMPLE_INTERVAL_S
    hits = dict.fromkeys(TERMS, 0)
    for trial in range(40):
        fit = point_fit(adev_table(truth, du2018.RECORD_S / 3600, seed=30_000 + trial, rate=rate))
        fitted = profile_intervals(fit, bootstrap_ratios([fit], 100, trial)[0])
        for term in TERMS:
            c, value = fitted[term], getattr(truth, term)
            hits[term] += (c["lo"] <= value <= c["hi"]) if c["identifiable"] else value <= c["hi"]
    assert all(h >= 33 for h in hits.values()), hits


def stage_inputs(folder) -> tuple[str, str, dict]:
    """allan.parquet and qc.json of a 2 h x 100 Hz session of two axes, and the fit's settings."""
    frames = []
    for k, (axis, terms) in enumerate(
        {"ax": NoiseTerms(N=3.9e-3, B=3.9e-4), "gz": NoiseTerms(N=8.7e-5, K=1e-6)}.items()
    ):
        frames.append(adev_table(terms, 2, seed=k, rate=100.0).with_columns(pl.lit(axis).alias("axis")))
    table = pl.concat(frames).select(["axis", "m", "tau_s", "adev", "adev_lo", "adev_hi", "n_terms", "alpha", "edf"])
    allan, qc = str(folder / "allan.parquet"), str(folder / "qc.json")
    meta = AllanMeta("s1", "overlapping", "pass", taus=10, confidence=0.683, rate_hz=100.0)
    write_table(allan, table, meta.validated_json())
    QC("s1", "imu", "pass", (), 100.0, 720_000, 0.0, ()).write(qc)
    rng = np.random.default_rng(9)
    trimmed = folder / "trimmed.parquet"
    pl.DataFrame(
        {"ax": 3.9e-3 * 10 * rng.standard_normal(720_000), "gz": 8.7e-5 * 10 * rng.standard_normal(720_000)}
    ).write_parquet(trimmed)
    return allan, qc, {"session": "s1", "sensor_id": "imu", "fit": {"seed": 3, "methods": ["ieee", "slopes"]}}


def test_same_input_and_seed_give_the_same_noise_json_bytes(tmp_path):
    allan, qc, settings = stage_inputs(tmp_path)
    trimmed = str(tmp_path / "trimmed.parquet")
    noise = run(allan, qc, settings, str(tmp_path / "a.json"), trimmed_path=trimmed)
    run(allan, qc, settings, str(tmp_path / "b.json"), trimmed_path=trimmed)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert noise.spectral["ax"].N == pytest.approx(3.9e-3, rel=0.03) and noise.spectral["ax"].segments > 300
    other = {**settings, "fit": {**settings["fit"], "seed": 4}}
    run(allan, qc, other, str(tmp_path / "c.json"))
    assert (tmp_path / "c.json").read_bytes() != (tmp_path / "a.json").read_bytes()
