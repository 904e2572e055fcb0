# The end of a run: one screen with every session's status, reasons, headline N and B and report
# paths; the exit status follows fail_run_on (a failed session is data, so its jobs all succeed).
from allanflow.report.summary import finish


def session_sensors():
    return {s: CONFIG["sensors"][CONFIG["sessions"][s]["sensor"]] for s in SESSIONS}


def run_targets():
    """The files or rules the run was asked for on the command line (none: the default target)."""
    return workflow.dag_settings.targets


SHOWN = []  # the run's end is on the screen


def show_the_end(stopped=None, stopped_status="1"):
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
        stopped_status=stopped_status,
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


def show_the_end_if_unshown(workdir):
    """At the interpreter's exit (registered by onstart, so for a run that started jobs): Snakemake calls
    neither handler when its scheduler raises, as on an error in a ready job's params or resources
    function, or a Ctrl-C that lands while it evaluates a job's resources (an InputFunctionException).
    Snakemake has left the run's working folder by then (--directory), and its exit status is 1, or
    that of a Ctrl-C that escaped it."""
    if not SHOWN:
        os.chdir(workdir)
        show_the_end(
            "the run was stopped or Snakemake failed: see Snakemake's messages above",
            stopped_status="non-zero",
        )
