# The end of a run: one screen with every session's status, reasons, headline N and B and report
# paths; the exit status follows fail_run_on (a failed session is data, so its jobs all succeed).
from allanflow.summary import finish


def end_of_run():
    """Print the summary; exit non-zero when fail_run_on says the run failed."""
    sensors = {s: config["sensors"][config["sessions"][s]["sensor"]] for s in SESSIONS}
    code = finish("results", SESSIONS, config.get("fail_run_on", "fail"), sensors)
    if code:
        sys.exit(code)


onsuccess:
    end_of_run()


onerror:
    # a job crashed (a bug or the machine): show what did complete; the run fails anyway
    finish("results", SESSIONS, "never")
