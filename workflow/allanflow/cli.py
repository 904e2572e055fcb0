"""Command line: ``allanflow <stage>``, one subcommand per pipeline stage, plus ``simulate`` and ``validate``.

Bad data is quiet, faults are loud: a problem with the input (:class:`allanflow.errors.InputError`) is
written into the stage's outputs as a failed session saying why, and the other sessions go on; any other
exception (a full disk, MemoryError, PermissionError, a bug) fails the job with its traceback in the
log and leaves no partial file, so that a rerun recomputes it.
"""

from __future__ import annotations

# the standard library's heavier modules (logging, json, traceback) are imported where they are used:
# a served job's process (see main) imports only what asking the run's worker takes
import argparse
import os
import sys

from allanflow import __version__


def info(message: str, *args) -> None:
    """One line of the stage's log: ``INFO allanflow: <message>`` (``args`` as :mod:`logging` takes them)."""
    import logging

    logging.getLogger("allanflow").info(message, *args)


def cmd_ingest(a) -> None:
    import warnings

    from allanflow.ingest import raw_logs

    with warnings.catch_warnings():  # entered and left with no other thread running
        # polars' note on a piece with an unbalanced quote: ingest counts its rows and judges its lines
        warnings.filterwarnings("ignore", message="CSV malformed", category=UserWarning)
        meta = raw_logs.run(a.raw, a.settings, a.samples, a.rejects)
    info("ingest %s: %s, %s samples, %s rejects", a.raw, meta["status"], meta.get("n_samples"), meta.get("n_rejects"))


def cmd_checks(a) -> None:
    from allanflow.qc import checks

    result = checks.run(a.samples, a.settings, a.out)
    info("checks: %s", result.status)


def cmd_trim(a) -> None:
    from allanflow.qc import trim

    qc = trim.run(a.samples, a.checks, a.settings, a.trimmed, a.qc)
    info("trim: %s, warm-up %s s, %s samples kept", qc.status, qc.warmup_s, qc.n_samples)


def cmd_allan(a) -> None:
    from allanflow.stats import allan

    meta = allan.run(a.trimmed, a.qc, a.settings, a.out, threads=a.threads, kinds_out=a.kinds_out)
    info("allan: %s", meta.status)


def cmd_fit(a) -> None:
    from allanflow.stats import fit

    noise = fit.run(a.allan, a.qc, a.settings, a.noise, trimmed_path=a.trimmed, theo1_path=a.theo1 or None)
    info("fit: %s", noise.status)


def cmd_export(a) -> None:
    from allanflow.export import estimators

    for path in estimators.run(a.noise, a.qc, a.settings, a.out_dir):
        info("export: %s", path)


def cmd_summary(a) -> int:
    from allanflow.report import summary
    from allanflow.runtime import config

    cfg = config.resolved(config.load(a.config))
    sessions = sorted(cfg["sessions"])
    sensors = {s: cfg["sensors"][cfg["sessions"][s]["sensor"]] for s in sessions}
    return summary.run(a.results, sessions, a.fail_run_on or cfg["fail_run_on"], a.out, sensors)


def cmd_report(a) -> None:
    from allanflow.report import session_page

    session_page.run(a.settings, a.samples, a.rejects, a.qc, a.allan, a.noise, a.out)


def cmd_compare(a) -> None:
    from allanflow.report import comparison

    comparison.run_from_inputs(a.inputs, a.html, a.csv)


def cmd_worker(a) -> None:
    import functools

    from allanflow.runtime import worker

    worker.serve(a.socket, functools.partial(main, forward=False), a.log)


def cmd_simulate(a) -> None:
    from allanflow.stats.simulate import simulate_session
    from allanflow.study import recordings

    if a.demo:
        for path in recordings.write_demo(a.demo):
            print(path)
        return
    profiles = recordings.ALL_PROFILES
    if a.profile not in profiles:
        raise SystemExit(f"allanflow simulate: --profile: unknown {a.profile!r} (known: {', '.join(profiles)})")
    session = simulate_session(profiles[a.profile], a.duration_s, a.rate_hz, a.seed)
    writers = {
        "mpu6050-serial": recordings.write_mpu6050_log,
        "beedata": recordings.write_beedata,
        "csv": recordings.write_csv,
    }
    if a.format == "mpu6050-serial" and "mpu6050" not in a.profile:
        raise SystemExit(f"allanflow simulate: --format mpu6050-serial needs an MPU6050 profile, not {a.profile}")
    print(writers[a.format](a.out, session))


def cmd_validate(a) -> None:
    from allanflow.runtime import config

    cfg = config.load(a.config)
    print(f"{a.config}: {len(cfg['sensors'])} sensors, {len(cfg['sessions'])} sessions: ok")


def cmd_record(a) -> None:
    from allanflow.ingest import serial_capture
    from allanflow.runtime import config_edit

    def add(path) -> None:
        config_edit.add_session(
            a.config,
            path,
            a.sensor,
            a.session,
            a.warmup,
            a.label,
            config_edit.new_sensor(a),
            config_edit.session_options(a),
            check_log=False,  # its lines are still to come
        )

    if a.session and not a.sensor:
        from allanflow.errors import ConfigError

        raise ConfigError("record: --session needs --sensor (the session's sensor id in config.yaml)")
    serial_capture.record(a.port, a.baud, a.out, a.duration, on_start=add if a.sensor else None)


def cmd_add(a) -> None:
    from allanflow.runtime import config_edit

    session = config_edit.add_session(
        a.config,
        a.raw,
        a.sensor,
        a.session,
        a.warmup,
        a.label,
        config_edit.new_sensor(a),
        config_edit.session_options(a),
    )
    print(f"{a.config}: added session {session} ({a.raw}, sensor {a.sensor})")


def cmd_init(a) -> None:
    from allanflow.runtime import project

    project.init_project(a.folder)
    print(f"{a.folder}: a new allanflow project (config.yaml, raw/, Snakefile, profiles/default). Next, in {a.folder}:")
    print("  copy your logs into raw/, then for each: allanflow add raw/FILE --sensor ID --format FORMAT ...")
    print("  snakemake --cores 2        (results/comparison/report.html compares the sessions)")


# the schema's choices of a sensor's keys (tests/test_cli.py holds them equal), here so that building the
# parser, which every stage command does, imports no schema
SENSOR_CHOICES = {
    "format": ["mpu6050-serial", "beedata", "csv", "rosbag"],
    "preset": ["phyphox", "sensor-logger", "arduino"],
    "time_unit": ["ms", "us", "s"],
    "accel_unit": ["raw", "m/s^2", "g", "mg"],
    "gyro_unit": ["raw", "rad/s", "deg/s"],
    "time_source": ["header", "receive"],
    "dialect": ["auto", "csv-header", "i2cdevlib", "numbers"],
    "accel_range_g": [2, 4, 8, 16],
    "gyro_range_dps": [250, 500, 1000, 2000],
    "decimal": [".", ","],
}


def session_arguments(s: argparse.ArgumentParser, required: bool) -> None:
    """The options of a new session, and of its sensor when the config has none of that name (for a
    sensor it has, the options given must agree with it)."""

    def choices(key: str) -> list:
        return SENSOR_CHOICES[key]

    group = s.add_argument_group("the session")
    group.add_argument("--sensor", required=required, help="sensor id in config.yaml (a new one needs --format)")
    group.add_argument("--session", help="session id (default: the file's name without .log, .gz, .csv ...)")
    group.add_argument("--warmup", help="seconds cut from the start, or auto (default auto: found by the data)")
    group.add_argument("--label", help="free text for the reports")
    group.add_argument("--rostopic", help="IMU topic written into the Kalibr, OpenVINS and VINS files (default /imu0)")
    group.add_argument("--min-kept-s", type=float, help="least recording kept after the warm-up, s (default 600)")
    group.add_argument("--config", default="config.yaml", help="the config file to edit (default config.yaml)")
    group = s.add_argument_group("a new sensor (see allanflow/runtime/config.schema.yaml)")
    group.add_argument("--format", choices=choices("format"), help="the log's format")
    group.add_argument("--model", help="free text describing the sensor, shown in reports")
    group.add_argument(
        "--preset",
        choices=choices("preset"),
        help="csv: the columns, units and clock of a common export (implies --format csv)",
    )
    group.add_argument(
        "--columns",
        metavar="Q=NAME,...",
        help="csv: the header's column of each quantity, e.g. 't=time_ms,ax=AcX,ay=AcY,az=AcZ,gx=GyX'; "
        "quantities t, ax, ay, az, gx, gy, gz, temp (ax at least)",
    )
    group.add_argument(
        "--time-unit-s", type=float, metavar="S", help="csv: seconds per unit of the t column (default 1)"
    )
    group.add_argument(
        "--time-unit",
        choices=choices("time_unit"),
        help="mpu6050-serial numbers dialect, csv preset arduino: unit of the leading time stamp",
    )
    group.add_argument(
        "--accel-unit",
        choices=choices("accel_unit"),
        help="unit of the acceleration values (default m/s^2; mpu6050-serial: raw counts)",
    )
    group.add_argument(
        "--gyro-unit",
        choices=choices("gyro_unit"),
        help="unit of the rate values (default rad/s; mpu6050-serial: raw counts)",
    )
    group.add_argument(
        "--rate-hz", type=float, help="nominal sampling rate, Hz (required for a log without time stamps)"
    )
    group.add_argument("--topic", help="rosbag: the sensor_msgs/msg/Imu topic (default: the bag's only one)")
    group.add_argument(
        "--time-source",
        choices=choices("time_source"),
        help="rosbag: sample time from header.stamp (default) or the bag's receive time",
    )
    group.add_argument("--dialect", choices=choices("dialect"), help="mpu6050-serial: the line layout (default auto)")
    group.add_argument(
        "--accel-range-g",
        type=int,
        choices=choices("accel_range_g"),
        help="mpu6050-serial: the accelerometer's full scale, g (sets LSB per g of raw counts)",
    )
    group.add_argument(
        "--gyro-range-dps",
        type=int,
        choices=choices("gyro_range_dps"),
        help="mpu6050-serial: the gyro's full scale, deg/s",
    )
    group.add_argument(
        "--decimal",
        choices=choices("decimal"),
        metavar="MARK",
        help="csv: the decimal mark, . or , (default: found in the file)",
    )
    group.add_argument("--gravity", type=float, help="local gravity, m/s^2 (default 9.80665)")
    group.add_argument(
        "--datasheet",
        action="append",
        metavar="KIND.TERM=VALUE",
        help="a datasheet value shown beside the fit, in engineers' units (accel: N in ug/sqrt(Hz), "
        "B in ug; gyro: N in deg/s/sqrt(Hz), B in deg/h; the rest in the docs' Units page), "
        "e.g. --datasheet accel.N=400 --datasheet gyro.N=0.005; repeat for each value",
    )


def write_failed_outputs(args, reason: str) -> bool:
    """After an :class:`InputError` in a per-session stage, write that stage's outputs as a failed
    session saying why, so the other sessions and the comparison still complete: each through its
    contract's failed form (:mod:`allanflow.contracts`). Returns False for the commands that have no
    such outputs (report, compare, simulate, validate)."""
    from allanflow import contracts
    from allanflow.files import write_table
    from allanflow.ingest.raw_logs import empty_samples, rejects_frame

    stage = args.command
    if stage in ("ingest", "checks", "trim", "allan", "fit"):
        session, sensor = args.settings["session"], args.settings["sensor_id"]
    if stage == "ingest":
        write_table(
            args.samples, empty_samples(), contracts.IngestFailure.failed(session, args.raw, reason).validated_json()
        )
        rejects_frame([]).write_csv(args.rejects)
    elif stage == "checks":
        contracts.Checks.failed(reason).write(args.out)
    elif stage == "trim":
        meta = contracts.TrimmedMeta.failed(reason).validated_json()
        write_table(args.trimmed, empty_samples().with_columns(filled=False), meta)
        contracts.QC.failed(session, sensor, reason, stage).write(args.qc)
    elif stage == "allan":
        from allanflow.stats.allan import write_failed

        write_failed(contracts.AllanMeta.failed(session, reason), args.out, args.kinds_out)
    elif stage == "fit":
        from allanflow.stats.fit import write_failed

        write_failed(args.settings, reason, args.noise, stage="fit")
    else:
        return False
    return True


OUTPUT_ARGS = ("samples", "rejects", "out", "trimmed", "qc", "noise", "kalibr", "html", "csv", "kinds_out")


def remove_partials(args) -> None:
    """Delete the ``.partial`` files of a failed command's outputs (Snakemake removes the outputs)."""
    from pathlib import Path

    if args.command in ("simulate", "validate", "worker", "init", "add"):
        return
    for name in OUTPUT_ARGS:
        value = getattr(args, name, None)
        for path in value if isinstance(value, list) else [value]:
            if path:
                Path(path).with_name(Path(path).name + ".partial").unlink(missing_ok=True)


def fault_summary(err: Exception, stage: str) -> str:
    """The last line after a fault's traceback: what failed, and that the input is not to blame."""
    import traceback

    if isinstance(err, ImportError) and "failed to map segment" in "".join(traceback.format_exception(err)):
        return f"out of memory loading a library (the loader's mmap failed); {memory_budget(stage)}"
    return "failed (traceback above); not a problem of the input"


# what a library's panic says when the machine refused it a resource, and what to do then
RESOURCE_PANICS = {
    "too many open files": "the job's open files reached its limit: raise it (ulimit -n)",
    "spawn": "the machine refused the job a thread: raise its limits (ulimit -u, -v) or run fewer jobs side by side",
    "resource temporarily unavailable": "the machine refused the job a thread or memory: raise its limits "
    "(ulimit -u, -v) or run fewer jobs side by side",
}


def is_library_panic(err: BaseException) -> bool:
    """Whether ``err`` is a Rust library's panic (pyo3's PanicException, as polars raises it), which is a
    BaseException, so that ``except Exception`` lets it through."""
    return type(err).__name__ == "PanicException"


def panic_summary(err: BaseException, stage: str) -> str:
    """One line for a library's panic: the limit the machine held the job to, when it was refused a
    resource, else a fault with its traceback."""
    message = " ".join(str(err).split())[:200]
    lowered = message.lower()
    for words, advice in RESOURCE_PANICS.items():
        if words in lowered:
            return f"{advice} ({message})"
    if "memory" in lowered or "alloc" in lowered:
        return f"out of memory ({message}); {memory_budget(stage)}"
    import traceback

    traceback.print_exception(err)
    return f"a library failed ({message}; traceback above); not a problem of the input"


def stage_mem_mb(stage: str, profile: str = "profiles/default/config.yaml") -> int | None:
    """The memory the workflow profile the job runs under gives ``stage`` (its mem_mb; None when the
    profile is missing or odd, or no memory is left to read it)."""
    try:
        import yaml

        with open(profile, encoding="utf-8") as fh:
            settings = yaml.safe_load(fh) or {}
        mem_mb = (settings.get("set-resources", {}).get(stage) or {}).get(
            "mem_mb", settings.get("default-resources", {}).get("mem_mb")
        )
        return int(mem_mb) if mem_mb else None
    except Exception:  # a missing or odd profile, or no memory left to read it: the advice holds without the figure
        return None


def memory_budget(stage: str, profile: str = "profiles/default/config.yaml") -> str:
    """What the run gives ``stage`` in memory: its mem_mb in the workflow profile the job runs under
    (the project's own; ``--set-resources`` on the command line overrides it), and what helps: a cap of
    the run's memory keeps the jobs side by side within it."""
    mem_mb = stage_mem_mb(stage, profile)
    given = f"the workflow gives {stage} mem_mb={mem_mb} ({profile})" if mem_mb else f"{stage}'s mem_mb"
    return f"{given}: free memory, or cap the run at the machine's (snakemake --resources mem_mb=<free MB>)"


def address_space_warning(stage: str) -> str | None:
    """One line when the job's address-space limit (ulimit -v) is below the memory the workflow gives the
    stage: the libraries' own allocators may then abort the process before Python can say why, so the
    log says it first."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:  # the usual case: no profile read
        return None
    mem_mb = stage_mem_mb(stage)
    if not mem_mb or soft >= mem_mb * 2**20:
        return None
    return (
        f"the job's address-space limit (ulimit -v) is {soft // 2**20} MB, below the {stage} stage's mem_mb of "
        f"{mem_mb} MB in the workflow profile: it may run out of memory; raise the limit"
    )


def _json_arg(text: str) -> dict:
    import json

    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON ({err})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("expected a JSON object")
    return value


SETTINGS_HELP = "JSON object: the stage's slice of the config (allanflow.runtime.config.stage_settings)"


def plain_text(text: str) -> str:
    """Docstring text as a terminal shows it: reStructuredText roles (:func:`x`) and literals (``x``)
    become their plain content."""
    import re

    return re.sub(r"``([^`]+)``", r"\1", re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text))


def parser() -> argparse.ArgumentParser:
    from allanflow.report.summary import FAIL_RUN_ON

    p = argparse.ArgumentParser(
        prog="allanflow",
        description=plain_text(__doc__.splitlines()[0]),
        epilog="Give values that may start with '-' as --option=value.",
    )
    p.add_argument("--version", action="version", version=f"allanflow {__version__}", help="print the version")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def stage(name, func, help_text, *args):
        s = sub.add_parser(name, help=help_text, description=help_text)
        s.set_defaults(func=func)
        for arg, arg_help in args:
            kind = _json_arg if arg == "settings" else str
            s.add_argument(f"--{arg}", required=True, type=kind, metavar=arg.upper(), help=arg_help)
        s.add_argument(
            "--code",
            metavar="SHA256",
            help="the package's digest the run started with (the workflow gives it): the stage fails, writing "
            "nothing, when the code it runs is other code",
        )
        return s

    settings = ("settings", SETTINGS_HELP)
    samples_in = ("samples", "samples.parquet of the session (input)")
    qc_in = ("qc", "qc.json of the session (input)")
    stage(
        "ingest",
        cmd_ingest,
        "raw log -> samples.parquet + rejects.csv",
        ("raw", "the raw log (plain or gzip), read literally"),
        settings,
        ("samples", "samples.parquet to write"),
        ("rejects", "rejects.csv to write"),
    )
    stage("checks", cmd_checks, "samples.parquet -> checks.json", samples_in, settings, ("out", "checks.json to write"))
    stage(
        "trim",
        cmd_trim,
        "samples + checks -> trimmed.parquet + qc.json",
        samples_in,
        ("checks", "checks.json of the session (input)"),
        settings,
        ("trimmed", "trimmed.parquet to write"),
        ("qc", "qc.json to write"),
    )
    s = stage(
        "allan",
        cmd_allan,
        "trimmed.parquet -> allan.parquet (+ one table per extra kind)",
        ("trimmed", "trimmed.parquet of the session (input)"),
        qc_in,
        settings,
        ("out", "allan.parquet to write (overlapping ADEV)"),
    )
    s.add_argument(
        "--kinds-out",
        nargs="*",
        default=[],
        metavar="PATH",
        help="allan_<kind>.parquet to write, one per kind in the settings, in their order",
    )
    s.add_argument("--threads", type=int, default=1, help="threads for the Allan kernels (default 1)")
    s = stage(
        "fit",
        cmd_fit,
        "allan.parquet -> noise.json",
        ("allan", "allan.parquet of the session (input)"),
        qc_in,
        settings,
        ("noise", "noise.json to write"),
    )
    s.add_argument("--trimmed", help="trimmed.parquet of the session (input): the spectral cross-check of N")
    s.add_argument(
        "--theo1",
        help="allan_theo1.parquet of the session (input, when allan.kinds has theo1): its rows beyond the last "
        "OADEV tau join the fit; empty: OADEV only",
    )
    stage(
        "export",
        cmd_export,
        "noise.json -> Kalibr, OpenVINS, VINS, ORB-SLAM3 and discrete-time files",
        ("noise", "noise.json of the session (input)"),
        qc_in,
        settings,
        ("out-dir", "the session's folder, where the five files are written"),
    )
    stage(
        "report",
        cmd_report,
        "a session's outputs -> report.html",
        settings,
        samples_in,
        ("rejects", "rejects.csv of the session (input)"),
        qc_in,
        ("allan", "allan.parquet of the session (input)"),
        ("noise", "noise.json of the session (input)"),
        ("out", "report.html to write"),
    )
    stage(
        "compare",
        cmd_compare,
        "all sessions -> comparison report.html + noise_table.csv",
        ("inputs", "JSON file listing each session's id, label, qc.json, noise.json and allan.parquet"),
        ("html", "the comparison's report.html to write"),
        ("csv", "noise_table.csv to write"),
    )
    s = sub.add_parser(
        "summary", help="each session's status, reasons, headline N and B; exit 1 when fail_run_on says so"
    )
    s.set_defaults(func=cmd_summary)
    s.add_argument("--config", default="config.yaml", help="the config file (default config.yaml)")
    s.add_argument("--results", default="results", help="the results folder (default results)")
    s.add_argument("--fail-run-on", choices=FAIL_RUN_ON, help="override the config's fail_run_on")
    s.add_argument("--out", help="also write the summary here (text)")
    s = sub.add_parser(
        "worker",
        help="serve the stage commands of a local run from one warm process "
        "(started by the workflow; see allanflow.runtime.worker)",
    )
    s.set_defaults(func=cmd_worker)
    s.add_argument("--socket", required=True, help="the Unix socket to listen on")
    s.add_argument("--log", help="a file for one line per job served")
    s = sub.add_parser("simulate", help="seeded static recordings of a sensor profile's noise (or the demo raw/ files)")
    s.set_defaults(func=cmd_simulate)
    s.add_argument("--demo", metavar="DIR", help="write the demo recordings (the study's experiment) into DIR")
    s.add_argument(
        "--profile",
        default="mpu6050",
        help="mpu6050, a302ex (generic) or du2018-mpu6050, "
        "du2018-mpu6050-gyro, du2018-a302ex (the study's sensors, Table 2 in consistent SI)",
    )
    s.add_argument(
        "--format",
        choices=["mpu6050-serial", "beedata", "csv"],
        default="mpu6050-serial",
        help="log format to write: mpu6050-serial (a csv-header log of raw counts), beedata (an A302EX "
        "table), or csv (header t,ax,ay,az,gx,gy,gz,temp_c in s, m/s^2, rad/s, degC: add it with "
        "--columns t=t,ax=ax,ay=ay,az=az,gx=gx,gy=gy,gz=gz,temp=temp_c)",
    )
    s.add_argument("--duration-s", type=float, default=3 * 3600.0, help="record length in s (default 3 h)")
    s.add_argument("--rate-hz", type=float, default=1 / 0.257, help="sampling rate in Hz (default 1/0.257)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--out", default="simulated.log.gz", help="file to write (gzip when it ends in .gz)")
    s = sub.add_parser("record", help="serial port -> a raw log with host timestamps (and a config session)")
    s.set_defaults(func=cmd_record)
    s.add_argument("--port", required=True, help="device (/dev/ttyUSB0, COM3) or pyserial URL")
    s.add_argument("--baud", required=True, type=int, help="line speed in baud (e.g. 115200)")
    s.add_argument("--out", required=True, help="raw/NAME.log.gz (never overwritten)")
    s.add_argument("--duration", type=float, help="seconds (default: until Ctrl-C)")
    session_arguments(s, required=False)
    s = sub.add_parser(
        "init",
        help="start a project in a folder: config.yaml, raw/, Snakefile, profiles/",
        description="Start a project in FOLDER: a commented config.yaml with an example sensor "
        "of each format, raw/ for the logs, a Snakefile that runs the installed allanflow "
        "workflow, and the workflow profiles; then add the logs with allanflow add and run "
        "snakemake --cores 2 there. Nothing is overwritten.",
    )
    s.set_defaults(func=cmd_init)
    s.add_argument("folder", help="the project's folder (created when missing)")
    s = sub.add_parser(
        "add",
        help="add a session for an existing raw log to config.yaml (comments kept)",
        description="Add a session for a raw log to config.yaml, and its sensor when the config "
        "has none of that name (then --format, or --preset for a CSV of a common app, and the "
        "options below that describe the log); checked as the workflow checks it, the file "
        "changed only when valid, comments kept. Example: allanflow add raw/run1.csv "
        "--sensor logger --format csv --columns t=time_ms,ax=AcX,ay=AcY,az=AcZ "
        "--time-unit-s 0.001 --accel-unit g",
    )
    s.set_defaults(func=cmd_add)
    s.add_argument("raw", help="the raw log (a file, or a ROS 2 bag folder), relative to the project")
    session_arguments(s, required=True)
    s = sub.add_parser("validate", help="check a config file")
    s.set_defaults(func=cmd_validate)
    s.add_argument("config", nargs="?", default="config.yaml", help="the config file (YAML; default config.yaml)")
    return p


def main(argv: list[str] | None = None, forward: bool = True) -> int:
    """Run one command. Exit status: 0 done (a bad input is a failed session, written as such), 2 a
    config or command-line error (one line), 1 a fault of the machine or a bug (traceback in the log).

    A stage command of a run with a worker (see :mod:`allanflow.runtime.worker`) runs there, in a warm copy of
    this process, asked before anything heavy is imported (this module imports the standard library only);
    where the worker refuses it, it runs here. ``forward=False`` is the warm copy's own call."""
    if forward and os.environ.get("ALLANFLOW_WORKER", "off") != "off":
        from allanflow.runtime.job_client import forward as run_in_worker

        code = run_in_worker(sys.argv[1:] if argv is None else argv)
        if code is not None:
            return code
    import logging

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    args = parser().parse_args(argv)
    from allanflow.errors import ConfigError, InputError

    try:
        if getattr(args, "code", None):
            from allanflow.runtime.package_digest import code_mismatch

            mismatch = code_mismatch(args.code)
            if mismatch:
                print(f"allanflow {args.command}: {mismatch}", file=sys.stderr)
                return 1
        low = address_space_warning(args.command) if hasattr(args, "code") else None  # stage commands only
        if low:
            print(f"allanflow {args.command}: {low}", file=sys.stderr)
        code = args.func(args)
    except ConfigError as err:
        remove_partials(args)
        from allanflow.runtime.config import located

        for line in located(err, []).splitlines():  # each problem found with it on a line of its own
            print(f"allanflow: {line}", file=sys.stderr)
        return 2
    except InputError as err:
        remove_partials(args)
        reason = " ".join(str(err).split())
        print(f"allanflow {args.command}: {reason}", file=sys.stderr)
        if write_failed_outputs(args, reason):
            return 0
        return 2
    except MemoryError:
        remove_partials(args)
        print(f"allanflow {args.command}: out of memory (MemoryError); {memory_budget(args.command)}", file=sys.stderr)
        return 1
    except Exception as err:
        # a full disk, missing memory, a permission or a bug: not the data's fault, so no failed session
        # is written; the job fails, Snakemake removes its outputs and a rerun recomputes them
        remove_partials(args)
        import traceback

        traceback.print_exc()
        print(f"allanflow {args.command}: {fault_summary(err, args.command)}", file=sys.stderr)
        return 1
    except BaseException as err:  # interrupted (Ctrl-C, SIGTERM from Snakemake): leave nothing half-written
        remove_partials(args)
        if not is_library_panic(err):
            raise
        print(f"allanflow {args.command}: {panic_summary(err, args.command)}", file=sys.stderr)
        return 1
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
