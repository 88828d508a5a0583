"""The README's set-up works on a fresh clone.

Clones the repository's committed ``HEAD`` into a temporary folder and runs the
clone's own ``scripts/bootstrap`` there, which must build a new ``.venv`` inside
the clone (never reusing the outer one) from nothing but the committed files;
then checks that the installed package imports, that the ``mentaltrack``
console script answers ``--help``, and that the README's main-job command
``./scripts/reproduce`` (with ``--quick``) writes every output.

It takes about a minute (a full install; pip's cache helps where it can), so it
runs only when ``MENTALTRACK_CLONE_TEST=1`` or ``CI=true`` is set;
``scripts/test`` sets the first. It does not run the clone's tests, so it cannot
recurse.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (os.environ.get("MENTALTRACK_CLONE_TEST") == "1" or os.environ.get("CI") == "true"),
        reason="fresh-clone check: set MENTALTRACK_CLONE_TEST=1 (scripts/test does) or CI=true",
    ),
]


def _git(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)


def _clean_env(outer_venv: Path) -> dict[str, str]:
    """The environment without any trace of the outer virtual environment."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in {"VIRTUAL_ENV", "PYTHONHOME", "PYTHONPATH", "MENTALTRACK_CLONE_TEST"}
        and not k.startswith("MENTALTRACK_")
    }
    venv_bins = {str(outer_venv / "bin"), str(Path(sys.prefix) / "bin")}
    if sys.prefix != sys.base_prefix:
        venv_bins.add(str(Path(sys.executable).parent))
    env["PATH"] = os.pathsep.join(
        p for p in env.get("PATH", "").split(os.pathsep) if p and p not in venv_bins
    )
    return env


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{' '.join(cmd)} exited {proc.returncode}:\n{out[-6000:]}"
    return out


def test_bootstrap_on_a_fresh_clone(tmp_path: Path) -> None:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    if _git("rev-parse", "--is-inside-work-tree").returncode != 0:
        pytest.skip(f"{ROOT} is not a git work tree")
    if _git("rev-parse", "--verify", "--quiet", "HEAD").returncode != 0:
        pytest.skip("the repository has no commits yet: nothing to clone")

    clone = tmp_path / "clone"
    proc = _git("clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (clone / ".venv").exists(), ".venv must not be committed"

    assert (clone / "scripts" / "bootstrap").is_file(), (
        "HEAD has no scripts/bootstrap: the README's commands are not committed"
    )
    env = _clean_env(ROOT / ".venv")
    out = _run(["./scripts/bootstrap"], clone, env, timeout=1200)

    venv_python = clone / ".venv" / "bin" / "python"
    assert venv_python.is_file(), f"bootstrap made no {venv_python}:\n{out[-3000:]}"
    prefix = _run(
        [str(venv_python), "-c", "import sys; print(sys.prefix)"], clone, env, timeout=60
    ).strip()
    assert Path(prefix).resolve() == (clone / ".venv").resolve()

    where = _run(
        [str(venv_python), "-c", "import mentaltrack.dynamics as d; print(d.__file__)"],
        tmp_path,
        env,
        timeout=120,
    ).strip()
    assert Path(where).resolve().is_relative_to(clone.resolve()), where

    # Running bootstrap again is a no-op.
    again = _run(["./scripts/bootstrap"], clone, env, timeout=120)
    assert "up to date" in again, again

    if not (clone / "mentaltrack" / "cli.py").is_file():
        pytest.skip("bootstrap and import checked; mentaltrack/cli.py is not committed yet")
    help_text = _run([str(clone / ".venv" / "bin" / "mentaltrack"), "--help"], clone, env, 120)
    assert "reproduce" in help_text, help_text
    # The README's main-job command, as a user types it (quick, to stay inside CI's budget).
    out = _run(["./scripts/reproduce", "--quick", "--no-progress"], clone, env, timeout=600)
    results = clone / "results"
    for name in ("summary.json", "choices.csv", "figure5.png", "figure6.png", "figure7.png",
                 "trackers.png"):
        assert (results / name).is_file(), f"./scripts/reproduce wrote no {name}:\n{out[-3000:]}"
