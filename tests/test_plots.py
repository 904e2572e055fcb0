"""Figures: plain public matplotlib, the same bytes for the same inputs, the fitted model drawn only over
the tau the fit used, and the warm-up evidence with the settled level removed."""

from __future__ import annotations

import ast
import io
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from allanflow.report import plots
from allanflow.stats.fit import model_adev, term_adev
from PIL import Image

AXES = ("ax", "ay", "az", "gx", "gy", "gz")
REPORT = Path(plots.__file__).resolve().parent


def allan_table(decades: float = 5.0, level: float = 1e-3) -> pl.DataFrame:
    """White noise, a flat floor and a random walk per axis, over ``decades`` of tau from 10 ms."""
    tau = np.geomspace(0.01, 0.01 * 10**decades, 40)
    rows = []
    for k, axis in enumerate(AXES):
        scale = level * (1 + 0.3 * k) * (1e-2 if axis.startswith("g") else 1.0)
        dev = scale * np.sqrt(0.01 / tau + 0.02 + tau / 1e4)
        rows.append(pl.DataFrame({"axis": axis, "tau_s": tau, "adev": dev, "adev_lo": dev * 0.9, "adev_hi": dev * 1.1}))
    return pl.concat(rows)


def fitted(table: pl.DataFrame) -> dict:
    """Per axis the five terms, N and B resolved, the others bounds."""
    out = {}
    for axis in AXES:
        dev = table.filter(pl.col("axis") == axis)["adev"].to_numpy()
        n, b = dev[0] * 0.1, dev.min() / 1.5
        out[axis] = {
            t: {"value": v, "lo": v * 0.9, "hi": max(v, 1e-9) * 1.2 + (0 if ok else n), "identifiable": ok}
            for t, v, ok in (("Q", 0.0, False), ("N", n, True), ("B", b, True), ("K", 0.0, False), ("R", 0.0, False))
        }
    return out


def session_figures() -> list[bytes]:
    """The five figures of a session report of six axes and the temperature."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 7200.0, 2.0)
    channels = (*AXES, "temp_c")
    samples = pl.DataFrame({"t": t, **{c: rng.normal(0.0, 1e-3, t.size) for c in channels}})
    table = allan_table()
    terms = fitted(table)
    quality = {
        "ax": {
            "tau_min_s": 0.05,
            "tau_max_s": 100.0,
            "excluded": [{"tau_lo_s": 0.01, "tau_hi_s": 0.04, "reason": "an output filter's time constant (0.02 s)"}],
        }
    }
    temp = np.linspace(30.0, 34.0, 12)
    means = {"temp_c": temp.tolist(), **{a: (2e-5 * temp + rng.normal(0, 1e-5, temp.size)).tolist() for a in AXES}}
    coefficients = {a: {"value": 2e-5, "lo": 1e-5, "hi": 3e-5, "unit": "m/s^2/K"} for a in AXES}
    return [
        plots.timeseries(samples, t, 600.0, (600.0, 7198.0), [3000.0], [(4000.0, 4100.0)]),
        plots.warmup(warmup_evidence(), 600.0, 0.0),
        plots.adev_panels(table, terms, model_adev, term_adev, quality),
        plots.residuals(table, terms, model_adev, quality),
        plots.bias_vs_temperature(means, coefficients),
    ]


def warmup_evidence(level: float = 0.28, drift: float = 1e-6) -> dict:
    """A settling channel on a level of ``level`` m/s^2 with a slow drift, one that did not converge
    (its time constant at the record's length) and one without a settling."""
    blocks = np.arange(30.0, 7200.0, 60.0)
    settling = level + drift * blocks + 0.01 * np.exp(-blocks / 600.0)
    flat = np.full(blocks.size, -0.17)
    return {
        "block_s": 60.0,
        "channels": {
            "ax": {
                "block_t_s": blocks.tolist(),
                "block_mean": settling.tolist(),
                "sigma_block": 1e-4,
                "settle_s": 2800.0,
                "model": {"c": level, "d": drift, "a": 0.01, "tau_s": 600.0},
                "significant": True,
                "converged": True,
            },
            "ay": {
                "block_t_s": blocks.tolist(),
                "block_mean": (flat + 1e-6 * blocks).tolist(),
                "sigma_block": 1e-4,
                "settle_s": 0.0,
                "model": {"c": -0.3, "d": 0.0, "a": 0.13, "tau_s": 10_000.0},
                "significant": False,
                "converged": False,
            },
            "az": {
                "block_t_s": blocks.tolist(),
                "block_mean": flat.tolist(),
                "sigma_block": 1e-4,
                "settle_s": 0.0,
                "model": None,
            },
        },
        "settle_s": 2800.0,
    }


def test_the_same_inputs_draw_the_same_png_bytes():
    first, second = session_figures(), session_figures()
    assert first == second
    assert all(png[:8] == b"\x89PNG\r\n\x1a\n" for png in first)


def test_a_figure_is_its_size_at_the_reports_dpi_and_carries_no_metadata():
    png = plots.residuals(allan_table(), fitted(allan_table()), model_adev)
    image = Image.open(io.BytesIO(png))
    width, height = plots.RESIDUALS[2:]
    assert image.size == (round(width * plots.DPI), round(height * plots.DPI))
    assert b"tEXt" not in png and b"tIME" not in png  # no software version, no time: bytes depend on inputs only


def test_the_report_package_uses_no_private_attribute_of_another_library():
    for path in sorted(REPORT.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                pytest.fail(f"{path.name}:{node.lineno} reads {node.attr}")


def line_over(ax, label: str) -> np.ndarray:
    """The taus (s) where the line labelled ``label`` of panel ``ax`` is drawn (not NaN)."""
    line = next(line for line in ax.get_lines() if line.get_label() == label)
    x, y = (np.asarray(v, dtype=float) for v in line.get_data())
    return x[np.isfinite(y)]


def test_the_model_is_drawn_only_over_the_tau_the_fit_used():
    table = allan_table()
    quality = {
        "ax": {
            "tau_min_s": 0.05,
            "tau_max_s": 100.0,
            "excluded": [
                {"tau_lo_s": 0.01, "tau_hi_s": 0.04, "reason": "output filter"},
                {"tau_lo_s": 3.0, "tau_hi_s": 5.0, "reason": "a hump found by refitting"},
            ],
        }
    }
    fig = plots.adev_figure(table, fitted(table), model_adev, term_adev, quality)
    ax, ay = fig.axes[0], fig.axes[1]
    drawn = line_over(ax, "fit (over the τ it used)")
    assert drawn.min() >= 0.05 and drawn.max() <= 100.0
    assert not np.any((drawn >= 3.0) & (drawn <= 5.0))
    assert line_over(ax, "N").max() <= 100.0  # a resolved term's asymptote, too
    data = line_over(ax, "overlapping ADEV")
    assert data.min() == pytest.approx(0.01) and data.max() == pytest.approx(1000.0)  # the data alone, everywhere
    assert line_over(ay, "fit (over the τ it used)").min() == pytest.approx(0.01)  # no quality: the whole range
    labels = [text.get_text() for text in ax.texts]
    assert "left out: output filter" in labels and "left out: a hump found by refitting" in labels


def band_labels(band: plots.Band) -> list[float]:
    """A band's tick labels read back as numbers in its channel's unit."""
    return [float(text.replace("−", "-")) * 10.0**band.exponent for _, text in band.ticks()]


def test_each_channel_of_the_recording_is_ticked_in_its_own_unit_within_its_band():
    band = plots.Band(base=2, lo=-0.23, hi=0.21)
    positions = [y for y, _ in band.ticks()]
    assert band_labels(band) == pytest.approx([-0.2, 0.0, 0.2])
    assert all(2 + plots.BAND_MARGIN - 1e-12 <= y <= 3 - plots.BAND_MARGIN + 1e-12 for y in positions)
    assert float(band.place(0.0)) == pytest.approx(2 + plots.BAND_MARGIN + (1 - 2 * plots.BAND_MARGIN) * 0.23 / 0.44)
    assert band.scale_text() == ""


def test_a_band_of_small_values_writes_its_labels_over_a_power_of_ten_in_its_unit():
    band = plots.Band(base=0, lo=-7.5e-5, hi=6e-5)
    assert band.exponent == -5 and band.scale_text() == "10⁻⁵ "
    assert band_labels(band) == pytest.approx([-5e-5, 0.0, 5e-5])
    assert [text for _, text in band.ticks()] == ["−5", "0", "5"]


def test_a_constant_channel_gets_a_band_around_its_value():
    band = plots.Band(base=0, lo=33.0, hi=33.0)
    assert band.lo < 33.0 < band.hi
    assert 33.0 in band_labels(band)


def legend_texts(ax) -> list[str]:
    return [text.get_text() for text in ax.get_legend().get_texts()]


def test_bias_against_temperature_is_one_panel_per_sensor_kind_with_each_axis_coefficient():
    temp = np.linspace(30.0, 34.0, 12)
    means = {"temp_c": temp.tolist(), **{a: (2e-5 * temp).tolist() for a in AXES}}
    coefficients = {a: {"value": -2.1e-5, "lo": -3e-5, "hi": -1e-5, "unit": "m/s^2/degC"} for a in AXES[:3]}
    fig = plots.temperature_figure(means, coefficients)
    accel, gyro = fig.axes
    assert legend_texts(accel) == [f"{a}: −2.1×10⁻⁵ m/s²/°C" for a in AXES[:3]]
    assert legend_texts(gyro) == ["gx", "gy", "gz"]  # no coefficient: the axis alone
    assert accel.get_ylabel() == "bias − mean [m/s²]" and gyro.get_ylabel() == "bias − mean [rad/s]"


def test_the_warm_up_is_one_panel_with_a_band_per_sensor_kind_and_each_channels_verdict():
    fig = plots.warmup_figure(warmup_evidence(), 600.0, 0.0)
    (ax,) = fig.axes
    assert legend_texts(ax) == ["ax: fit, T = 10.0 min", "ay: fit did not converge", "az"]
    assert [text.get_text() for text in ax.texts] == ["accel [10⁻³ m/s²]"]  # the band's labels span ±0.01 m/s²
    curves = [line for line in ax.get_lines() if line.get_marker() == "None"]
    assert len(curves) == 2  # the settling of ax alone (ay's did not converge), and the cut


def test_a_long_reason_is_cut_at_a_word_on_the_figure():
    reason = "quantization steps dominate below this tau, as the checks' filter hint says for this recording"
    short = plots.short_reason(reason)
    assert short.endswith("…") and len(short) <= plots.MAX_REASON_CHARS + 1 and reason.startswith(short[:-1])


def test_the_warm_up_evidence_shows_the_settled_level_removed():
    blocks = np.arange(30.0, 7200.0, 60.0)
    evidence = warmup_evidence()
    ax = evidence["channels"]["ax"]
    removed = np.asarray(ax["block_mean"]) - plots.settled_level(ax, blocks, np.asarray(ax["block_mean"]))
    assert removed[-1] == pytest.approx(0.0, abs=1e-6)  # not the 0.28 m/s^2 the level sits at
    assert removed[0] == pytest.approx(0.01 * np.exp(-30.0 / 600.0), rel=1e-9)
    flat = evidence["channels"]["az"]
    assert np.allclose(
        np.asarray(flat["block_mean"]) - plots.settled_level(flat, blocks, np.asarray(flat["block_mean"])), 0.0
    )


def test_a_settling_fit_that_did_not_converge_is_named_and_not_drawn():
    channels = warmup_evidence()["channels"]
    assert plots.settling_shown(channels["ax"]) == (True, "fit, T = 10.0 min")
    assert plots.settling_shown(channels["ay"]) == (False, "fit did not converge")
    assert plots.settling_shown(channels["az"]) == (False, None)
    flat = np.asarray(channels["ay"]["block_mean"])
    level = plots.settled_level(channels["ay"], np.asarray(channels["ay"]["block_t_s"]), flat)
    assert level == pytest.approx(float(np.median(flat[-(flat.size // 3) :])))  # the data's own level, not c


@pytest.mark.slow
def test_a_session_page_rendered_twice_is_the_same_bytes(built, tmp_path):
    """The whole page, its five figures included: the same inputs give the same bytes."""
    import json

    import yaml
    from allanflow.report import session_page
    from allanflow.runtime.config import resolved, stage_settings

    config = resolved(yaml.safe_load((built / "config.yaml").read_text()))
    settings = json.loads(json.dumps(stage_settings(config, "m2", "report")))
    r = built / "results" / "m2"
    inputs = [str(r / name) for name in ("samples.parquet", "rejects.csv", "qc.json", "allan.parquet", "noise.json")]
    pages = [tmp_path / "first.html", tmp_path / "second.html"]
    for page in pages:
        session_page.run(settings, *inputs, str(page))
    assert pages[0].read_bytes() == pages[1].read_bytes()
    assert pages[0].read_bytes().count(b"data:image/png;base64,") >= 4
