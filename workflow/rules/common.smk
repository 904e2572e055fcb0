# Config validation, the session table, wildcard constraints and input helpers.
import json
import os
import re
import sys

from allanflow.config import ConfigError, session_settings, validate
from allanflow.exports import FILES as EXPORT_FILES

try:
    validate(config)
except ConfigError as err:
    # one line naming the key or path, and no traceback: this is the user's input, not a bug
    print(err, file=sys.stderr)
    sys.exit(1)

SESSIONS = sorted(config["sessions"])


wildcard_constraints:
    session="|".join(re.escape(s) for s in SESSIONS),


def raw_file(wildcards):
    return config["sessions"][wildcards.session]["raw"]


def settings_of(wildcards):
    return json.dumps(session_settings(config, wildcards.session), sort_keys=True)


def all_settings():
    return json.dumps(
        {s: session_settings(config, s) for s in SESSIONS}, sort_keys=True
    )


def allan_threads(wildcards):
    """Two threads for a long record (the kernels scale), one for an ordinary one (they would idle).

    Judged by the raw file, which exists when the DAG is built (the trimmed table does not yet).
    """
    return 2 if os.path.getsize(raw_file(wildcards)) > 100e6 else 1


def session_files(name):
    return expand(f"results/{{session}}/{name}", session=SESSIONS)


def get_final_output():
    exports = [f for name in EXPORT_FILES for f in session_files(name)]  # exports.FILES
    return (
        session_files("report.html")
        + exports
        + [
            "results/comparison/report.html",
            "results/comparison/noise_table.csv",
        ]
    )
