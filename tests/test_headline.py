"""Headline: how a term reads on the pages and the summary screen; a flagged number is never bare."""

from __future__ import annotations

import math

import pytest
from allanflow.headline import axis_headlines, engineer_unit, signed_cell, term_cell

G = 9.80665


def test_resolved_term_reads_with_its_interval_in_micro_g():
    cell = term_cell({"value": 400e-6 * G, "lo": 390e-6 * G, "hi": 410e-6 * G, "identifiable": True}, "N", "accel")
    assert cell["text"] == "400 [390, 410] µg/√Hz" and not cell["bound"]


def test_unresolved_gyro_bias_is_a_bound_in_deg_per_hour_never_zero():
    rad_s = 10.0 / 3600.0 * math.pi / 180.0  # 10 deg/h
    cell = term_cell({"value": 0.0, "lo": 0.0, "hi": rad_s, "identifiable": False}, "B", "gyro")
    assert cell["text"] == "< 10 deg/h" and cell["bound"]


def test_flag_and_negative_values_are_named():
    cell = term_cell({"value": 1e-3, "lo": 9e-4, "hi": 1.1e-3, "identifiable": True, "flag": "outside the model"},
                     "N", "accel")  # fmt: skip
    assert cell["text"].endswith("(outside the model)")
    assert signed_cell(-2.5e-5) == "negative (-2.5e-05): outside the model" and signed_cell(2.5e-5) == "2.5e-05"


def test_datasheet_value_sits_beside_the_fit_in_the_same_unit():
    noise = {"axes": {"ax": {t: {"value": 4e-3, "lo": 3e-3, "hi": 5e-3, "identifiable": True} for t in "NBK"},
                      "gz": {t: {"value": 1e-4, "lo": 9e-5, "hi": 2e-4, "identifiable": True} for t in "NBK"}}}  # fmt: skip
    rows = axis_headlines(noise, {"datasheet": {"accel": {"N": 400}, "gyro": {"N": 0.005}}})
    assert [c["datasheet_text"] for c in rows[0]["cells"]] == ["400 µg/√Hz", None, None]
    assert rows[1]["cells"][0]["datasheet_text"] == "0.005 deg/s/√Hz"
    assert rows[1]["cells"][0]["name"] == "noise density (angle random walk)"


@pytest.mark.parametrize(("term", "kind", "unit", "factor"), [
    ("K", "gyro", "deg/h/√h", 180 / math.pi * 3600**1.5), ("B", "accel", "µg", 1e6 / G)])  # fmt: skip
def test_engineer_units(term, kind, unit, factor):
    assert engineer_unit(term, kind) == (unit, pytest.approx(factor))
