"""A project of one's own: ``allanflow init DIR`` and the workflow an installed package runs.

A project is a folder with ``config.yaml`` (the sensors and sessions), ``raw/`` (the logs), a
``Snakefile`` and the workflow profile ``profiles/default``; ``snakemake --cores 2`` run there writes
``results/``. The project's Snakefile holds no rule: it includes the installed package's own root
Snakefile (:func:`packaged_snakefile`) by its absolute path, found when the run starts, so the project
always runs the rules of the allanflow it is run with, and an upgrade of the package upgrades them.

Snakemake's ``include:`` rather than ``module``: an included Snakefile is read as if written in place,
so the workflow's ``onstart``/``onsuccess`` handlers (the worker, the end-of-run summary), its
``localrules`` and its ``configfile: "config.yaml"`` (read from the working folder) act exactly as in
this repository, while the rules' relative paths (``conda:`` environment, report captions) resolve
beside the file that names them, in the package.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from allanflow.errors import ConfigError

PACKAGE = Path(__file__).resolve().parents[1]  # allanflow/
# the workflow beside the package: its copy in a wheel (pyproject's allanflow.pipeline), or the checkout
# an editable install points into (the package in workflow/allanflow, the root Snakefile two levels up)
WORKFLOW_ROOTS = (PACKAGE / "pipeline", PACKAGE.parents[1])
PROFILES = {"default": "profiles/default/config.yaml", "slurm": "workflow/profiles/slurm/config.yaml"}

SNAKEFILE = """\
# An allanflow project: config.yaml (sensors and sessions), raw/ (the logs), results/ (what a run writes).
# `snakemake --cores 2` here runs the workflow of the installed allanflow package with the profile
# profiles/default; `snakemake --workflow-profile profiles/slurm` runs it on a SLURM cluster.
from allanflow.runtime.project import packaged_snakefile


include: packaged_snakefile()


# the run's target: the workflow's own (Snakemake keeps an included file's default_target from applying)
rule project:
    default_target: True
    input:
        rules.all.input,
"""

CONFIG = """\
# allanflow project: the sensors, the sessions recorded with them, and the analysis settings.
# Every key, its unit and its default: allanflow/runtime/config.schema.yaml in the installed package.
#
# Add a session for a log in raw/ with `allanflow add raw/FILE --sensor ID ...` (see `allanflow add
# --help`; the sensor is added too when it is new), or uncomment an example below and edit it.
# Then run `snakemake --cores 2` in this folder: results/comparison/report.html compares the sessions.

sensors:
  # An MPU6050 printed over a serial port (raw int16 counts; `allanflow record` captures such a log):
  # mpu6050:
  #   format: mpu6050-serial
  #   model: InvenSense MPU6050 on an Arduino
  #   accel_range_g: 2            # the full scale set on the chip: 2, 4, 8 or 16 g
  #   gyro_range_dps: 250         # 250, 500, 1000 or 2000 deg/s
  #
  # A Beetech A302EX log exported by BeeData:
  # a302ex:
  #   format: beedata
  #   model: Beetech A302EX
  #
  # A CSV of a common app or sketch, read by a preset (phyphox, sensor-logger or arduino):
  # phone:
  #   format: csv
  #   preset: phyphox
  #   model: phone, phyphox export
  #
  # Any other CSV: name its columns (t, ax, ay, az, gx, gy, gz, temp; ax at least) and their units:
  # logger:
  #   format: csv
  #   columns: {t: time_ms, ax: AcX, ay: AcY, az: AcZ, gx: GyX, gy: GyY, gz: GyZ}
  #   time_unit_s: 0.001          # seconds per unit of the t column (without t: give rate_hz)
  #   accel_unit: g               # m/s^2 (default), g or mg
  #   gyro_unit: deg/s            # rad/s (default) or deg/s
  #
  # A ROS 1 bag or a ROS 2 bag folder with sensor_msgs/msg/Imu messages:
  # robot:
  #   format: rosbag
  #   topic: /imu/data            # default: the bag's only IMU topic

sessions:
  # One recording each: the sensor it was made with and its log, relative to this folder.
  # bench_1:
  #   sensor: mpu6050
  #   raw: raw/bench_1.log.gz
  #   warmup: auto                # seconds cut from the start, or auto: found by the data
  #   label: "unit 1 on the bench, 3 h"

# fail_run_on: fail               # the run fails when a session failed (fail), failed or warned (warn), never
# allan:
#   taus: 10                      # averaging times per decade
"""


# what a run writes and can write again: kept out of a project's git repository
GITIGNORE = "# what a run writes (results/) and Snakemake's own state: made again by snakemake --cores 2\nresults/\n.snakemake/\n"


def workflow_root() -> Path:
    """The folder of the workflow this package runs (its root Snakefile, ``workflow/rules``, the
    profiles): the copy shipped in the package, or the checkout of an editable install."""
    for root in WORKFLOW_ROOTS:
        if (root / "Snakefile").is_file() and (root / "workflow" / "rules" / "common.smk").is_file():
            return root
    raise ConfigError(f"allanflow: the workflow is missing beside the package {PACKAGE}: reinstall allanflow")


def packaged_snakefile() -> str:
    """The absolute path of the installed workflow's root Snakefile (what a project's Snakefile includes)."""
    return str(workflow_root() / "Snakefile")


def project_files(folder: Path) -> dict[Path, str | Path]:
    """What ``init`` writes: path -> its text, or the packaged file it copies."""
    root = workflow_root()
    files: dict[Path, str | Path] = {
        folder / "config.yaml": CONFIG,
        folder / "Snakefile": SNAKEFILE,
        folder / ".gitignore": GITIGNORE,
    }
    for name, source in PROFILES.items():
        files[folder / "profiles" / name / "config.yaml"] = root / source
    return files


def init_project(folder: str | Path) -> list[Path]:
    """Make ``folder`` (created when missing) an allanflow project: a commented ``config.yaml`` whose
    example sensors of each format are commented out, an empty ``raw/``, a ``Snakefile`` running the
    installed package's workflow, and the profiles ``profiles/default`` (local) and ``profiles/slurm``.

    Parameters
    ----------
    folder
        The project's folder; it may exist, but none of the files may (nothing is overwritten).

    Returns
    -------
    list of Path
        The files and folders written, in order.

    Raises
    ------
    ConfigError
        When one of the files exists already, or ``folder`` is not a folder; nothing is written then.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"init: {folder} is not a folder")
    files = project_files(folder)
    existing = [str(path) for path in files if path.exists()]
    if existing:
        raise ConfigError(f"init: {existing[0]} exists already (init never overwrites; choose a new folder)")
    (folder / "raw").mkdir(parents=True, exist_ok=True)
    written = [folder / "raw"]
    for path, content in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, Path):
            shutil.copyfile(content, path)
        else:
            path.write_text(content, encoding="utf-8")
        written.append(path)
    return written
