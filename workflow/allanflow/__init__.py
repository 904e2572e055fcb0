"""allanflow: noise characterisation of MEMS accelerometers and gyros from static recordings.

Stages (one module each): ingest -> checks -> trim -> allan -> fit -> report, and compare across
sessions. Inside the package everything is SI: m/s^2, rad/s, s, degC.
"""

__version__ = "0.1.0"

from allanflow.domain import ACCEL_AXES, AXES, GYRO_AXES  # noqa: F401 - as the ingest modules import them
