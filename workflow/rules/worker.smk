# A local run's stage commands are served by one warm process (allanflow.runtime.worker): a job then costs its
# work, not an interpreter's start-up and imports; results/logs/worker.log has a line per job served.
# Not with --use-conda or containers (the jobs' environment is not this one), nor with
# ALLANFLOW_WORKER=off in the environment (every job its own process, as a job's benchmark file then
# measures it whole). Stopped at the run's end by the handlers in summary.smk; it also ends by itself
# when this process does.
#
# In a SLURM group job, the group's own Snakemake (remote mode, this file parsed there; the hooks such
# as onstart do not run in remote mode) starts the worker at once, and the Snakemake that `srun` starts
# for each member finds its socket in the environment: the group's stages are all served by it. It lives
# as long as the group's Snakemake (stopped at its exit, ending by itself when it is killed); the
# job's log results/logs/jobs/<job>.log has the worker's lines and each Snakemake's CPU.
import atexit
import sys

from allanflow.runtime.worker import (
    ENV as WORKER_ENV,
    end_in_job,
    job_log_path,
    start as start_worker,
    stop as stop_worker,
    wanted_in_job,
)

WORKER = []


onstart:
    unthrottle_local_scheduler()
    atexit.register(show_the_end_if_unshown, os.getcwd())  # summary.smk
    if (
        workflow.local_exec
        and not workflow.deployment_settings.deployment_method
        and os.environ.get(WORKER_ENV) != "off"
    ):
        WORKER.append(start_worker("results/logs/worker.log"))


def end_worker():
    while WORKER:
        stop_worker(WORKER.pop())


if workflow.remote_exec:
    JOB_LOG = job_log_path(os.environ)
    if wanted_in_job(
        workflow.remote_exec,
        workflow.deployment_settings.deployment_method,
        sys.argv,
        os.environ,
    ):
        WORKER.append(start_worker(JOB_LOG))
    if WORKER or os.environ.get("SLURM_JOB_ID"):
        atexit.register(end_in_job, WORKER, JOB_LOG, dict(os.environ))
