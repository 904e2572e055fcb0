"""The one workaround of Snakemake's internals (workflow/rules/scheduler.smk): pinned to the Snakemake it
is tested on, and tied to the upstream code it works around."""

from __future__ import annotations

import inspect
import sys

import pytest
from conftest import REPO


@pytest.fixture(autouse=True)
def snakemake_imported(monkeypatch):
    # importing snakemake the first time extends sys.path; monkeypatch puts it back afterwards
    monkeypatch.setattr(sys, "path", list(sys.path))
    import snakemake  # noqa: F401


def scheduler_rules() -> dict:
    """The names workflow/rules/scheduler.smk defines (plain Python: no rule in it)."""
    namespace: dict = {}
    exec(compile((REPO / "workflow/rules/scheduler.smk").read_text(), "scheduler.smk", "exec"), namespace)
    return namespace


def test_the_installed_snakemake_is_one_the_scheduler_workaround_is_tested_on():
    # fails on a new Snakemake: rerun tests/test_workflow.py's count of the loop's passes and the
    # reproduction in docs/development/upstream-snakemake.md, then widen SNAKEMAKE_TESTED (or drop it)
    import snakemake

    rules = scheduler_rules()
    assert rules["snakemake_tested"](snakemake.__version__), (snakemake.__version__, rules["SNAKEMAKE_TESTED"])


def test_other_snakemake_versions_run_without_the_workaround():
    tested = scheduler_rules()["snakemake_tested"]
    assert tested("9.27.0") and tested("9.27.2")
    assert not tested("9.26.1") and not tested("9.28.0") and not tested("10.0.0") and not tested("9.x")


def test_snakemake_still_rearms_a_timer_at_every_pass_under_the_rate_limiter():
    # what the workaround works around, in Snakemake's own code: when upstream arms the timer only when
    # the limit holds jobs back, this fails, and scheduler.smk can go
    from snakemake.scheduling import job_scheduler

    source = inspect.getsource(job_scheduler.JobScheduler.schedule)
    assert "if self.job_rate_limiter is not None:" in source
    assert "self._schedule_reevalutation(self.job_rate_limiter.timespan)" in source
    assert "self.job_rate_limiter = (" in inspect.getsource(job_scheduler.JobScheduler.__init__)
    limiter = job_scheduler.JobRateLimiter(job_scheduler.MaxJobsPerTimespan(100, "1s"))
    assert (limiter.max_jobs, limiter.timespan) == scheduler_rules()["DEFAULT_RATE_LIMIT"]
