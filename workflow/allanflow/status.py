"""A session's final status: the worst of what its stages said, with the stage and the reason.

qc.json holds the verdict up to the trim; a failure after it (in allan or fit) is in noise.json, the
last per-session file before the report. The report's badge and the comparison read this status, so a
late failure never shows as a pass.
"""

from __future__ import annotations


def session_status(qc: dict, noise: dict) -> dict:
    """``{"status": pass | warn | fail, "stage": where it failed (None otherwise), "reasons": [...]}``."""
    if qc.get("status") == "fail":
        return {"status": "fail", "stage": qc.get("stage") or "qc", "reasons": list(qc.get("reasons") or [])}
    if noise.get("status") == "fail":
        stage = noise.get("stage") or "fit"
        return {"status": "fail", "stage": stage, "reasons": [f"{stage}: {noise.get('reason') or 'failed'}"]}
    return {"status": qc.get("status", "pass"), "stage": None, "reasons": list(qc.get("reasons") or [])}
