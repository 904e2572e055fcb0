"""Report: one self-contained HTML page per session (figures embedded, CSS inline, no external request).

Every string that comes from a config, a file header or a file name reaches the page through Jinja2's
autoescaping; figures are PNG data URIs.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import jinja2
import numpy as np
import polars as pl

from allanflow.contracts import QC, Noise
from allanflow.domain import TERMS, is_accel, kind_of
from allanflow.export.estimators import kalibr_parameters
from allanflow.report import plots
from allanflow.report.headline import axis_headlines, engineer_unit, number, signed_cell, term_cell
from allanflow.report.status import session_status, status_reasons
from allanflow.stats.fit import model_adev, term_adev
from allanflow.study.replay import session_replay
from allanflow.units import GYRO_DISPLAY_UNITS, STANDARD_GRAVITY, STUDY_UNITS


@functools.cache
def environment() -> jinja2.Environment:
    """Templates from the installed package (importlib.resources), autoescaped; one per process, so
    that each template is compiled once (jinja2 keeps the compiled ones)."""
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("allanflow.report", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"], default=True),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["num"] = fmt_number
    return env


def fmt_number(value, digits: int = 3) -> str:
    """Engineering-friendly number: 3 significant digits, '—' for missing."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def spectral_of(noise: Noise) -> dict:
    """noise.json's spectral cross-check of N per axis (axis -> {N, lo, hi, segments, agrees, reason},
    SI), as plain dicts; empty where the file has none."""
    spectral = getattr(noise, "spectral", None) or {}
    return {axis: (v.to_json() if hasattr(v, "to_json") else dict(v)) for axis, v in spectral.items() if v}


def spectral_cell(spectral: dict | None, kind: str, gravity: float) -> str | None:
    """The Welch PSD's white-noise level of an axis in the datasheet's unit (µg/√Hz, deg/s/√Hz), with its
    interval and whether it agrees with the ADEV N; None without one."""
    if not spectral:
        return None
    unit, factor = engineer_unit("N", kind, gravity)
    if spectral.get("N") is None:
        return f"— ({spectral.get('reason') or 'not computed'})"
    text = f"{number(spectral['N'] * factor)}"
    if spectral.get("lo") is not None and spectral.get("hi") is not None:
        text += f" [{number(spectral['lo'] * factor)}, {number(spectral['hi'] * factor)}]"
    text += f" {unit}"
    if spectral.get("agrees") is False:
        text += f"; disagrees with the ADEV N{': ' + spectral['reason'] if spectral.get('reason') else ''}"
    return text


def coefficient_rows(noise: Noise, sensor: dict | None = None) -> list[dict]:
    """Rows of the coefficient table: SI with interval, the study's units, engineers' units, and on
    the N rows the spectral cross-check where noise.json has one."""
    gravity = float((sensor or {}).get("gravity", STANDARD_GRAVITY))
    spectral = spectral_of(noise)
    rows = []
    for axis, terms in noise.axes.items():
        for term in TERMS:
            c = terms[term]
            study_unit, study_factor = (STUDY_UNITS if is_accel(axis) else GYRO_DISPLAY_UNITS)[term]
            rows.append(
                {
                    "axis": axis,
                    "term": term,
                    "value": c.value,
                    "lo": c.lo,
                    "hi": c.hi,
                    "unit": c.unit,
                    "identifiable": c.identifiable,
                    "study": c.value * study_factor,
                    "study_hi": c.hi * study_factor,
                    "study_unit": study_unit,
                    "engineer": term_cell(c, term, kind_of(axis), gravity)["text"],
                    "spectral": spectral_cell(spectral.get(axis), kind_of(axis), gravity) if term == "N" else None,
                }
            )
    return rows


def method_rows(noise: Noise) -> list[dict]:
    """The three methods side by side per axis and term (SI), plus the study's own numbers."""
    methods = noise.methods or {}
    rows = []
    for axis, terms in noise.axes.items():
        paper = methods.get("paper", {}).get(axis, {})
        for term in TERMS:
            rows.append(
                {
                    "axis": axis,
                    "term": term,
                    "ieee": f"{terms[term].value:.3g}" if terms[term].identifiable else f"< {terms[term].hi:.3g}",
                    "slopes": methods.get("slopes", {}).get(axis, {}).get(term),
                    "paper_si": signed_cell(paper.get("consistent_si", {}).get(term)),
                    "paper_study": signed_cell(paper.get("study_units", {}).get(term)),
                    "study_unit": STUDY_UNITS[term][0] if is_accel(axis) else "(SI)",
                }
            )
    return rows


def excluded_rows(noise: Noise) -> list[dict]:
    """Per axis, each tau range (s) the fit left out and the stored reason, for the page's list."""
    return [
        {"axis": axis, "tau_lo_s": e.tau_lo_s, "tau_hi_s": e.tau_hi_s, "reason": e.reason}
        for axis, q in (noise.fit_quality or {}).items()
        for e in q.excluded
    ]


def gap_times(t: np.ndarray, nominal_dt: float | None) -> list[float]:
    if not nominal_dt or t.size < 2:
        return []
    return t[1:][np.diff(t) > 1.5 * nominal_dt].tolist()


def figures(samples: pl.DataFrame, qc: QC, allan: pl.DataFrame, noise: Noise) -> dict[str, str]:
    out = {}
    trim = qc.trim
    offset = trim.segment.t_start_s if trim else 0.0
    if samples.height:
        cut = offset + trim.warmup_s if trim else None
        kept = (cut, trim.segment.t_stop_s) if trim else None
        nominal = 1.0 / qc.rate_hz if qc.rate_hz else None
        t = samples["t"].to_numpy()  # read once: a long record's time column is large
        cuts = [(c.t_start_s, c.t_stop_s) for c in trim.cuts] if trim else []
        out["timeseries"] = plots.data_uri(plots.timeseries(samples, t, cut, kept, gap_times(t, nominal), cuts))
    if trim:  # the plot reads the evidence as the JSON file holds it
        out["warmup"] = plots.data_uri(plots.warmup(trim.warmup_evidence.to_json(), trim.warmup_s, offset))
    # the plots read the fitted terms as plain {term: {value, lo, hi, ...}} per axis
    fitted = {axis: {t: c.to_json() for t, c in terms.items()} for axis, terms in noise.axes.items()}
    if allan.height:
        quality = {axis: q.to_json() for axis, q in (noise.fit_quality or {}).items()}
        out["adev"] = plots.data_uri(plots.adev_panels(allan, fitted, model_adev, term_adev, quality))
        if noise.axes:
            out["residuals"] = plots.data_uri(plots.residuals(allan, fitted, model_adev, quality))
    temperature = (trim.temperature if trim else None) or {}
    if temperature.get("block_means"):
        out["temperature"] = plots.data_uri(
            plots.bias_vs_temperature(temperature["block_means"], temperature["coefficients"])
        )
    return out


def reject_summary(rejects: pl.DataFrame) -> list[dict]:
    """Per reason, most frequent first: the count and the first line with its text."""
    summary = rejects.group_by("reason", maintain_order=True).agg(
        pl.len().alias("count"), pl.col("line").first(), pl.col("text").first()
    )
    return summary.sort("count", descending=True, maintain_order=True).to_dicts()


def render_session(
    settings: dict, samples: pl.DataFrame, rejects: pl.DataFrame, qc: QC, allan: pl.DataFrame, noise: Noise
) -> str:
    """The session page as an HTML string (its badge and reasons: the session's final status)."""
    from dataclasses import replace

    final = session_status(qc, noise)
    reasons = status_reasons(final, qc)
    qc = replace(qc, status=final.status, reasons=final.reasons)
    ingest = qc.ingest
    identity = {key: ingest.get(key) for key in ("dialect", "encoding", "clock", "duration_s", "n_samples")}
    identity["warmup_method"] = qc.trim.warmup_method if qc.trim else None
    identity["model"] = settings["sensor"].get("model", "")
    context = {
        "s": settings,
        "qc": qc,
        "ingest": identity,
        "noise": noise,
        "figures": figures(samples, qc, allan, noise),
        "coefficients": coefficient_rows(noise, settings["sensor"]),
        "has_spectral": bool(spectral_of(noise)),
        "methods": method_rows(noise),
        "excluded": excluded_rows(noise),
        "kalibr": [p for p in kalibr_parameters(noise) if p["value"] is not None],
        "rejects": reject_summary(rejects),
        "headline": axis_headlines(noise, settings["sensor"]),
        "reasons": reasons,
        "flagged_checks": [c for c in qc.checks if c.status != "pass"],
        "passed_checks": [c for c in qc.checks if c.status == "pass"],
        "n_rejects": rejects.height,
        "kept_s": (qc.n_samples / qc.rate_hz) if qc.rate_hz else None,
        "study": session_replay(settings, noise),
    }
    return environment().get_template("session.html.j2").render(**context)


def warm_up() -> None:
    """What the first report of a process pays once: the page templates and every part they include
    compiled (an include is compiled when first rendered, else in each child), the figures' fonts
    found and matplotlib's mathtext grammar built (:func:`allanflow.report.plots.warm_up`). For a process
    that forks a child per report (the worker): each child starts with them."""
    env = environment()
    for name in env.list_templates(extensions=["j2"]):  # the pages and the parts they include
        env.get_template(name)
    plots.warm_up()


def run(
    settings: dict, samples_path: str, rejects_path: str, qc_path: str, allan_path: str, noise_path: str, out: str
) -> None:
    """The report stage: every output of the session -> report.html."""
    from allanflow.files import ColumnTable, read_table

    samples = ColumnTable(samples_path)  # plotted one channel at a time
    allan, _ = read_table(allan_path)
    rejects = pl.read_csv(rejects_path, schema={"line": pl.Int64, "reason": pl.Utf8, "text": pl.Utf8})
    html = render_session(settings, samples, rejects, QC.read(qc_path), allan, Noise.read(noise_path))
    Path(out).write_text(html, encoding="utf-8")
