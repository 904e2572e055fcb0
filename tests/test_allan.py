"""Allan statistics against external references: Stable32 tables, the NBS14 sets, allantools."""

from __future__ import annotations

import numpy as np
import pytest
from allanflow.stats.allan import ALL_KINDS, KINDS, allan_deviation, averaging_factors, rate_to_phase

STABLE32_CASES = [
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_adev_octave.txt", "standard"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_adev.txt", "standard"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_oadev.txt", "overlapping"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_oadev_octave.txt", "overlapping"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_mdev_octave.txt", "modified"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_hdev_octave.txt", "hadamard"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_ohdev_octave.txt", "overlapping_hadamard"),
    ("phasedat/PHASE.DAT", "phase", "phasedat/phase_dat_totdev_octave.txt", "total"),
    ("Keysight53230A_ti_noise_floor/tic_phase.txt", "phase", "Keysight53230A_ti_noise_floor/tic_adev.txt", "standard"),
    (
        "Keysight53230A_ti_noise_floor/tic_phase.txt",
        "phase",
        "Keysight53230A_ti_noise_floor/tic_oadev.txt",
        "overlapping",
    ),
    ("Keysight53230A_ti_noise_floor/tic_phase.txt", "phase", "Keysight53230A_ti_noise_floor/tic_mdev.txt", "modified"),
    ("Keysight53230A_ti_noise_floor/tic_phase.txt", "phase", "Keysight53230A_ti_noise_floor/tic_hdev.txt", "hadamard"),
    ("ocxo/ocxo_frequency.txt", "frequency", "ocxo/stable32_adev_alltau.txt", "standard"),
    ("ocxo/ocxo_frequency.txt", "frequency", "ocxo/stable32_oadev_alltau.txt", "overlapping"),
]


def read_numbers(path) -> np.ndarray:
    return np.array([float(line) for line in open(path) if line.strip() and not line.startswith("#")])


def read_stable32(path) -> list[dict]:
    rows = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        af, tau, n, alpha, lo, dev, hi = line.split()[:7]
        rows.append(
            {"m": int(af), "n": int(n), "alpha": int(alpha), "lo": float(lo), "dev": float(dev), "hi": float(hi)}
        )
    return rows


def rate_data(refdata, name, kind) -> np.ndarray:
    values = read_numbers(refdata / name)
    if kind == "phase":
        return np.diff(values)  # tau0 = 1 s
    return (values - values.mean()) / values.mean()


@pytest.mark.parametrize(
    ("data", "data_kind", "table", "kind"), STABLE32_CASES, ids=[c[2].split("/")[1] for c in STABLE32_CASES]
)
def test_reproduces_stable32_table(refdata, data, data_kind, table, kind):
    rows = read_stable32(refdata / table)
    y = rate_data(refdata, data, data_kind)
    result = {r["m"]: r for r in allan_deviation(y, 1.0, taus=[r["m"] for r in rows], kind=kind).iter_rows(named=True)}
    for row in rows:
        got = result[row["m"]]
        assert got["n_terms"] == row["n"], row
        assert got["dev"] == pytest.approx(row["dev"], rel=1e-4), row
        if row["lo"] > 0:  # the row carries bounds: the noise type and both bounds must match
            assert got["alpha"] == row["alpha"], row
            assert got["dev_lo"] == pytest.approx(row["lo"], rel=2e-3), row
            assert got["dev_hi"] == pytest.approx(row["hi"], rel=2e-3), row


NBS14_FREQ = np.array([892.0, 809.0, 823.0, 798.0, 671.0, 644.0, 883.0, 903.0, 677.0])
NBS14_10 = {  # (tau = 1, tau = 2), Riley, NIST SP 1065 p. 107
    "standard": (91.22945, 115.8082),
    "overlapping": (91.22945, 85.95287),
    "modified": (91.22945, 74.78849),
    "total": (91.22945, 93.90379),
    "hadamard": (70.80608, 116.7980),
    "overlapping_hadamard": (70.80607, 85.61487),
}


@pytest.mark.parametrize("kind", list(NBS14_10))
def test_nbs14_10_point(kind):
    result = allan_deviation(NBS14_FREQ, 1.0, taus=[1, 2], kind=kind)
    assert result["dev"].to_list() == pytest.approx(NBS14_10[kind], rel=1e-4)


def nbs14_1000() -> np.ndarray:
    n = [1234567890]
    for _ in range(999):
        n.append((16807 * n[-1]) % 2147483647)
    assert n[1:4] == [395529916, 1209410747, 633705974]
    return np.array(n, dtype=float) / 2147483647


NBS14_1000 = {  # tau = 1, 10, 100; NIST SP 1065 p. 108
    "standard": (2.922319e-01, 9.965736e-02, 3.897804e-02),
    "overlapping": (2.922319e-01, 9.159953e-02, 3.241343e-02),
    "modified": (2.922319e-01, 6.172376e-02, 2.170921e-02),
    "total": (2.922319e-01, 9.134743e-02, 3.406530e-02),
    "hadamard": (2.943883e-01, 1.052754e-01, 3.910860e-02),
    "overlapping_hadamard": (2.943883e-01, 9.581083e-02, 3.237638e-02),
}


@pytest.mark.parametrize("kind", list(NBS14_1000))
def test_nbs14_1000_point(kind):
    result = allan_deviation(nbs14_1000(), 1.0, taus=[1, 10, 100], kind=kind)
    assert result["dev"].to_list() == pytest.approx(NBS14_1000[kind], rel=1e-4)


ALLANTOOLS = {
    "standard": "adev",
    "overlapping": "oadev",
    "modified": "mdev",
    "hadamard": "hdev",
    "overlapping_hadamard": "ohdev",
    "total": "totdev",
}


@pytest.mark.parametrize("kind", list(KINDS))
def test_agrees_with_allantools_on_random_data(kind):
    allantools = pytest.importorskip("allantools")
    rng = np.random.default_rng(7)
    y = rng.standard_normal(5000) + np.cumsum(rng.standard_normal(5000)) * 0.01
    ours = allan_deviation(y, 10.0, taus="octave", kind=kind)
    taus, devs, _, ns = getattr(allantools, ALLANTOOLS[kind])(
        y, rate=10.0, data_type="freq", taus=ours["tau_s"].to_numpy()
    )
    assert ours["tau_s"].to_numpy() == pytest.approx(taus)
    assert ours["dev"].to_numpy() == pytest.approx(devs, rel=1e-9)
    assert ours["n_terms"].to_list() == [int(n) for n in ns]


def test_gravity_offset_costs_no_digits():
    rng = np.random.default_rng(3)
    y = 1e-3 * rng.standard_normal(2_000_000)
    with_gravity = allan_deviation(y + 9.80665, 100.0, taus=10)
    mean_free = allan_deviation(y - y.mean(), 100.0, taus=10)
    assert with_gravity["dev"].to_numpy() == pytest.approx(mean_free["dev"].to_numpy(), rel=1e-9)


@pytest.mark.slow
def test_gravity_offset_on_1e8_samples():
    rng = np.random.default_rng(4)
    y = rng.standard_normal(100_000_000) * 1e-3
    mean_free = allan_deviation(y - y.mean(), 1000.0, taus="decade")["dev"].to_numpy()
    y += 9.80665
    with_gravity = allan_deviation(y, 1000.0, taus="decade")["dev"].to_numpy()
    assert with_gravity == pytest.approx(mean_free, rel=1e-8)


def test_white_noise_gives_expected_deviation_and_bounds_cover():
    rng = np.random.default_rng(11)
    sigma, rate = 0.5, 50.0
    result = allan_deviation(sigma * rng.standard_normal(200_000), rate, taus="octave")
    expected = sigma / np.sqrt(result["m"].to_numpy())  # white FM: sigma_y(tau) = sigma / sqrt(m)
    assert result["dev"].to_numpy()[:8] == pytest.approx(expected[:8], rel=0.05)
    assert set(result["alpha"].to_list()[:10]) == {0}
    inside = (result["dev_lo"].to_numpy() <= expected) & (expected <= result["dev_hi"].to_numpy())
    assert inside.mean() >= 0.5  # 68 % bounds: most of the octave points contain the truth


@pytest.mark.parametrize(
    ("spec", "m_max", "expected"),
    [
        ("octave", 100, [1, 2, 4, 8, 16, 32, 64]),
        ("decade", 500, [1, 2, 4, 10, 20, 40, 100, 200, 400]),
        ("all", 5, [1, 2, 3, 4, 5]),
        (2, 100, [1, 3, 10, 32, 100]),
        ([5, 1, 5, 900], 100, [1, 5]),
    ],
)
def test_tau_specifications(spec, m_max, expected):
    assert averaging_factors(spec, m_max).tolist() == expected


def test_unknown_tau_spec_and_kind_are_clear_errors():
    with pytest.raises(ValueError, match="taus"):
        averaging_factors("weekly", 10)
    with pytest.raises(ValueError, match="kind"):
        allan_deviation(np.ones(100), 1.0, kind="fancy")


def test_phase_is_mean_free_integral():
    x = rate_to_phase(np.array([1.0, 2.0, 3.0]), 0.5)
    assert x.tolist() == pytest.approx([0.0, -0.5, -0.5, 0.0])


def test_too_short_record_gives_empty_table():
    assert allan_deviation(np.ones(3), 1.0, taus="octave").height == 0


def test_noise_type_stays_in_the_model_range_on_quantized_data():
    rng = np.random.default_rng(5)
    y = np.round(rng.standard_normal(200_000) * 0.3) * 0.05  # coarse steps, as a 0.05 deg/s gyro prints
    alphas = allan_deviation(y, 100.0, taus=10)["alpha"].to_numpy()
    assert alphas.min() >= -4 and alphas.max() <= 2


# --- hostile input: a table or a one-line ValueError, never another exception -------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

finite_arrays = st.one_of(
    hnp.arrays(np.float64, st.integers(0, 300), elements=st.floats(allow_nan=False, allow_infinity=False)),
    hnp.arrays(np.float32, st.integers(0, 300), elements=st.floats(width=32, allow_nan=False, allow_infinity=False)),
    hnp.arrays(np.int64, st.integers(0, 300)),
    hnp.arrays(np.uint64, st.integers(0, 300)),
    hnp.arrays(np.int8, st.integers(0, 300)),
)
tau_specs = st.one_of(
    st.sampled_from(["octave", "decade", "all", "weekly"]),
    st.integers(-3, 1200),
    st.lists(st.integers(-2, 400), max_size=8),
    st.lists(st.floats(allow_nan=True), max_size=4),
    st.floats(),
    st.booleans(),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    y=finite_arrays,
    rate_hz=st.one_of(st.floats(), st.integers(-5, 10**6)),
    taus=tau_specs,
    kind=st.sampled_from([*ALL_KINDS, "bogus"]),
)
def test_any_finite_input_gives_a_table_or_a_one_line_value_error(y, rate_hz, taus, kind):
    try:
        result = allan_deviation(y, rate_hz, taus=taus, kind=kind)
    except ValueError as err:
        assert "\n" not in str(err) and str(err)
        return
    assert result.columns == ["m", "tau_s", "dev", "dev_lo", "dev_hi", "n_terms", "alpha", "edf"]
    assert np.all(np.isfinite(result["dev"].to_numpy())) and np.all(result["dev"].to_numpy() >= 0)
    assert np.all(np.isfinite(result["tau_s"].to_numpy()))


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("kind", ["overlapping", "total", "time_total"])
def test_a_tau_beyond_the_float_range_is_a_one_line_error_without_a_numpy_warning(kind):
    with pytest.raises(ValueError) as err:
        allan_deviation(np.random.default_rng(0).normal(size=200), 1e-308, taus=[1, 2, 4, 8], kind=kind)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("y", "kwargs", "message"),
    [
        (np.array([1.0, np.nan, 2.0, 3.0]), {}, "y must be finite: y[1]"),
        (np.array([1.0, np.inf, 2.0, 3.0]), {}, "y must be finite"),
        (np.ones((10, 3)), {}, "one-dimensional"),
        (np.ones(10) + 1j, {}, "real numbers"),
        (np.ones(10), {"taus": 10.0}, "taus"),
        (np.ones(10), {"taus": [1.5, 2.7]}, "must be integers"),
        (np.ones(10), {"rate_hz": float("inf")}, "rate_hz"),
        (np.ones(10), {"rate_hz": 0.0}, "rate_hz"),
    ],
)
def test_bad_input_is_a_one_line_value_error(y, kwargs, message):
    with pytest.raises(ValueError) as err:
        allan_deviation(y, **({"rate_hz": 1.0} | kwargs))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_integers_keep_their_digits_and_large_values_do_not_overflow():
    rng = np.random.default_rng(3)
    counts = rng.integers(0, 1000, 4000)
    near_limit = allan_deviation((2**62 + counts).astype(np.int64), 1.0)["dev"].to_numpy()
    small = allan_deviation(counts.astype(np.float64), 1.0)["dev"].to_numpy()
    assert np.allclose(near_limit, small, rtol=1e-12) and small[0] > 0
    y = rng.normal(size=4000)
    huge = allan_deviation(y * 1e200, 1.0)["dev"].to_numpy()
    assert np.all(np.isfinite(huge)) and np.allclose(huge / 1e200, allan_deviation(y, 1.0)["dev"].to_numpy())


@pytest.mark.parametrize("n", [1, 7, 32_768, 4 * 32_768 + 5, 9 * 32_768 + 3])
@pytest.mark.parametrize(
    ("dtype", "scale"),
    [(np.float64, 1e-300), (np.float64, 1e-5), (np.float64, 1.0), (np.float64, 1e250), (np.float32, 1e-3)],
)
def test_streamed_phase_equals_the_scaled_copy_bit_for_bit(n, scale, dtype):
    """The fast path (no scaled copy, blocks summed in lockstep) is the general one, exactly."""
    from allanflow.stats.allan import rate_data, unit_phase

    rng = np.random.default_rng(n)
    y = ((rng.standard_normal(n) * 1e-3 + 9.80665) * scale).astype(dtype)
    x, exponent = unit_phase(y)
    unit_y, expected_exponent = rate_data(y)
    assert exponent == expected_exponent
    assert np.array_equal(x, rate_to_phase(unit_y, 1.0))


@settings(max_examples=200, deadline=None)
@given(y=hnp.arrays(np.float64, st.integers(1, 300), elements=st.floats(allow_nan=False, allow_infinity=False)))
def test_streamed_phase_equals_the_scaled_copy_for_any_finite_values(y):
    from allanflow.stats.allan import rate_data, unit_phase

    x, exponent = unit_phase(y)
    unit_y, expected_exponent = rate_data(y)
    assert exponent == expected_exponent and np.array_equal(x, rate_to_phase(unit_y, 1.0))


def test_a_failed_stage_names_each_tables_own_kind(tmp_path):
    from allanflow.contracts import AllanMeta
    from allanflow.files import read_meta
    from allanflow.stats.allan import write_failed

    kinds_out = [str(tmp_path / "allan_modified.parquet"), str(tmp_path / "allan_total.parquet")]
    write_failed(AllanMeta.failed("s1", "no samples kept"), str(tmp_path / "allan.parquet"), kinds_out)
    metas = {name: read_meta(tmp_path / f"{name}.parquet") for name in ("allan", "allan_modified", "allan_total")}
    assert {name: m["kind"] for name, m in metas.items()} == {
        "allan": "overlapping",
        "allan_modified": "modified",
        "allan_total": "total",
    }
    assert all(m["status"] == "fail" and m["reason"] == "no samples kept" for m in metas.values())
