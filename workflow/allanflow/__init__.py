"""allanflow: noise characterisation of MEMS accelerometers and gyros from static recordings.

Subpackages in the pipeline's order: ingest -> qc (checks, trim) -> stats (allan, fit, spectrum) -> report
and export, and the comparison across sessions; runtime holds the config, ``allanflow init`` and ``add``,
and the worker. Inside the package everything is SI: m/s^2, rad/s, s, degC.
"""

__version__ = "0.2.0.dev0"  # pyproject.toml has the same


def __getattr__(name: str):
    # the axis names, from the vocabulary module when first asked for: importing the package itself
    # loads nothing, so the console script (allanflow.cli) asks a run's worker before any heavy import
    if name in ("ACCEL_AXES", "AXES", "GYRO_AXES"):
        from allanflow import domain

        return getattr(domain, name)
    raise AttributeError(f"module 'allanflow' has no attribute {name!r}")
