"""Summary: how the run went, on one screen, and the exit status a script or CI job can test.

Per session: its status, the reasons when it did not pass, the headline N and B per axis in engineers'
units, and the paths of its report and exports. ``fail_run_on`` (config, default ``fail``) sets when the
run's exit status is non-zero: ``fail`` when any session failed, ``warn`` when any failed or warned,
``never``. A session whose outputs are missing (its job crashed) counts as failed.
"""

from __future__ import annotations

import os
from pathlib import Path

from allanflow.contracts import QC, Noise
from allanflow.domain import STATUS_RANK
from allanflow.report.headline import axis_headlines
from allanflow.report.status import session_status, status_reasons

FAIL_RUN_ON = ("fail", "warn", "never")
MAX_WHY = 3  # reasons a session shows on the screen; the rest are counted
NOT_CHECKED = "not checked"  # a session a targeted run stopped short of its qc.json


def _incomplete(session: str, jobs: str, **known) -> dict:
    """The summary line of a session whose ``jobs`` did not write their outputs: a failure."""
    reason = f"incomplete: {jobs} did not finish (see results/logs)"
    return {"session": session, **known, "status": "fail", "reasons": [reason], "axes": [], "report": None}


def session_summary(results_dir: str | Path, session: str, sensor: dict | None = None, partial: bool = False) -> dict:
    """One session's line of the summary, from its qc.json and noise.json (missing files: incomplete).
    ``partial``: the run aimed at some of the session's files only (a targeted run), so a file it did
    not aim at is missing by design: the line shows what the session reached."""
    folder = Path(results_dir) / session
    try:
        qc = QC.read(folder / "qc.json")
    except (OSError, ValueError):  # ContractError is a ValueError: a file that is not a qc.json
        if partial:
            reasons = ["the run's targets stop before qc.json"]
            return {"session": session, "status": NOT_CHECKED, "reasons": reasons, "axes": [], "report": None}
        return _incomplete(session, "its jobs")
    try:
        noise = Noise.read(folder / "noise.json")
    except (OSError, ValueError):
        if qc.status != "fail" and not partial:  # it passed the trim, so its fit should have written noise.json
            return _incomplete(session, "its allan or fit job", sensor=qc.sensor)
        noise = None
    final = session_status(qc, noise)  # a failure after the trim (allan, fit) is the session's status too
    reasons = status_reasons(final, qc)
    report = folder / "report.html"
    return {
        "session": session,
        "sensor": qc.sensor,
        "status": final.status,
        "reasons": reasons,
        "axes": axis_headlines(noise, sensor or {}, ("N", "B")),
        "report": str(report) if report.is_file() else None,
    }


def collect(
    results_dir: str | Path,
    sessions: list[str],
    sensors: dict[str, dict] | None = None,
    partial: frozenset = frozenset(),
) -> list[dict]:
    """The summary of every session; ``sensors``: session id -> its sensor config (datasheet, gravity);
    ``partial``: the sessions a targeted run aimed at some files of only."""
    sensors = sensors or {}
    return [session_summary(results_dir, s, sensors.get(s), s in partial) for s in sessions]


def targeted(targets, sessions: list[str], results_dir: str = "results") -> tuple[list[str], frozenset]:
    """The sessions a run's targets (Snakemake's command-line targets: files or rule names) aim at, and
    those of them it aims at some files of only. No target, a rule name or a file outside one session's
    folder (the comparison) aims at every session, whole."""
    aimed: dict[str, None] = {}
    for target in targets:
        parts = Path(os.path.normpath(target)).parts
        if len(parts) < 3 or parts[0] != results_dir or parts[1] not in sessions:
            return list(sessions), frozenset()
        aimed[parts[1]] = None
    if not aimed:
        return list(sessions), frozenset()
    return [s for s in sessions if s in aimed], frozenset(aimed)


def exit_code(rows: list[dict], fail_run_on: str = "fail") -> int:
    """1 when a session reached the status ``fail_run_on`` names (or worse), else 0."""
    if fail_run_on not in FAIL_RUN_ON:
        raise ValueError(f"fail_run_on: {fail_run_on!r}, expected one of {', '.join(FAIL_RUN_ON)}")
    if fail_run_on == "never":
        return 0
    worst = max((STATUS_RANK.get(r["status"], 2) for r in rows if r["status"] != NOT_CHECKED), default=0)
    return int(worst >= STATUS_RANK[fail_run_on])


def render_text(
    rows: list[dict], results_dir: str | Path, fail_run_on: str, stopped: str | None = None, stopped_status: str = "1"
) -> str:
    """The end-of-run screen; ``stopped``: why the run fails whatever the sessions' statuses (a job that
    crashed, Ctrl-C), which its exit status line then says, with ``stopped_status``."""
    counts = {s: sum(r["status"] == s for r in rows) for s in (*STATUS_RANK, NOT_CHECKED)}
    unchecked = f", {counts[NOT_CHECKED]} {NOT_CHECKED}" if counts[NOT_CHECKED] else ""
    tally = f"{counts['pass']} pass, {counts['warn']} warn, {counts['fail']} fail{unchecked}"
    lines = [f"allanflow: {len(rows)} session{'' if len(rows) == 1 else 's'}: {tally}"]
    for r in rows:
        lines.append(f"  {r['session']:<16} {r['status'].upper():<4}  {r['report'] or '(no report)'}")
        reasons = r["reasons"] if r["status"] != "pass" else []
        lines.extend(f"      why: {reason}" for reason in reasons[:MAX_WHY])
        if len(reasons) > MAX_WHY:
            lines.append(f"      why: +{len(reasons) - MAX_WHY} more (see {r['report'] or 'its qc.json'})")
        for axis in r["axes"]:
            terms = "   ".join(f"{c['term']} {c['text']}" for c in axis["cells"])
            lines.append(f"      {axis['axis']}: {terms}")
    comparison = Path(results_dir) / "comparison" / "report.html"
    if comparison.is_file():
        lines.append(f"  comparison: {comparison}")
    if stopped:
        lines.append(f"  exit status {stopped_status} ({stopped})")
    else:
        lines.append(f"  exit status {exit_code(rows, fail_run_on)} (fail_run_on: {fail_run_on})")
    return "\n".join(lines) + "\n"


def finish(
    results_dir: str | Path,
    sessions: list[str],
    fail_run_on: str = "fail",
    sensors: dict[str, dict] | None = None,
    stream=None,
    targets=(),
    stopped: str | None = None,
    stopped_status: str = "1",
) -> int:
    """Print the end-of-run screen to ``stream`` (stdout) and return the run's exit status: the sessions
    the run's ``targets`` aim at (see :func:`targeted`); ``stopped``: why the run fails anyway, its
    status as the screen gives it ``stopped_status`` (where the caller cannot know it: "non-zero")."""
    import sys

    shown, partial = targeted(targets, sessions, str(results_dir))
    rows = collect(results_dir, shown, sensors, partial)
    (stream or sys.stdout).write(render_text(rows, results_dir, fail_run_on, stopped, stopped_status))
    return 1 if stopped else exit_code(rows, fail_run_on)


def run(
    results_dir: str,
    sessions: list[str],
    fail_run_on: str,
    out: str | None = None,
    sensors: dict[str, dict] | None = None,
) -> int:
    """``allanflow summary``: the screen on stdout (and in ``out``), and the exit status; ``sensors``:
    session id -> its sensor config (datasheet values, gravity)."""
    rows = collect(results_dir, sessions, sensors)
    text = render_text(rows, results_dir, fail_run_on)
    print(text, end="")
    if out:
        Path(out).write_text(text, encoding="utf-8")
    return exit_code(rows, fail_run_on)
