# A local run's stage commands are served by one warm process (allanflow.worker): a job then costs its
# work, not an interpreter's start-up and imports. Not on a cluster (the jobs run on other nodes) nor
# with --use-conda or containers (the jobs' environment is not this one). Stopped at the run's end by
# the handlers in summary.smk; it also ends by itself when this process does.
from allanflow.worker import start as start_worker, stop as stop_worker

WORKER = []


onstart:
    if workflow.local_exec and not workflow.deployment_settings.deployment_method:
        WORKER.append(start_worker("results/logs/worker.log"))


def end_worker():
    while WORKER:
        stop_worker(WORKER.pop())
