# A workaround for Snakemake's job rate limiter, kept here alone (docs/development/upstream-snakemake.md
# holds the report and its reproduction, ready to file upstream). The limiter (--max-jobs-per-timespan,
# default 100/1s) is meant to spare a cluster's queue. Snakemake 9 arms a one-second timer at every pass
# of its scheduling loop while the limiter is set, and each timer's wake-up is another pass that arms
# another timer, so every finished job adds one more wake-up per second for the rest of the run. Each
# pass re-evaluates and stats the inputs of every ready job: on 100 sessions (700 jobs) the loop ends up
# busy a core's worth. A local run submits nothing to a queue, so at the default limit the limiter is
# dropped and the loop wakes only when a job ends. Any other limit is kept (a limit set to the default
# itself cannot be told from the default).
#
# The limiter is an attribute of Snakemake's scheduler, not an API: the workaround applies only to the
# Snakemake versions it is tested on (SNAKEMAKE_TESTED); on any other, Snakemake runs as it is (slower,
# never wrong). tests/test_scheduler.py fails when the installed Snakemake leaves that range or changes
# the code the workaround relies on, and counts the loop's passes of a run. Called by the onstart
# handler, after the scheduler exists and before it runs.
import snakemake as _snakemake

# jobs, seconds: Snakemake's default --max-jobs-per-timespan
DEFAULT_RATE_LIMIT = (100, 1)
# (major, minor) of the first and last Snakemake versions the workaround is tested on
SNAKEMAKE_TESTED = ((9, 27), (9, 27))


def snakemake_tested(version=_snakemake.__version__):
    """Whether a Snakemake version ("9.27.2") is in SNAKEMAKE_TESTED."""
    try:
        major_minor = tuple(int(part) for part in version.split(".")[:2])
    except ValueError:
        return False
    return SNAKEMAKE_TESTED[0] <= major_minor <= SNAKEMAKE_TESTED[1]


def unthrottle_local_scheduler():
    """Drop the job rate limiter of a local run at Snakemake's default limit (see above)."""
    if not workflow.local_exec or not snakemake_tested():
        return
    scheduler = getattr(workflow, "scheduler", None)
    limiter = getattr(scheduler, "job_rate_limiter", None)
    if (
        limiter is not None
        and (limiter.max_jobs, limiter.timespan) == DEFAULT_RATE_LIMIT
    ):
        scheduler.job_rate_limiter = None
