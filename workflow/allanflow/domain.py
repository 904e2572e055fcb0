"""The vocabulary every stage shares: the noise terms, the axes, which axis is an accelerometer's and
which a gyro's, and the status words.

Plain tuples and functions, no dependency: the simulator, the fit, the reports and the comparison all
import it without importing each other.
"""

from __future__ import annotations

from typing import Literal

TERMS = ("Q", "N", "B", "K", "R")  # quantization, white noise, bias instability, random walk, rate ramp
ACCEL_AXES = ("ax", "ay", "az")
GYRO_AXES = ("gx", "gy", "gz")
AXES = ACCEL_AXES + GYRO_AXES
KINDS = ("accel", "gyro")
Kind = Literal["accel", "gyro"]
KIND_AXES: dict[str, tuple[str, ...]] = {"accel": ACCEL_AXES, "gyro": GYRO_AXES}
_KIND_OF = {axis: kind for kind, axes in KIND_AXES.items() for axis in axes}

# One status vocabulary for every stage's outputs and every check: pass (nothing to say), warn (usable,
# read the reasons), fail (nothing is fitted from it; the reason says why and in which stage).
STATUSES = ("pass", "warn", "fail")
Status = Literal["pass", "warn", "fail"]
STATUS_RANK = {status: rank for rank, status in enumerate(STATUSES)}


def kind_of(axis: str) -> Kind:
    """``"accel"`` or ``"gyro"``: which sensor an axis (ax ... gz) belongs to."""
    try:
        return _KIND_OF[axis]  # type: ignore[return-value]
    except KeyError:
        raise ValueError(f"axis: unknown {axis!r}, expected one of {', '.join(AXES)}") from None


def is_accel(axis: str) -> bool:
    """Whether ``axis`` is an accelerometer axis (m/s^2), not a gyro axis (rad/s)."""
    return kind_of(axis) == "accel"


def worst(statuses) -> Status:
    """The worst of some status words (``pass`` for none)."""
    return max(statuses, key=STATUS_RANK.__getitem__, default="pass")
