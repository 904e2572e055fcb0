"""The package installs like a package: `pip install .` (not editable) into a fresh venv, then
`snakemake --cores 2` in a project folder without the package's source works."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_every_stage_job_served, make_project


def _source_copy(repo: Path, dest: Path) -> Path:
    """The repository's tracked files (no results, caches or build leftovers)."""
    files = subprocess.run(["git", "ls-files"], cwd=repo, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if (repo / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(repo / name, dest / name)
    return dest


@pytest.mark.slow
def test_a_non_editable_install_runs_the_workflow(tmp_path, repo):
    venv = tmp_path / "venv"
    # the heavy dependencies come from the system site; allanflow itself is built (pip fetches the build
    # backend the pyproject names) and installed as a wheel
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PATH": f"{venv / 'bin'}:{os.environ['PATH']}"}
    source = _source_copy(repo, tmp_path / "source")
    install = subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--quiet", str(source)],  # builds with setuptools>=68
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert install.returncode == 0, install.stderr[-2000:]
    shutil.rmtree(source)  # nothing may be read from the source tree any more
    where = subprocess.run([str(python), "-c", "import allanflow, sys; print(allanflow.__file__)"], env=env,
                           capture_output=True, text=True, cwd=tmp_path, check=True).stdout  # fmt: skip
    assert str(venv) in where, where
    project = make_project(tmp_path / "project", repo)
    shutil.rmtree(project / "workflow" / "allanflow")  # the rules find the installed package only
    version = subprocess.run([str(venv / "bin" / "allanflow"), "--version"], env=env, capture_output=True, text=True)
    assert version.stdout.startswith("allanflow ")
    result = subprocess.run([str(python), "-m", "snakemake", "--cores", "2"], cwd=project, env=env,
                            capture_output=True, text=True, timeout=1800)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert (project / "results" / "comparison" / "report.html").is_file()
    assert (project / "results" / "m1" / "report.html").stat().st_size > 10_000
    assert_every_stage_job_served(project / "results")  # by the worker's client, from the installed package
