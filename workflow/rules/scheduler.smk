# Snakemake's job rate limiter (--max-jobs-per-timespan, default 100/1s) is meant to spare a cluster's
# queue. Snakemake 9 arms a one-second timer at every pass of its scheduling loop while the limiter is
# set, and each timer's wake-up is another pass that arms another timer, so every finished job adds one
# more wake-up per second for the rest of the run. Each pass re-evaluates the params and stats the
# inputs of every ready job: a run of 100 sessions (700 jobs) spent more CPU in that loop than in two of
# its stages. A local run submits nothing to a queue, so at the default limit the timers are dropped and
# the loop wakes only when a job ends. Any other limit is kept (a limit set to the default itself cannot be
# told from the default). workflow/rules/worker.smk's onstart calls this, after the scheduler exists and
# before it runs; tests/test_workflow.py counts the loop's passes.

# jobs, seconds: Snakemake's default --max-jobs-per-timespan
DEFAULT_RATE_LIMIT = (100, 1)


def unthrottle_local_scheduler():
    """Drop the job rate limiter of a local run at Snakemake's default limit (see above)."""
    scheduler = getattr(workflow, "scheduler", None)
    limiter = getattr(scheduler, "job_rate_limiter", None)
    if not workflow.local_exec or limiter is None:
        return
    if (limiter.max_jobs, limiter.timespan) == DEFAULT_RATE_LIMIT:
        scheduler.job_rate_limiter = None
