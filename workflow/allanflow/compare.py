"""Compare: all sessions side by side, grouped by sensor (noise_table.csv and comparison report.html).

Per sensor, axis and term the pooled value is the median over the sensor's sessions that identified
the term, with the interval spanning their intervals. One sensor is called better than another on a
term only where those intervals do not overlap; otherwise the page says the data do not separate them.
"""

from __future__ import annotations

import statistics
from itertools import combinations
from pathlib import Path

import polars as pl

from allanflow import AXES, plots, replay
from allanflow.report import data_uri, environment
from allanflow.simulate import TERMS
from allanflow.status import session_status

NOISE_TABLE_SCHEMA = {
    "session": pl.Utf8, "sensor": pl.Utf8, "axis": pl.Utf8, "term": pl.Utf8, "value": pl.Float64,
    "lo": pl.Float64, "hi": pl.Float64, "unit": pl.Utf8, "identifiable": pl.Boolean,
}  # fmt: skip


def noise_table(noises: list[dict]) -> pl.DataFrame:
    rows = [
        {
            "session": n["session"],
            "sensor": n["sensor"],
            "axis": axis,
            "term": term,
            **{k: c[k] for k in ("value", "lo", "hi", "unit", "identifiable")},
        }
        for n in noises
        for axis, terms in n.get("axes", {}).items()
        for term, c in terms.items()
    ]
    return pl.DataFrame(rows, schema=NOISE_TABLE_SCHEMA)


def pooled(table: pl.DataFrame) -> dict[tuple[str, str, str], dict]:
    """(sensor, axis, term) -> pooled value, interval, sessions, spread across sessions."""
    out = {}
    for (sensor, axis, term), part in table.group_by(["sensor", "axis", "term"], maintain_order=True):
        ident = part.filter(pl.col("identifiable"))
        use = ident if ident.height else part
        values = use["value"].to_list()
        median = statistics.median(values)
        known = ident["value"].to_list()  # repeatability only from sessions that identified the term
        centre = statistics.median(known) if known else 0.0
        spread = (max(known) - min(known)) / centre if len(known) > 1 and centre > 0 else None
        out[(sensor, axis, term)] = {
            "value": median,
            "lo": float(use["lo"].min()) if ident.height else 0.0,
            "hi": float(use["hi"].max()),
            "identifiable": bool(ident.height),
            "n_sessions": part.height,
            "n_identified": ident.height,
            "spread": spread,
            "unit": part["unit"][0],
        }
    return out


def verdicts(pool: dict) -> list[dict]:
    """Which sensor is lower per axis and term, by what factor, and whether the intervals separate."""
    sensors = sorted({k[0] for k in pool})
    out = []
    for axis in AXES:
        for term in TERMS:
            for a, b in combinations(sensors, 2):
                pa, pb = pool.get((a, axis, term)), pool.get((b, axis, term))
                if not pa or not pb:
                    continue
                low, high = (a, b) if pa["value"] <= pb["value"] else (b, a)
                pl_, ph = pool[(low, axis, term)], pool[(high, axis, term)]
                # the higher one must be resolved; the lower one may be only an upper bound below it
                separated = ph["identifiable"] and pl_["hi"] < ph["lo"]
                factor = ph["value"] / pl_["value"] if pl_["value"] > 0 else None
                out.append({"axis": axis, "term": term, "lower": low, "higher": high, "factor": factor,
                            "separated": bool(separated), "unit": pl_["unit"], "low": pl_, "high": ph})  # fmt: skip
    return out


def render(sessions: list[dict], table: pl.DataFrame, curves: dict, study: dict | None = None) -> str:
    pool = pooled(table)
    sensors = sorted({s["sensor"] for s in sessions})
    grid = [
        {"sensor": sensor, "axis": axis, "cells": [pool.get((sensor, axis, term)) for term in TERMS]}
        for sensor in sensors
        for axis in AXES
        if any((sensor, axis, term) in pool for term in TERMS)
    ]
    context = {
        "sessions": sorted(sessions, key=lambda s: (s["sensor"], s["session"])),
        "sensors": sensors,
        "terms": TERMS,
        "grid": grid,
        "verdicts": verdicts(pool),
        "overlay": data_uri(plots.overlay(curves, sensors)) if curves else None,
        "problems": [s for s in sessions if s["status"] != "pass"],
        "study": study,  # the replay of the study's Table 2 (allanflow.replay), None without study sensors
    }
    return environment().get_template("comparison.html.j2").render(**context)


def run_from_inputs(inputs_path: str, html_out: str, csv_out: str) -> None:
    """The compare stage over the sessions listed in ``inputs_path`` (written by the workflow: per
    session its id, label and the paths of its qc.json, noise.json and allan.parquet)."""
    from allanflow.io import read_json

    run(read_json(inputs_path)["sessions"], html_out, csv_out)


def run(entries: list[dict], html_out: str, csv_out: str) -> None:
    """The compare stage: every session's qc.json, noise.json, allan.parquet -> the comparison files.

    Each session's status is its final one (:func:`allanflow.status.session_status`): a failure in allan
    or fit shows with its stage and reason. Reads exactly the files ``entries`` name.
    """
    from allanflow.io import read_json, read_table

    sessions, noises = [], []
    curves: dict[str, list] = {}
    for entry in entries:
        sid = entry["session"]
        qc = read_json(entry["qc"])
        noise = read_json(entry["noise"])
        allan, _ = read_table(entry["allan"])
        noises.append(noise)
        final = session_status(qc, noise)
        reasons = final["reasons"] or [f"{c['name']}: {c['detail']}" for c in qc["checks"] if c["status"] == "warn"]
        sensor = entry.get("sensor", {})
        sessions.append({"session": sid, "sensor": qc["sensor"], "status": final["status"], "stage": final["stage"],
                         "reasons": reasons, "label": entry.get("label", ""), "link": f"../{sid}/report.html",
                         "warmup_s": qc.get("warmup_s"), "n_samples": qc.get("n_samples"),
                         "study": replay.study_sensor({"sensor": sensor}),
                         "gravity_error": gravity_error(qc, sensor)})  # fmt: skip
        for axis in allan["axis"].unique(maintain_order=True).to_list():
            part = allan.filter(pl.col("axis") == axis).sort("tau_s")
            curves.setdefault(axis, []).append((qc["sensor"], sid, part["tau_s"].to_numpy(), part["adev"].to_numpy()))
    table = noise_table(noises)
    Path(csv_out).parent.mkdir(parents=True, exist_ok=True)
    table.write_csv(csv_out, float_precision=6, float_scientific=True)
    ordered = {a: curves[a] for a in AXES if a in curves}
    study = replay.comparison_section(sessions, noises, ordered, pooled)
    Path(html_out).write_text(render(sessions, table, ordered, study), encoding="utf-8")


def gravity_error(qc: dict, sensor: dict) -> float | None:
    """| |mean acceleration| - g | (m/s^2) from the session's gravity check, None without one."""
    from allanflow.units import STANDARD_GRAVITY

    g = float(sensor.get("gravity", STANDARD_GRAVITY))
    for c in qc.get("checks", []):
        if c["name"] == "gravity" and c.get("value") is not None:
            return abs(float(c["value"]) - g)
    return None
