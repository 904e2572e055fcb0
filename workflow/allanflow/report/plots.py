"""Matplotlib figures of the reports, returned as PNG bytes (deterministic: no timestamps, fixed DPI).

Colours are the Okabe-Ito palette (safe for colour-blind readers, distinct in grey print); every axis
is labelled with its SI unit.
"""

from __future__ import annotations

import base64
import io
import math

import matplotlib
import numpy as np
import polars as pl
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure  # not pyplot: no GUI state to keep, and half a second less per job
from matplotlib.ticker import FixedFormatter, FixedLocator, FuncFormatter, LogLocator, MaxNLocator, NullLocator
from PIL import Image

from allanflow.domain import AXES, TERMS, kind_of

OKABE_ITO = ["#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442", "#000000"]
TERM_STYLE = {"Q": ":", "N": "--", "B": "-.", "K": (0, (5, 1, 1, 1)), "R": (0, (1, 3))}
UNIT = {"accel": "m/s²", "gyro": "rad/s"}


def data_uri(png: bytes) -> str:
    """A PNG as a data URI, so the page that shows it opens offline."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def unit_of(channel: str) -> str:
    """The SI unit of a channel of the samples (an axis or the temperature), for axis labels."""
    return "°C" if channel == "temp_c" else UNIT[kind_of(channel)]


MAX_COLUMNS = 1000  # points per plotted series: min/max per pixel column of a ~1000 px wide figure
# where matplotlib would place a panel's title (nothing sits above the panels), given: placing it itself
# measures every tick label of the panel once more at each draw
TITLE_Y = 1.0

# a linear axis' labels below 10⁻³ or from 10⁴ are written over a common power of ten (1e−4 atop the
# axis), not as 0.0001 or 0.00005
matplotlib.rcParams.update(
    {
        "font.size": 9,
        "axes.grid": True,
        "grid.alpha": 0.3,
        "svg.hashsalt": "allanflow",
        "axes.formatter.limits": (-3, 4),
    }
)


def panels(rows: int, cols: int, width: float, height: float, **kwargs) -> tuple[Figure, np.ndarray]:
    """A figure of ``width`` x ``height`` inches and its ``rows`` x ``cols`` array of panels
    (``kwargs``: :meth:`matplotlib.figure.Figure.subplots`' options, e.g. ``sharex``)."""
    fig = Figure(figsize=(width, height))
    return fig, fig.subplots(rows, cols, squeeze=False, **kwargs)


def stacked(channels: int, row_height: float) -> tuple:
    """The layout of channels in bands above each other (sharing their time axis): rows, cols, width
    and height (inches)."""
    return channels, 1, 10, row_height * channels + 0.6


def grid(axes: int, panel_width: float, panel_height: float) -> tuple:
    """The layout of one panel per axis, three to a row: rows, cols, width and height (inches)."""
    cols = min(3, axes)
    rows = int(np.ceil(axes / cols))
    return rows, cols, panel_width * cols, panel_height * rows


TIME_ROW, WARMUP_ROW = 1.4, 1.9  # inches of a channel's band in the recording, of a kind's in the warm-up
ADEV_PANEL, TEMPERATURE_PANEL = (3.6, 3.0), (4.8, 3.0)  # inches (width, height): an axis' panel, a kind's
RESIDUALS = (1, 1, 10, 2.8)
DPI = 90
# zlib level of the PNGs: flat colours on white pack at level 3 to within 3 % of level 6 (PIL's
# default) in two thirds of its time (encoding is 30-50 ms a figure either way)
PNG_COMPRESS_LEVEL = 3
LINEAR_BINS = 5  # at most this many intervals between the labelled ticks of a linear axis
# of a band of stacked channels (about an inch high): three or four labels read as well as five or
# six, and each label is a text, the costliest thing a figure draws (a few ms each, matplotlib 3.11)
STACKED_BINS = 4


def png(
    fig,
    left: float = 0.75,
    right: float = 0.15,
    bottom: float = 0.5,
    top: float = 0.3,
    gap_x: float = 0.0,
    gap_y: float = 0.0,
) -> bytes:
    """The figure as PNG bytes, laid out with fixed margins and gaps between panels (inches).

    Fixed, not "tight": a tight layout measures every tick label of every panel before drawing, which
    costs as much as the drawing itself, and these figures have known labels. Few ticks
    (:func:`fewer_ticks`), a fast zlib level (PNG_COMPRESS_LEVEL), RGB without alpha. No metadata
    (no matplotlib version, no time): the same figure gives the same bytes.
    """
    width, height = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    panel_w = (width - left - right - (cols - 1) * gap_x) / cols
    panel_h = (height - bottom - top - (rows - 1) * gap_y) / rows
    fig.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        bottom=bottom / height,
        top=1 - top / height,
        wspace=gap_x / panel_w,
        hspace=gap_y / panel_h,
    )
    for ax in fig.axes:
        fewer_ticks(ax)
    fig.set_dpi(DPI)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    # opaque RGB, not Agg's RGBA: a quarter fewer bytes to deflate, and a smaller page
    rgba = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    buffer = io.BytesIO()
    rgba.convert("RGB").save(buffer, format="png", compress_level=PNG_COMPRESS_LEVEL)
    return buffer.getvalue()


SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
FEW_DECADES = 2.0  # a log axis spanning fewer decades is also ticked at 2 and 5 times each decade


def log_label(value: float, pos=None) -> str:
    """A log axis' tick label as plain text: 10⁻³, 2×10⁻³ (matplotlib's default is mathtext, whose
    parsing was a fifth of a figure's CPU)."""
    if not (value > 0 and math.isfinite(value)):
        return ""
    exponent = math.floor(math.log10(value) + 1e-9)
    mantissa = value / 10.0**exponent
    power = "10" + str(exponent).translate(SUPERSCRIPT)
    return power if abs(mantissa - 1) < 1e-6 else f"{mantissa:.3g}×{power}"


def signed_label(value: float) -> str:
    """A number as plain text in the figures' notation: −2.1×10⁻⁵, 0."""
    if value == 0 or not math.isfinite(value):
        return "0" if value == 0 else str(value)
    return ("−" if value < 0 else "") + log_label(abs(value))


def fewer_ticks(ax) -> None:
    """Ticks a reader needs and no more (each one a few matplotlib objects, most of a figure's CPU): a
    log axis ticked at its decades (and at 2 and 5 where it spans fewer than FEW_DECADES), labelled as
    plain text, with no minor ticks; a linear axis' ticks at round numbers, at most LINEAR_BINS
    intervals apart. Only the ticks within the axis' limits are made: a locator also returns one beyond
    each end, which matplotlib builds as a tick and never draws. An axis a figure labelled itself
    (a :class:`~matplotlib.ticker.FixedFormatter`: the bands of :class:`Band`) keeps its ticks."""
    for axis, limits in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
        if isinstance(axis.get_major_formatter(), FixedFormatter):  # a figure's own labelled ticks
            continue
        lo, hi = sorted(limits)
        if axis.get_scale() == "log":
            few = lo > 0 and math.log10(hi / lo) < FEW_DECADES
            locator = LogLocator(subs=(1.0, 2.0, 5.0) if few else (1.0,))
            axis.set_major_formatter(FuncFormatter(log_label))
            axis.set_minor_locator(NullLocator())
        elif axis.get_scale() == "linear":
            locator = MaxNLocator(nbins=LINEAR_BINS, steps=[1, 2, 5, 10], min_n_ticks=3)
        else:
            continue
        slack = 1e-9 * (hi - lo)
        values = [v for v in locator.tick_values(lo, hi) if lo - slack <= v <= hi + slack]
        axis.set_major_locator(FixedLocator(values))


def warm_up() -> None:
    """Load what every report's figures use, once: the fonts' files found and matplotlib's mathtext
    grammar built, by drawing a small log-log panel with the kinds of text a report has. A process
    that forks a child per report (the worker) so gives them to each child."""
    fig, axs = panels(1, 1, 3.0, 2.0)
    ax = axs[0, 0]
    ax.loglog([0.01, 100.0], [1e-4, 1e-2], "o", label="τ")
    ax.annotate("N", (1.0, 1e-3), fontsize=7)
    ax.set_title("ax")
    ax.legend(fontsize=6)
    png(fig)


def envelope(t: np.ndarray, y: np.ndarray, columns: int = MAX_COLUMNS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min/max of y per column of time: what a screen can show of a long series."""
    if t.size <= 2 * columns:
        return t, y, y
    edges = np.linspace(0, t.size, columns + 1).astype(np.int64)
    lo = np.minimum.reduceat(y, edges[:-1])
    hi = np.maximum.reduceat(y, edges[:-1])
    return t[edges[:-1]], lo, hi


def timeseries(
    samples,
    t_s: np.ndarray,
    cut_t: float | None,
    kept: tuple[float, float] | None,
    gaps_t: list[float],
    cuts: list[tuple[float, float]] = (),
) -> bytes:
    """Each channel of ``samples`` (a DataFrame or ColumnTable) over its time ``t_s`` (s), with the
    warm-up cut, the kept stretch, the gaps and the stretches cut for motion or reorientation marked.

    One panel, the channels in bands above each other (:class:`Band`), each ticked in its channel's
    unit, all on one time axis: one panel, not one per channel, as matplotlib's fixed cost of a panel
    and of its ticks was most of this figure's CPU.
    """
    channels = [c for c in samples.columns if c not in ("t", "line")]
    fig, axs = panels(1, 1, *stacked(len(channels), TIME_ROW)[2:])
    ax = axs[0, 0]
    t = t_s / 3600.0
    ticks: list[tuple[float, str]] = []
    for k, name in enumerate(channels):
        tt, lo, hi = envelope(t, samples[name].to_numpy())
        band = Band(len(channels) - 1 - k, float(np.nanmin(lo)), float(np.nanmax(hi)))
        # steps, not slopes, between the columns: straight edges deflate to a PNG a sixth smaller
        ax.fill_between(tt, band.place(lo), band.place(hi), color=OKABE_ITO[k % 6], lw=0.6, step="mid")
        ticks += band.ticks()
        band_label(ax, band, f"{name} [{band.scale_text()}{unit_of(name)}]")
    band_axis(ax, len(channels), ticks)
    if cut_t is not None:
        ax.axvline(cut_t / 3600.0, color="black", lw=1.2, ls="--")
    if kept:
        ax.axvspan(kept[0] / 3600.0, kept[1] / 3600.0, color="#999999", alpha=0.12, lw=0)
    mark_spans(ax, [g / 3600.0 for g in gaps_t[:50]], [(a / 3600.0, b / 3600.0) for a, b in cuts[:50]])
    ax.set_xlabel("time since the first sample [h]")  # the key is the page's caption
    return png(fig, left=1.0, top=0.25)


def band_label(ax, band: Band, text: str) -> None:
    """A band's channel label, left of its tick labels, as a y axis' label would be."""
    ax.text(
        BAND_LABEL_X, band.base + 0.5, text, transform=ax.get_yaxis_transform(), rotation=90, ha="center", va="center"
    )


def band_axis(ax, bands: int, ticks: list[tuple[float, str]]) -> None:
    """The y axis of a panel of ``bands`` stacked bands: every band's ticks (position, label), a line
    between bands, and no vertical grid lines (the bands share the time axis, labelled below)."""
    ax.yaxis.set_major_locator(FixedLocator([y for y, _ in ticks]))
    ax.yaxis.set_major_formatter(FixedFormatter([text for _, text in ticks]))
    ax.set_ylim(0, bands)
    lines = LineCollection(
        [[(0, y), (1, y)] for y in range(1, bands)], colors="black", lw=0.8, transform=ax.get_yaxis_transform()
    )
    ax.add_collection(lines, autolim=False)
    ax.grid(False, axis="x")


BAND_LABEL_X = -0.075  # where a band's channel label sits, in the panel's width left of its y axis
BAND_MARGIN = 0.08  # of a band's height kept clear above and below its channel's data


class Band:
    """A channel's band in a panel of stacked channels: its data range ``lo`` .. ``hi`` (its unit)
    placed within [``base``, ``base`` + 1] of the panel's y axis, and ticked at round values."""

    def __init__(self, base: int, lo: float, hi: float) -> None:
        if not (math.isfinite(lo) and math.isfinite(hi)):
            lo, hi = 0.0, 0.0
        if hi <= lo:  # a constant channel: a range around its value
            pad = max(abs(lo), 1.0) * 0.05
            lo, hi = lo - pad, hi + pad
        self.base, self.lo, self.hi = base, lo, hi
        values = MaxNLocator(nbins=STACKED_BINS, steps=[1, 2, 5, 10], min_n_ticks=3).tick_values(lo, hi)
        self.values = [float(v) for v in values if lo <= v <= hi]
        largest = max((abs(v) for v in self.values), default=0.0)
        outside = largest and not (SMALL <= largest < LARGE)
        self.exponent = math.floor(math.log10(largest)) if outside else 0

    def place(self, values):
        """``values`` (the channel's unit) as positions on the panel's y axis."""
        inner = 1 - 2 * BAND_MARGIN
        return self.base + BAND_MARGIN + inner * (np.asarray(values, dtype=float) - self.lo) / (self.hi - self.lo)

    def ticks(self) -> list[tuple[float, str]]:
        """The band's ticks: (position, label in the channel's unit over 10^exponent)."""
        scaled = [v / 10.0**self.exponent for v in self.values]
        step = min((b - a for a, b in zip(scaled, scaled[1:])), default=1.0)
        decimals = max(0, -math.floor(math.log10(step) + 1e-9))
        labels = [f"{v:.{decimals}f}".replace("-", "−") for v in scaled]
        return [(float(self.place(v)), label) for v, label in zip(self.values, labels)]

    def scale_text(self) -> str:
        """The power of ten the labels are written over, as the unit's prefix: '10⁻³ ', or ''."""
        return f"10{str(self.exponent).translate(SUPERSCRIPT)} " if self.exponent else ""


SMALL, LARGE = 1e-2, 1e4  # labels outside are written over a power of ten (1.5 [10⁻³ rad/s], not 0.0015)


def mark_spans(ax, gaps: list[float], cuts: list[tuple[float, float]]) -> None:
    """The gaps (red lines) and the stretches cut (orange bands) of a panel across its height, at
    their times (the x axis' unit): one collection each, not an artist per mark, and left out of the
    autoscaling (they span the panel, whatever its data)."""
    across = ax.get_xaxis_transform()
    if gaps:
        lines = LineCollection([[(t, 0.0), (t, 1.0)] for t in gaps], colors=OKABE_ITO[3], lw=0.8, transform=across)
        ax.add_collection(lines, autolim=False)
    if cuts:
        bands = [[(a, 0.0), (b, 0.0), (b, 1.0), (a, 1.0)] for a, b in cuts]
        ax.add_collection(
            PolyCollection(bands, facecolors=OKABE_ITO[1], alpha=0.3, lw=0, transform=across), autolim=False
        )


def warmup(evidence: dict, cut_s: float, offset_s: float) -> bytes:
    """:func:`warmup_figure` as PNG bytes."""
    return png(warmup_figure(evidence, cut_s, offset_s), left=1.0, top=WARMUP_LEGEND)


def warmup_figure(evidence: dict, cut_s: float, offset_s: float) -> Figure:
    """Per sensor kind (the accelerometer's axes, the gyroscope's, the temperature: one unit each), one
    band of the panel, ticked in its unit: each channel's block means with its settled level removed
    in the channel's colour, its ±3σ white-noise band of a block mean, its fitted settling where that
    is evidence (a significant fit that converged), and the cut; the legend names each channel with
    its fit's verdict.

    ``evidence`` is qc.json's ``trim.warmup_evidence``: per channel the block centres (s from the
    segment's start), their means (the channel's unit), the white-noise sigma of a block mean and the
    settling model c + d t + a exp(-t / tau_s). ``cut_s`` (s from the segment's start) and ``offset_s``
    (the segment's start, s) place the cut on the record's time axis (min).
    """
    channels = evidence["channels"]
    groups = channel_groups(list(channels))
    fig, axs = panels(1, 1, *stacked(len(groups), WARMUP_ROW)[2:])
    ax = axs[0, 0]
    colour = {name: OKABE_ITO[k % 6] for k, name in enumerate(channels)}
    ticks: list[tuple[float, str]] = []
    for k, (label, names) in enumerate(groups.items()):
        shown = {name: warmup_values(channels[name], offset_s) for name in names}
        everything = np.concatenate([[0.0], *(v for w in shown.values() for v in w[1:] if v is not None)])
        band = Band(len(groups) - 1 - k, float(np.nanmin(everything)), float(np.nanmax(everything)))
        for name, (t, removed, settling, spread) in shown.items():
            warmup_series(ax, band, t, removed, settling, spread, colour[name], legend_label(name, channels[name]))
        ticks += band.ticks()
        band_label(ax, band, f"{label} [{band.scale_text()}{unit_of(names[0])}]")
    band_axis(ax, len(groups), ticks)
    ax.axvline((cut_s + offset_s) / 60.0, color="black", ls="--", lw=1.2)
    ax.legend(fontsize=6, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=4, frameon=False, borderaxespad=0.2)
    ax.set_xlabel("time [min]")  # the key is the page's caption
    return fig


WARMUP_LEGEND = 0.55  # inches above the warm-up panel: its legend, two rows of four channels


def channel_groups(names: list[str]) -> dict[str, list[str]]:
    """The channels of one unit, in the order they come: the accelerometer's axes, the gyroscope's,
    and every other channel (the temperature) alone."""
    groups: dict[str, list[str]] = {}
    for name in names:
        groups.setdefault(kind_of(name) if name in AXES else name, []).append(name)
    return groups


def warmup_values(ev: dict, offset_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """One channel's warm-up evidence ``ev`` (qc.json's, as :func:`warmup` reads it) as drawn: the block
    times (min), the block means with the settled level removed, the fitted settling where it is
    evidence (else None) and the ±3σ spread of a block mean (its unit; None without a sigma)."""
    block_t = np.asarray(ev["block_t_s"], dtype=float)
    means = np.asarray(ev["block_mean"], dtype=float)
    removed = means - settled_level(ev, block_t, means)
    settling = None
    if settling_shown(ev)[0]:
        m = ev["model"]
        settling = m["a"] * np.exp(-block_t / m["tau_s"])
    spread = np.array([-3 * ev["sigma_block"], 3 * ev["sigma_block"]]) if ev["sigma_block"] else None
    return (block_t + offset_s) / 60.0, removed, settling, spread


def legend_label(name: str, ev: dict) -> str:
    """A channel's legend entry: its name and its settling fit's verdict."""
    note = settling_shown(ev)[1]
    return f"{name}: {note}" if note else name


def warmup_series(ax, band: Band, t, removed, settling, spread, color: str, label: str) -> None:
    """One channel's warm-up evidence (:func:`warmup_values`) in its ``band`` of panel ``ax``."""
    if spread is not None:  # nested grey bands: one step per channel
        ax.axhspan(*band.place(spread), color="#999999", alpha=0.15, lw=0)
    ax.plot(t, band.place(removed), "o", ms=2.5, color=color, label=label)
    if settling is not None:
        ax.plot(t, band.place(settling), color=color, lw=1.2)


def settling_shown(ev: dict) -> tuple[bool, str | None]:
    """Whether a channel's settling fit is drawn as evidence, and its verdict for the legend (why not)."""
    model = ev.get("model")
    if ev.get("converged") is False:
        return False, "fit did not converge"
    if model is None:
        return False, None
    if ev.get("significant") is False:
        return False, f"fit T = {model['tau_s'] / 60:.1f} min, not significant"
    return True, f"fit, T = {model['tau_s'] / 60:.1f} min"


def settled_level(ev: dict, block_t: np.ndarray, means: np.ndarray) -> np.ndarray | float:
    """The level a channel settles to, per block (its unit): the fitted c + d t where the settling is
    drawn, else the median of the last third of the block means (a level the data show)."""
    if settling_shown(ev)[0]:
        m = ev["model"]
        return m["c"] + m["d"] * block_t
    return float(np.median(means[-max(1, means.size // 3) :])) if means.size else 0.0


def fitted_mask(tau: np.ndarray, quality: dict | None) -> np.ndarray:
    """Which of the taus ``tau`` (s) the fit used: within its tau range and outside every range left
    out (``quality``: noise.json's fit_quality of the axis; None: all of them)."""
    if not quality:
        return np.ones(tau.shape, dtype=bool)
    inside = (tau >= quality["tau_min_s"] * (1 - 1e-9)) & (tau <= quality["tau_max_s"] * (1 + 1e-9))
    for r in quality.get("excluded") or ():
        inside &= ~((tau >= r["tau_lo_s"] * (1 - 1e-9)) & (tau <= r["tau_hi_s"] * (1 + 1e-9)))
    return inside


def over_fit(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values`` where ``mask`` holds, NaN elsewhere (matplotlib leaves a gap at a NaN)."""
    return np.where(mask, values, np.nan)


def adev_panels(allan: pl.DataFrame, noise_axes: dict, model_fn, term_fn, quality: dict | None = None) -> bytes:
    """:func:`adev_figure` as PNG bytes."""
    fig = adev_figure(allan, noise_axes, model_fn, term_fn, quality)
    gap_x = SHARED_GAP_X if all(shares_y(ax) for ax in fig.axes) else ADEV_GAP
    return png(fig, gap_x=gap_x, gap_y=SHARED_GAP_Y)


ADEV_GAP = 0.8  # inches between panels that each carry their own tick labels and axis label
SHARED_GAP_X, SHARED_GAP_Y = 0.2, 0.35  # inches beside a panel sharing its row's y axis; above a title


def adev_figure(allan: pl.DataFrame, noise_axes: dict, model_fn, term_fn, quality: dict | None = None) -> Figure:
    """Per axis: the overlapping ADEV (the channel's unit against tau in s) with its 68 % bounds, and,
    only over the tau the fit used, the fitted model and its resolved terms' asymptotes; each tau range
    left out of the fit is shaded and labelled with its reason, showing the data alone.

    The panels share their tau axis, labelled under each column only; a row of axes of one kind (one
    unit) shares its sigma axis too, labelled on the left only: the same scale makes the axes comparable
    at a glance, and every tick label left out is a text less to draw.

    ``noise_axes``: axis -> term -> {value, lo, hi, identifiable} (SI); ``quality``: axis -> noise.json's
    fit_quality ({tau_min_s, tau_max_s, excluded: [{tau_lo_s, tau_hi_s, reason}]}).
    """
    quality = quality or {}
    names = allan["axis"].unique(maintain_order=True).to_list()
    parts = {axis: allan.filter(pl.col("axis") == axis).sort("tau_s") for axis in names}
    rows, cols, width, height = grid(len(names), *ADEV_PANEL)
    fig, axs = panels(rows, cols, width, height)
    for k, axis in enumerate(names):
        ax = axs[k // cols, k % cols]
        if k:
            ax.sharex(axs[0, 0])
        row = names[k - k % cols : k - k % cols + cols]
        shared = len({kind_of(a) for a in row}) == 1 and len(row) > 1
        if shared and k % cols:
            ax.sharey(axs[k // cols, 0])
        ylim = sigma_limits([parts[a] for a in (row if shared else [axis])])
        adev_panel(ax, parts[axis], noise_axes.get(axis), quality.get(axis), model_fn, term_fn, ylim)
        ax.set_title(axis, y=TITLE_Y)
        if k + cols < len(names):  # a panel below shows the shared tau axis
            ax.tick_params(labelbottom=False)
        else:
            ax.set_xlabel("τ [s]")
        if shared and k % cols:
            ax.tick_params(labelleft=False)
        else:
            ax.set_ylabel(f"σ(τ) [{unit_of(axis)}]")
    for k in range(len(names), rows * cols):
        axs[k // cols, k % cols].axis("off")
    axs[0, 0].legend(fontsize=6, loc="best")
    return fig


def shares_y(ax) -> bool:
    """Whether panel ``ax`` shares its y axis with another panel (public API: its sibling group)."""
    return len(ax.get_shared_y_axes().get_siblings(ax)) > 1


def sigma_limits(parts: list[pl.DataFrame]) -> tuple[float, float]:
    """The sigma range (the axes' unit) that shows every ADEV point of ``parts`` with room for the marks:
    a third of the least to three times the largest."""
    return min(float(p["adev"].min()) for p in parts) / 3, max(float(p["adev"].max()) for p in parts) * 3


def adev_panel(ax, part: pl.DataFrame, terms: dict | None, quality: dict | None, model_fn, term_fn, ylim) -> None:
    """One axis' ADEV panel: its points (``part``: allan.parquet's rows of the axis, by tau) with their
    68 % bounds, the fit and its terms' asymptotes and bound bands over the tau the fit used (``terms``:
    term -> {value, lo, hi, identifiable}; ``quality``: the axis' fit_quality), ``ylim`` (the axis' unit)."""
    tau = part["tau_s"].to_numpy()
    dev = part["adev"].to_numpy()
    lo, hi = part["adev_lo"].to_numpy(), part["adev_hi"].to_numpy()
    known = np.isfinite(lo) & np.isfinite(hi) & (lo > 0) & (hi > 0)  # NaN or inf: no band to draw
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.fill_between(tau[known], lo[known], hi[known], color="#7aa6c9", alpha=0.35, lw=0, label="68 % bounds")
    ax.plot(tau, dev, "o", ms=2.5, color=OKABE_ITO[0], label="overlapping ADEV")
    shade_excluded(ax, tau, (quality or {}).get("excluded") or [])
    if terms:
        fine = np.geomspace(tau[0], tau[-1], 200)
        used = fitted_mask(fine, quality)
        model = model_fn(fine, {t: terms[t]["value"] for t in TERMS})
        ax.plot(fine, over_fit(model, used), color="black", lw=1.2, label="fit (over the τ it used)")
        for term in TERMS:
            if terms[term]["identifiable"] and terms[term]["value"] > 0:
                line = over_fit(term_fn(fine, term, terms[term]["value"]), used)
                ax.plot(fine, line, ls=TERM_STYLE[term], lw=0.9, color="#555555", label=term)
        _bound_bands(ax, fine, used, terms, term_fn, ylim[0])
        _mark_terms(ax, tau, dev, terms)
    ax.set_ylim(*ylim)


def _bound_bands(ax, fine: np.ndarray, used: np.ndarray, terms: dict, term_fn, floor: float) -> None:
    """A term the record cannot resolve lies somewhere below its 95 % upper bound's line: each bound is
    a line, and one grey band fills below the highest of them (drawn over the tau the fit used only)."""
    tops = []
    for term in TERMS:
        c = terms[term]
        if not c["identifiable"] and c["hi"] > 0:
            top = over_fit(term_fn(fine, term, c["hi"]), used)
            ax.plot(fine, top, ls=TERM_STYLE[term], lw=0.7, color="#aaaaaa", label=f"{term} < bound")
            tops.append(top)
    if tops:
        highest = np.fmax.reduce(tops)
        ax.fill_between(fine, np.full_like(fine, floor), highest, where=used, color="#bbbbbb", alpha=0.25, lw=0)


def _mark_terms(ax, tau: np.ndarray, dev: np.ndarray, terms: dict) -> None:
    """Where the headline terms are read: N at tau = 1 s, K at tau = 3 s (on their lines), B at the
    minimum; the diamonds are one artist."""
    marks = [("N", 1.0, terms["N"]["value"]), ("K", 3.0, terms["K"]["value"])]
    i = int(np.argmin(dev))
    marks.append(("B", float(tau[i]), float(dev[i])))
    shown = [
        (name, at, value)
        for name, at, value in marks
        if value > 0 and tau[0] <= at <= tau[-1] and (name == "B" or terms[name]["identifiable"])
    ]
    if not shown:
        return
    ax.plot(
        [m[1] for m in shown], [m[2] for m in shown], marker="D", ms=5, mfc="white", mec="#d55e00", mew=1.2, ls="none"
    )
    for name, at, value in shown:
        ax.annotate(name, (at, value), xytext=(4, 4), textcoords="offset points", fontsize=7, color="#d55e00")


def residuals(allan: pl.DataFrame, noise_axes: dict, model_fn, quality: dict | None = None) -> bytes:
    """Relative residual of each point the fit used against the fitted model, one line per axis
    (``quality``: axis -> noise.json's fit_quality, whose tau range and left-out ranges say which)."""
    quality = quality or {}
    fig, axs = panels(*RESIDUALS)
    ax = axs[0, 0]
    for k, axis in enumerate(allan["axis"].unique(maintain_order=True).to_list()):
        terms = noise_axes.get(axis)
        if not terms:
            continue
        part = allan.filter(pl.col("axis") == axis).sort("tau_s")
        tau = part["tau_s"].to_numpy()
        model = model_fn(tau, {t: terms[t]["value"] for t in TERMS})
        relative = over_fit(part["adev"].to_numpy() / model - 1, fitted_mask(tau, quality.get(axis)))
        ax.semilogx(tau, relative, "o-", ms=2.5, lw=0.7, color=OKABE_ITO[k % 8], label=axis)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlabel("τ [s]")
    ax.set_ylabel("σ / model − 1")
    ax.legend(fontsize=7, ncol=6)
    return png(fig, left=0.7)


MAX_REASON_CHARS = 30  # of a left-out range's reason up a panel's height (the page lists it whole)


def shade_excluded(ax, tau: np.ndarray, ranges: list[dict]) -> None:
    """Shade each tau range (s) left out of the fit, from half a grid step below to half above it, and
    label it with its reason (written up the shaded band, from its foot)."""
    if tau.size < 2:
        return
    step = float(np.median(np.diff(np.log(tau)))) / 2
    for k, r in enumerate(ranges):
        lo, hi = r["tau_lo_s"] * np.exp(-step), r["tau_hi_s"] * np.exp(step)
        ax.axvspan(lo, hi, color=OKABE_ITO[1], alpha=0.18, lw=0, label="left out of the fit" if k == 0 else None)
        reason = short_reason(r.get("reason") or "")
        ax.text(
            math.sqrt(lo * hi),
            0.03,
            f"left out: {reason}" if reason else "left out",
            transform=ax.get_xaxis_transform(),
            rotation=90,
            fontsize=6,
            color="#8a5a00",
            ha="center",
            va="bottom",
            clip_on=True,
        )


def short_reason(reason: str) -> str:
    """A reason cut to MAX_REASON_CHARS at a word, with an ellipsis where cut."""
    if len(reason) <= MAX_REASON_CHARS:
        return reason
    return reason[:MAX_REASON_CHARS].rsplit(" ", 1)[0] + "…"


def bias_vs_temperature(block_means: dict[str, list], coefficients: dict[str, dict]) -> bytes:
    """:func:`temperature_figure` as PNG bytes."""
    return png(temperature_figure(block_means, coefficients), gap_x=ADEV_GAP)


def temperature_figure(block_means: dict[str, list], coefficients: dict[str, dict]) -> Figure:
    """Per sensor kind (accelerometer, gyroscope: one unit each), one panel: each axis' block means of
    the bias (minus their mean) against block temperature in the axis' colour, with its fitted
    coefficient's line and 95 % interval as a band, and the coefficient in the legend.

    ``block_means``: ``temp_c`` (°C) and per axis the block means (its unit); ``coefficients``: axis ->
    {value, lo, hi, unit} (the axis' unit per °C), as qc.json's ``trim.temperature`` holds them.
    """
    temp = np.asarray(block_means["temp_c"])
    names = [a for a in block_means if a != "temp_c"]
    kinds = list(dict.fromkeys(kind_of(a) for a in names))
    fig, axs = panels(1, len(kinds), TEMPERATURE_PANEL[0] * len(kinds), TEMPERATURE_PANEL[1])
    x = np.linspace(temp.min(), temp.max(), 20)
    for ax, kind in zip(axs[0], kinds):
        for k, axis in enumerate(names):
            if kind_of(axis) == kind:
                temperature_series(ax, temp, np.asarray(block_means[axis]), coefficients.get(axis), x, axis, k)
        ax.set_xlabel("temperature [°C]")
        ax.set_ylabel(f"bias − mean [{UNIT[kind]}]")
        ax.legend(fontsize=6, loc="upper left")
    return fig


def temperature_series(ax, temp: np.ndarray, means: np.ndarray, c: dict | None, x: np.ndarray, axis: str, k: int):
    """One axis' block means (its unit, minus their mean) against the block temperatures ``temp`` (°C)
    on panel ``ax`` in colour ``k``, with the coefficient ``c`` ({value, lo, hi}, unit per °C) as a
    line and band over ``x`` (°C) through the blocks' mean temperature."""
    color = OKABE_ITO[k % 6]
    y = means - means.mean()
    label = axis
    if c:
        centre = float(temp[: y.size].mean())
        ax.fill_between(x, c["lo"] * (x - centre), c["hi"] * (x - centre), color=color, alpha=0.15, lw=0)
        ax.plot(x, c["value"] * (x - centre), color=color, lw=1)
        label = f"{axis}: {signed_label(c['value'])} {UNIT[kind_of(axis)]}/°C"
    ax.plot(temp[: y.size], y, "o", ms=2.5, color=color, label=label)


MAX_CURVES_PER_SENSOR = 6  # beyond this a sensor's sessions are drawn as a median and a 10-90 % band


def overlay(curves: dict[str, list[tuple[str, str, np.ndarray, np.ndarray]]], sensors: list[str]) -> bytes:
    """Comparison: per axis, the ADEV of every session, one colour per sensor (the same in every panel),
    one line style per session. A sensor with more than MAX_CURVES_PER_SENSOR sessions is drawn as the
    median of its sessions with the 10-90 % band across them, so a campaign of a hundred units stays
    readable."""
    axes_names = list(curves)
    cols = min(3, max(1, len(axes_names)))
    rows = int(np.ceil(len(axes_names) / cols)) or 1
    fig, axs = panels(rows, cols, 3.8 * cols, 3.1 * rows)
    styles = ["-", "--", ":", "-."]
    for k, axis in enumerate(axes_names):
        ax = axs[k // cols, k % cols]
        for sensor in sensors:
            mine = [(session, tau, dev) for s, session, tau, dev in curves[axis] if s == sensor]
            color = OKABE_ITO[sensors.index(sensor) % len(OKABE_ITO)]
            if len(mine) > MAX_CURVES_PER_SENSOR:
                tau, low, median, high = _spread(mine)
                ax.fill_between(tau, low, high, color=color, alpha=0.25, lw=0)
                ax.loglog(tau, median, color=color, lw=1.4, label=f"{sensor}: median of {len(mine)}, 10–90 %")
                continue
            for idx, (session, tau, dev) in enumerate(mine):
                ax.loglog(tau, dev, ls=styles[idx % 4], color=color, lw=1.0, label=f"{sensor}: {session}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(axis, y=TITLE_Y)
        ax.set_xlabel("τ [s]")
        ax.set_ylabel(f"σ(τ) [{unit_of(axis)}]")
        if len(ax.get_legend_handles_labels()[1]) <= 12:
            ax.legend(fontsize=6)
    for k in range(len(axes_names), rows * cols):
        axs[k // cols, k % cols].axis("off")
    return png(fig, gap_x=0.8, gap_y=0.8)


def _spread(curves: list[tuple[str, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """Median and 10/90 % percentiles of several ADEV curves on a common log-spaced tau grid."""
    lo = max(float(tau[0]) for _, tau, _ in curves)
    hi = min(float(tau[-1]) for _, tau, _ in curves)
    grid = np.geomspace(lo, hi, 40) if hi > lo else np.array([lo])
    logs = np.array([np.interp(np.log(grid), np.log(tau), np.log(dev)) for _, tau, dev in curves])
    low, median, high = np.exp(np.percentile(logs, [10, 50, 90], axis=0))
    return grid, low, median, high


def study_fig2(curves: list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> bytes:
    """The study's Fig. 2: every (sensor, axis) ADEV on one log-log panel, with two model curves each.

    ``curves`` holds (sensor, axis, tau_s, adev, fitted model, reference model) per curve, deviations in
    m/s^2: points for the data, a solid line for this run's fit, a dotted one for the reference (Table 2
    by the study's Table 1 model). One family of colours per sensor, one marker per axis.
    """
    fig, axs = panels(1, 1, 8.0, 5.0)
    ax = axs[0, 0]
    sensors = list(dict.fromkeys(c[0] for c in curves))
    markers = {"ax": "o", "ay": "s", "az": "^"}
    shades = [(0, 5, 2), (3, 1, 4)]  # blues and green for the first sensor, reds and purple for the second
    for sensor, axis, tau, dev, fitted, reference in curves:
        shade = shades[sensors.index(sensor) % 2][list(markers).index(axis) if axis in markers else 0]
        color = OKABE_ITO[shade]
        ax.loglog(tau, dev, markers.get(axis, "o"), ms=3.5, mfc="none", color=color, label=f"{sensor} {axis}")
        ax.loglog(tau, fitted, "-", lw=1.1, color=color)
        ax.loglog(tau, reference, ":", lw=1.1, color=color)
    ax.plot([], [], "-", color="black", lw=1.1, label="IEEE fit, this run")
    ax.plot([], [], ":", color="black", lw=1.1, label="Table 2 by Table 1")
    ax.set_xlabel("τ [s]")
    ax.set_ylabel("σ(τ) [m/s²]")
    ax.legend(fontsize=7, ncol=3, loc="lower left")
    return png(fig, left=0.8)
