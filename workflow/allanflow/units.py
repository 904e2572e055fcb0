"""Unit conversions at the edges: everything inside the package is SI (m/s^2, rad/s, s)."""

from __future__ import annotations

import math

STANDARD_GRAVITY = 9.80665  # m/s^2, the "g" of datasheets unless the config gives local gravity

ACCEL_UNITS = ("m/s^2", "g", "mg")
GYRO_UNITS = ("rad/s", "deg/s")

# MPU6050 full-scale settings -> sensitivity (datasheet, register ACCEL_CONFIG / GYRO_CONFIG)
MPU6050_ACCEL_LSB_PER_G = {2: 16384.0, 4: 8192.0, 8: 4096.0, 16: 2048.0}
MPU6050_GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}


def accel_to_si(unit: str, gravity: float = STANDARD_GRAVITY) -> float:
    """Factor that turns an acceleration in ``unit`` into m/s^2."""
    factors = {"m/s^2": 1.0, "g": gravity, "mg": gravity * 1e-3}
    if unit not in factors:
        raise ValueError(f"accel_unit: unknown {unit!r}, expected one of {', '.join(ACCEL_UNITS)}")
    return factors[unit]


def gyro_to_si(unit: str) -> float:
    """Factor that turns an angular rate in ``unit`` into rad/s."""
    factors = {"rad/s": 1.0, "deg/s": math.pi / 180.0}
    if unit not in factors:
        raise ValueError(f"gyro_unit: unknown {unit!r}, expected one of {', '.join(GYRO_UNITS)}")
    return factors[unit]


def mpu6050_temperature_c(raw: float) -> float:
    """MPU6050 die temperature in degC from the TEMP_OUT register (datasheet: raw/340 + 36.53)."""
    return raw / 340.0 + 36.53


RAD_TO_DEG = 180.0 / math.pi

# Display units beside SI: (label, factor from SI) per term. "study" = the units of the study's Table 2.
STUDY_UNITS = {
    "Q": ("m/s", 1.0),
    "N": ("m/s/√h", 60.0),
    "B": ("m/s²", 1.0),
    "K": ("m/s/h^1.5", 3600.0**1.5),
    "R": ("m/s/h²", 3600.0**2),
}
GYRO_DISPLAY_UNITS = {
    "Q": ("deg", RAD_TO_DEG),
    "N": ("deg/√h", RAD_TO_DEG * 60.0),
    "B": ("deg/h", RAD_TO_DEG * 3600.0),
    "K": ("deg/h/√h", RAD_TO_DEG * 3600.0 * 60.0),
    "R": ("deg/h²", RAD_TO_DEG * 3600.0**2),
}
