# Config validation, the session table, wildcard constraints and the settings each stage reads.
import errno
import json
import os
import re
import sys

from allanflow.runtime.config import (
    ConfigError,
    located,
    resolved,
    stage_settings,
    validate,
)
from allanflow.export.estimators import FILES as EXPORT_FILES
from allanflow.runtime.package_digest import package_digest

# a project as `allanflow init` makes it has no session yet: say what comes next
if not config.get("sessions"):
    print(
        "config.yaml: no sessions yet; add one with `allanflow add raw/FILE --sensor ID --format FORMAT`"
        " (see allanflow add --help)",
        file=sys.stderr,
    )
    sys.exit(1)
try:
    validate(config)
except ConfigError as err:
    # one line naming the file, line and key, and no traceback: this is the user's input, not a bug
    files = ["config.yaml", *workflow.overwrite_configfiles]
    print(located(err, files, workflow.config_settings.config), file=sys.stderr)
    sys.exit(1)


def check_results_folder(folder="results"):
    """Stop with one line when the run cannot write its outputs: a results/ that is read-only, not a
    folder, or cannot be made. Checked by writing (an unnamed temporary file), as root can write where
    the permissions say no, before any job or worker starts."""
    import tempfile

    where = (
        folder if os.path.lexists(folder) else os.path.dirname(os.path.abspath(folder))
    )
    try:
        if not os.path.isdir(where):
            raise NotADirectoryError(errno.ENOTDIR, "not a folder")
        with tempfile.TemporaryFile(dir=where):
            pass
    except OSError as err:
        print(
            f"allanflow: cannot write {folder}/ ({err.strerror}): the run writes every output there; "
            "make it writable, or run in a copy of the project",
            file=sys.stderr,
        )
        sys.exit(1)


check_results_folder()


# the code version every stage's params hold and its command is given (allanflow.runtime.package_digest)
CODE = package_digest()
CONFIG = resolved(config)  # the schema's defaults, applied once
SESSIONS = sorted(CONFIG["sessions"])
KINDS = CONFIG["allan"]["kinds"]
THEO1_TABLE = ["results/{session}/allan_theo1.parquet"] if "theo1" in KINDS else []


wildcard_constraints:
    session="|".join(re.escape(s) for s in SESSIONS),


def raw_file(wildcards):
    return CONFIG["sessions"][wildcards.session]["raw"]


def settings_for(stage):
    """The params function of a stage's rule: only that stage's slice of the config, as JSON, so that
    a change reruns exactly the stages that read it (Snakemake compares params).

    `snakemake --report` embeds the params of every job whose output is marked report() as JSON inside a
    <script> element (json.dumps, which leaves "<" as it is): a config text holding "</script>" would end
    that element and run as the page's own HTML. So "<", ">" and "&" are written as JSON's \\u escapes:
    the same JSON value for the stage, and no markup for the page."""

    def settings(wildcards):
        text = json.dumps(
            stage_settings(CONFIG, wildcards.session, stage), sort_keys=True
        )
        return (
            text.replace("&", "\\u0026").replace("<", "\\u003c").replace(">", "\\u003e")
        )

    return settings


def allan_threads(wildcards):
    """Two threads for a long record (the kernels scale), one for an ordinary one (they would idle).

    Judged by the raw file, which exists when the DAG is built (the trimmed table does not yet).
    """
    return 2 if os.path.getsize(raw_file(wildcards)) > 100e6 else 1


def session_files(name):
    return expand(f"results/{{session}}/{name}", session=SESSIONS)


def comparison_sensor(sensor_id):
    """The sensor settings the comparison reads: the study it belongs to, its local gravity, its
    datasheet values."""
    sensor = CONFIG["sensors"][sensor_id]
    return {
        key: sensor[key] for key in ("study", "gravity", "datasheet") if key in sensor
    }


def comparison_inputs():
    """What the comparison reads, per session: its files and its label (written to a file by the
    compare_inputs rule, so the comparison's command line stays short for any number of sessions).
    """
    return [
        {
            "session": s,
            "label": CONFIG["sessions"][s]["label"],
            "sensor": comparison_sensor(CONFIG["sessions"][s]["sensor"]),
            "qc": f"results/{s}/qc.json",
            "noise": f"results/{s}/noise.json",
            "allan": f"results/{s}/allan.parquet",
        }
        for s in SESSIONS
    ]


def get_final_output():
    extra_kinds = [f for kind in KINDS for f in session_files(f"allan_{kind}.parquet")]
    exports = [f for name in EXPORT_FILES for f in session_files(name)]
    return (
        session_files("report.html")
        + extra_kinds
        + exports
        + [
            "results/comparison/report.html",
            "results/comparison/noise_table.csv",
        ]
    )
