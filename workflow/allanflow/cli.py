"""Command line: ``allanflow <stage>``, one subcommand per pipeline stage, plus ``simulate`` and ``validate``.

Stages never end a run with a traceback on bad data: a problem with the input is written into the
stage's outputs as a failed session (the log keeps the details), and the other sessions go on.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import traceback

from allanflow import __version__

log = logging.getLogger("allanflow")


def _settings(text: str) -> dict:
    return json.loads(text)


def cmd_ingest(a) -> None:
    from allanflow import ingest

    meta = ingest.run(a.raw, a.settings, a.samples, a.rejects)
    log.info(
        "ingest %s: %s, %s samples, %s rejects", a.raw, meta["status"], meta.get("n_samples"), meta.get("n_rejects")
    )


def cmd_checks(a) -> None:
    from allanflow import checks

    result = checks.run(a.samples, a.settings, a.out)
    log.info("checks: %s", result["status"])


def cmd_trim(a) -> None:
    from allanflow import trim

    qc = trim.run(a.samples, a.checks, a.settings, a.trimmed, a.qc)
    log.info("trim: %s, warm-up %s s, %s samples kept", qc["status"], qc["warmup_s"], qc["n_samples"])


def cmd_allan(a) -> None:
    from allanflow import allan

    meta = allan.run(a.trimmed, a.qc, a.settings, a.out, threads=a.threads)
    log.info("allan: %s", meta.get("status"))


def cmd_fit(a) -> None:
    from allanflow import fit

    noise = fit.run(a.allan, a.qc, a.settings, a.noise, a.kalibr)
    log.info("fit: %s", noise["status"])


def cmd_report(a) -> None:
    from allanflow import report

    report.run(a.settings, a.samples, a.rejects, a.qc, a.allan, a.noise, a.out)


def cmd_compare(a) -> None:
    from allanflow import compare

    compare.run(a.results, a.sessions, a.settings, a.html, a.csv)


def cmd_simulate(a) -> None:
    from allanflow import simulate

    if a.demo:
        for path in simulate.write_demo(a.demo):
            print(path)
        return
    profile = simulate.PROFILES[a.profile]
    session = simulate.simulate_session(profile, a.duration_s, a.rate_hz, a.seed)
    writers = {
        "mpu6050-serial": simulate.write_mpu6050_log,
        "beedata": simulate.write_beedata,
        "csv": simulate.write_csv,
    }
    if a.format == "mpu6050-serial" and a.profile != "mpu6050":
        raise SystemExit("allanflow simulate: --format mpu6050-serial needs --profile mpu6050 (gyro channels)")
    print(writers[a.format](a.out, session))


def cmd_validate(a) -> None:
    from allanflow import config

    cfg = config.load(a.config)
    print(f"{a.config}: {len(cfg['sensors'])} sensors, {len(cfg['sessions'])} sessions: ok")


def cmd_record(a) -> None:
    from allanflow import configedit, record

    def add(path) -> None:
        configedit.add_session(a.config, path, a.sensor, a.session, a.warmup, a.label, configedit.new_sensor(a))

    if a.session and not a.sensor:
        from allanflow.errors import ConfigError

        raise ConfigError("record: --session needs --sensor (the session's sensor id in config.yaml)")
    record.record(a.port, a.baud, a.out, a.duration, on_start=add if a.sensor else None)


def cmd_add(a) -> None:
    from allanflow import configedit

    session = configedit.add_session(a.config, a.raw, a.sensor, a.session, a.warmup, a.label, configedit.new_sensor(a))
    print(f"{a.config}: added session {session} ({a.raw}, sensor {a.sensor})")


def session_arguments(s: argparse.ArgumentParser, required: bool) -> None:
    """The options of a new session (and of its sensor when the config has none of that name)."""
    s.add_argument("--sensor", required=required, help="sensor id in config.yaml")
    s.add_argument("--session", help="session id (default: the file's stem)")
    s.add_argument("--warmup", help="seconds, or auto")
    s.add_argument("--label")
    s.add_argument("--config", default="config.yaml")
    s.add_argument("--format", help="a new sensor's format: mpu6050-serial, beedata, csv or rosbag")
    s.add_argument("--model", help="a new sensor's description")
    s.add_argument("--topic", help="a new rosbag sensor's IMU topic")
    s.add_argument("--rate-hz", type=float, help="a new sensor's nominal rate")


def write_failed_outputs(args, reason: str) -> bool:
    """After an unexpected error in a per-session stage, write that stage's outputs as a failed session
    (the traceback is in the log), so the other sessions and the comparison still complete. Returns
    False for the stages that have no such outputs (report, compare, simulate, validate)."""
    from allanflow.allan import empty_axis_table
    from allanflow.checks import check
    from allanflow.ingest import empty_samples, rejects_frame
    from allanflow.io import write_json, write_table

    failed = {"status": "fail", "reason": reason}
    entry = check("internal_error", "fail", None, reason)
    if args.command == "ingest":
        write_table(args.samples, empty_samples(), failed)
        rejects_frame([]).write_csv(args.rejects)
    elif args.command == "checks":
        write_json(args.out, {**failed, "checks": [entry], "segments": [], "nominal_dt_s": None, "ingest": {}})
    elif args.command == "trim":
        write_table(args.trimmed, empty_samples().with_columns(filled=False), failed)
        settings = args.settings
        write_json(args.qc, {"session": settings["session"], "sensor": settings["sensor_id"], "status": "fail",
                             "reasons": [reason], "rate_hz": None, "n_samples": 0, "warmup_s": None,
                             "checks": [entry], "trim": {}, "ingest": {}})  # fmt: skip
    elif args.command == "allan":
        write_table(args.out, empty_axis_table(), failed)
    elif args.command == "fit":
        from allanflow.fit import write_failed

        write_failed(args.settings, reason, args.noise, args.kalibr)
    else:
        return False
    return True


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="allanflow", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"allanflow {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def stage(name, func, help_text, *args):
        s = sub.add_parser(name, help=help_text)
        s.set_defaults(func=func)
        for arg in args:
            s.add_argument(f"--{arg}", required=True, type=_settings if arg == "settings" else str)
        return s

    stage("ingest", cmd_ingest, "raw log -> samples.parquet + rejects.csv", "raw", "settings", "samples", "rejects")
    stage("checks", cmd_checks, "samples.parquet -> checks.json", "samples", "settings", "out")
    stage(
        "trim",
        cmd_trim,
        "samples + checks -> trimmed.parquet + qc.json",
        "samples",
        "checks",
        "settings",
        "trimmed",
        "qc",
    )
    s = stage("allan", cmd_allan, "trimmed.parquet -> allan.parquet", "trimmed", "qc", "settings", "out")
    s.add_argument("--threads", type=int, default=1)
    stage("fit", cmd_fit, "allan.parquet -> noise.json + kalibr_imu.yaml", "allan", "qc", "settings", "noise", "kalibr")
    stage(
        "report",
        cmd_report,
        "a session's outputs -> report.html",
        "settings",
        "samples",
        "rejects",
        "qc",
        "allan",
        "noise",
        "out",
    )
    s = sub.add_parser("compare", help="all sessions -> comparison report.html + noise_table.csv")
    s.set_defaults(func=cmd_compare)
    s.add_argument("--results", required=True)
    s.add_argument("--sessions", required=True, nargs="+")
    s.add_argument("--settings", required=True, type=_settings, help="JSON: session id -> settings")
    s.add_argument("--html", required=True)
    s.add_argument("--csv", required=True)
    s = sub.add_parser("simulate", help="seeded static recordings with given noise terms (or the demo raw/ files)")
    s.set_defaults(func=cmd_simulate)
    s.add_argument("--demo", metavar="DIR", help="write the four demo recordings into DIR")
    s.add_argument("--profile", choices=["mpu6050", "a302ex"], default="mpu6050")
    s.add_argument("--format", choices=["mpu6050-serial", "beedata", "csv"], default="mpu6050-serial")
    s.add_argument("--duration-s", type=float, default=3 * 3600.0)
    s.add_argument("--rate-hz", type=float, default=1 / 0.257)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", default="simulated.log.gz")
    s = sub.add_parser("record", help="serial port -> a raw log with host timestamps (and a config session)")
    s.set_defaults(func=cmd_record)
    s.add_argument("--port", required=True, help="device (/dev/ttyUSB0, COM3) or pyserial URL")
    s.add_argument("--baud", required=True, type=int)
    s.add_argument("--out", required=True, help="raw/NAME.log.gz (never overwritten)")
    s.add_argument("--duration", type=float, help="seconds (default: until Ctrl-C)")
    session_arguments(s, required=False)
    s = sub.add_parser("add", help="add a session for an existing raw log to config.yaml (comments kept)")
    s.set_defaults(func=cmd_add)
    s.add_argument("raw")
    session_arguments(s, required=True)
    s = sub.add_parser("validate", help="check a config file")
    s.set_defaults(func=cmd_validate)
    s.add_argument("config")
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    args = parser().parse_args(argv)
    from allanflow.errors import ConfigError, IngestError

    try:
        args.func(args)
    except (ConfigError, IngestError) as err:
        print(f"allanflow: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # noqa: BLE001 - a stage bug must still leave a readable trail in the rule's log
        traceback.print_exc()
        reason = f"internal error in {args.command}: {type(err).__name__}: {' '.join(str(err).split())[:200]}"
        print(f"allanflow {args.command}: {reason} (traceback above); please report it", file=sys.stderr)
        return 0 if write_failed_outputs(args, reason) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
