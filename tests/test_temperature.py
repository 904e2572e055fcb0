"""The temperature check (allanflow.qc.temperature): its verdict and which limit its detail names."""

from __future__ import annotations

import pytest
from allanflow.qc.temperature import temperature_check

QC = {"temp_span_warn_c": 2.0, "temp_span_fail_c": 40.0, "temp_ramp_warn_c_per_h": 1.0}


def verdict(span_c: float, ramp_c_per_h: float) -> tuple[str, str]:
    info = {"span_c": span_c, "ramp_c_per_h": ramp_c_per_h, "min_c": 20.0, "max_c": 20.0 + span_c}
    _, status, _, detail = temperature_check(info, QC, lambda *entry: entry)
    return status, detail


@pytest.mark.parametrize(
    ("span_c", "ramp_c_per_h", "status", "named"),
    [
        (0.5, 0.5, "pass", None),
        (0.45, 1.65, "warn", "the ramp past its limit"),
        (3.0, 0.5, "warn", "the span past its limit"),
        (45.0, 1.65, "fail", "the span and the ramp past their limit"),
    ],
)
def test_the_check_says_which_limit_its_record_passed(span_c, ramp_c_per_h, status, named):
    got, detail = verdict(span_c, ramp_c_per_h)
    assert got == status
    assert (named in detail) if named else ("past" not in detail)
