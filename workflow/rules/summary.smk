# The end of a run: one screen with every session's status, reasons, headline N and B and report
# paths; the exit status follows fail_run_on (a failed session is data, so its jobs all succeed).
from allanflow.report.summary import finish


def session_sensors():
    return {s: CONFIG["sensors"][CONFIG["sessions"][s]["sensor"]] for s in SESSIONS}


def run_targets():
    """The files or rules the run was asked for on the command line (none: the default target)."""
    return workflow.dag_settings.targets


SHOWN = []  # the run's end is on the screen


def show_the_end(stopped=None):
    """The end-of-run screen (allanflow.report.summary.finish); returns the run's exit status."""
    end_worker()
    SHOWN.append(True)
    return finish(
        "results",
        SESSIONS,
        CONFIG["fail_run_on"],
        session_sensors(),
        targets=run_targets(),
        stopped=stopped,
    )


onsuccess:
    code = show_the_end()
    if code:
        sys.exit(code)


onerror:
    # a job crashed (a bug or the machine) or the run was stopped (Ctrl-C): show what did complete
    show_the_end(
        "a job failed or the run was stopped: see results/logs and Snakemake's messages above"
    )


def show_the_end_if_unshown():
    """At the interpreter's exit (registered by onstart, so for a run that started): Snakemake calls
    neither handler when its scheduler raises, as when a Ctrl-C lands while it works out a ready job's
    params (an InputFunctionException), and then exits with status 1."""
    if not SHOWN:
        show_the_end(
            "the run was stopped or Snakemake failed: see Snakemake's messages above"
        )
