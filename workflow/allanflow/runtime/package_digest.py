"""The code version of the installed package: a SHA-256 of its own files.

Every stage's params in the workflow hold it (workflow/rules/common.smk), so results made by other code
(an upgrade, an edit) are rerun by Snakemake's params trigger instead of being kept as if this code had
made them. Every stage command is also given it (``--code``) and fails when the code it runs differs: a
package edited while a run is under way could otherwise write results under the digest of the code the
run started with. Standard library only: the job's command checks it before importing anything heavy.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

# the package's own kinds of file (code, templates, schema, tables): an editor's swap or backup file
# changes no result
PACKAGE_SUFFIXES = {".py", ".j2", ".css", ".yaml", ".csv", ".json", ".smk", ".rst"}


def package_digest(root: Path | None = None) -> str:
    """SHA-256 (hex) of the package's files under ``root`` (default: the installed allanflow package):
    their paths and bytes, in sorted order."""
    if root is None:
        import allanflow

        root = Path(allanflow.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and (path.suffix in PACKAGE_SUFFIXES or path.name == "Snakefile"):
            digest.update(path.relative_to(root).as_posix().encode() + b"\0")
            digest.update(path.read_bytes())
    return digest.hexdigest()


def code_mismatch(expected: str) -> str | None:
    """None when the installed package is the code of digest ``expected``; else one line saying what
    happened and what to do."""
    found = package_digest()
    if found == expected:
        return None
    return (
        f"the allanflow package changed while this run was under way (the run started with code "
        f"{expected[:12]}, this job found {found[:12]}): nothing written; rerun snakemake once the package "
        "is as you want it"
    )
