"""Figures: the lighter ticks (allanflow.ticks) draw the PNG bytes of plain matplotlib ticks."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from allanflow import plots, ticks
from allanflow.fit import model_adev, term_adev

AXES = ("ax", "ay", "az", "gx", "gy", "gz")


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


@pytest.fixture
def plain(monkeypatch):
    """Draw a figure with matplotlib's own ticks: the bytes to match."""

    def draw(make):
        lighter = make()
        with monkeypatch.context() as patch:
            patch.setattr(ticks, "lighten", lambda ax: None)
            return lighter, make()

    return draw


@pytest.mark.parametrize("decades", [5.0, 0.6, 12.0])  # minor ticks unlabelled; labelled; none (too many decades)
def test_adev_panels_and_residuals_are_the_bytes_of_plain_ticks(plain, decades):
    table = allan_table(decades)
    terms = fitted(table)
    excluded = {"ax": [{"tau_lo_s": float(table["tau_s"][0]), "tau_hi_s": float(table["tau_s"][3])}]}
    lighter, reference = plain(lambda: plots.adev_panels(table, terms, model_adev, term_adev, excluded))
    assert lighter == reference
    lighter, reference = plain(lambda: plots.residuals(table, terms, model_adev))
    assert lighter == reference


def test_linear_panels_with_an_offset_and_shared_axes_are_the_bytes_of_plain_ticks(plain):
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 7200.0, 1.0)
    samples = pl.DataFrame(
        {
            "t": t,
            "ax": rng.normal(0.0, 0.02, t.size),
            "az": 9.80665 + rng.normal(0.0, 2e-5, t.size),  # a level far above its spread: an offset label
            "gx": rng.normal(0.0, 3e-5, t.size),  # a scientific order of magnitude
            "temp_c": 31.0 + t / 2000.0,
        }
    )
    lighter, reference = plain(
        lambda: plots.timeseries(samples, t, 1800.0, (1800.0, 7199.0), [3000.0], [(4000.0, 4100.0)])
    )
    assert lighter == reference
    temperature = samples["temp_c"].to_numpy()[::600].tolist()
    means = {"temp_c": temperature, "ax": rng.normal(0, 1e-3, len(temperature)).tolist()}
    means["gx"] = rng.normal(0, 1e-5, len(temperature)).tolist()
    coefficients = {"ax": {"value": 2e-4, "lo": 1e-4, "hi": 3e-4, "unit": "m/s^2/K"}}
    lighter, reference = plain(lambda: plots.bias_vs_temperature(means, coefficients))
    assert lighter == reference


def test_comparison_overlay_is_the_bytes_of_plain_ticks(plain):
    tau = np.geomspace(0.01, 300, 30)
    curves = {
        axis: [("cheap", "a1", tau, 1e-3 / np.sqrt(tau)), ("good", "b1", tau, 1e-4 / np.sqrt(tau))] for axis in AXES[:4]
    }
    lighter, reference = plain(lambda: plots.overlay(curves, ["cheap", "good"]))
    assert lighter == reference


def test_a_log_panel_builds_a_tick_only_where_one_is_drawn():
    fig, axs = plots.panels(1, 1, 4.0, 3.0)
    ax = axs[0, 0]
    ax.loglog([0.01, 1000.0], [1e-5, 1e-2], "o")
    plots.png(fig)
    assert len(ax.xaxis.minorTicks) == 1  # the minor ticks are one line of marks, not a Tick each
    drawn = ticks.drawn(ax.xaxis, ax.xaxis.get_majorticklocs())
    assert drawn.all() and len(ax.xaxis.majorTicks) == drawn.size  # 1e-2 ... 1e3


def test_labels_are_formatted_among_the_ticks_beyond_the_view_too(plain):
    """The tick at 2.25 lies beyond the view: among all ticks the labels read 1.00 and 1.50, among the
    drawn ones alone they would read 1.0 and 1.5."""

    def figure():
        fig, axs = plots.panels(1, 1, 4.0, 3.0)
        axs[0, 0].plot([0.0, 1.0], [0.95, 1.05])
        axs[0, 0].set_yticks([0.5, 1.0, 1.5, 2.25])
        axs[0, 0].set_ylim(0.9, 1.6)
        return plots.png(fig)

    lighter, reference = plain(figure)
    assert lighter == reference


def test_an_inner_panel_of_a_shared_axis_builds_one_tick_for_its_axis():
    fig, axs = plots.panels(2, 1, 4.0, 3.0, sharex=True)
    for ax in axs[:, 0]:
        ax.plot([0.0, 2.0], [0.0, 1.0])
    axs[-1, 0].set_xlabel("time [h]")
    plots.png(fig)
    assert len(axs[0, 0].xaxis.majorTicks) == 1  # drawn at each location in turn
    assert len(axs[-1, 0].xaxis.majorTicks) > 3  # labelled: matplotlib's own ticks


def test_a_panel_whose_axes_differ_in_zorder_keeps_its_drawing_order(plain):
    # a line drawn between the x axis (zorder 3) and the y axis (2.5, the default) must stay above the y
    # axis' ticks, as matplotlib draws it
    def figure():
        fig, axs = plots.panels(1, 1, 4, 3)
        ax = axs[0, 0]
        ax.loglog(np.geomspace(1e-2, 1e3, 30), np.geomspace(1e-4, 1e-1, 30))
        ax.plot([1e-2, 1e-2], [1e-4, 1e-1], lw=4, color="red", zorder=2.7, clip_on=False)
        ax.xaxis.set_zorder(3)
        return plots.png(fig)

    lighter, reference = plain(figure)
    assert lighter == reference
