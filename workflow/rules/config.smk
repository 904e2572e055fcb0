# Before Snakemake reads the config: clear the locks a killed run left behind, and read the config
# files strictly (a duplicate key would silently drop a session; an alias bomb would hang the merge).
import fcntl
import sys
from pathlib import Path

from allanflow.runtime.config import ConfigError, read_yaml


def clear_stale_locks():
    """Snakemake's locks of a run that was killed (kill -9, a power cut) stop the next run, and Snakemake
    cannot tell them from a live run's. Every run here holds an OS lock on .snakemake/allanflow.run for
    as long as its process lives (the kernel drops it however the process ends, and jobs do not inherit
    it): when it can be taken, no run is alive in this folder and Snakemake's locks are stale.
    """
    try:
        Path(".snakemake").mkdir(exist_ok=True)
        handle = open(".snakemake/allanflow.run", "a")
    except OSError as err:  # Snakemake keeps its own state there: no run can start
        print(
            f"allanflow: cannot write .snakemake/ in {Path.cwd()} ({err.strerror}): a run keeps its state "
            "there; make the project folder writable, or run in a copy of the project",
            file=sys.stderr,
        )
        sys.exit(1)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # another run is alive: its locks are real
        handle.close()
        return None
    for lock in Path(".snakemake/locks").glob("*.lock"):
        lock.unlink()
    return handle  # kept open, and so locked, for the life of this run


RUN_LOCK = clear_stale_locks() if workflow.is_main_process else None

for path in ["config.yaml", *workflow.overwrite_configfiles]:
    try:
        read_yaml(path)
    except ConfigError as err:
        print(err, file=sys.stderr)
        sys.exit(1)
