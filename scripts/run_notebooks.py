#!/usr/bin/env python
"""Execute the repository's notebooks, in memory, and fail on the first error in any.

Usage::

    python scripts/run_notebooks.py [NOTEBOOK_OR_DIR ...] [--timeout SECONDS]
    python scripts/run_notebooks.py --check-stored [NOTEBOOK_OR_DIR ...]

With no argument, every ``*.ipynb`` in ``notebooks/`` runs. Each notebook runs
in a fresh ``python3`` kernel of *this* interpreter (the one running the
script, normally ``.venv/bin/python``), with a per-cell timeout, its working
directory a fresh temporary folder (so files a notebook writes land there, not
in the repository), and ``MPLBACKEND=Agg``. Nothing is written back: the
notebooks stay as stored, without outputs. A stored notebook that carries
outputs is reported as an error; ``--strip`` removes them in place instead.
``--check-stored`` only checks that (no execution): ``scripts/test`` uses it
after the docs build, which has executed every notebook already.

Exit status: 0 when every notebook ran, 1 otherwise (or when a notebook is
stored with outputs).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError
from traitlets.config import Config

ROOT = Path(__file__).resolve().parent.parent
KERNEL_NAME = "python3"
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def find_notebooks(paths: list[str]) -> list[Path]:
    """Notebooks named on the command line (files, or folders searched for ``*.ipynb``)."""
    targets = [Path(p) for p in paths] or [ROOT / "notebooks"]
    found: list[Path] = []
    for t in targets:
        if t.is_dir():
            found += sorted(p for p in t.rglob("*.ipynb") if ".ipynb_checkpoints" not in p.parts)
        elif t.is_file():
            found.append(t)
        else:
            raise SystemExit(f"run_notebooks: no such file or folder: {t}")
    return found


def stored_outputs(nb: nbformat.NotebookNode) -> int:
    """Number of code cells that carry outputs or an execution count."""
    return sum(
        1
        for c in nb.cells
        if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count") is not None)
    )


def strip(nb: nbformat.NotebookNode) -> None:
    """Remove outputs and execution counts from every code cell, in place."""
    for c in nb.cells:
        if c.cell_type == "code":
            c.outputs = []
            c.execution_count = None


def write_kernelspec(where: Path) -> None:
    """A ``python3`` kernelspec that starts a kernel of this very interpreter.

    It is put first on ``JUPYTER_PATH`` so that no other ``python3`` kernelspec
    (a user's, or the one ipykernel installs, whose ``argv`` is a bare
    ``python`` looked up on ``PATH``) is picked up.
    """
    spec_dir = where / "kernels" / KERNEL_NAME
    spec_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": f"Python 3 ({sys.prefix})",
        "language": "python",
        "metadata": {"debugger": False},
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec, indent=1))


def run_one(path: Path, timeout: int, startup_timeout: int) -> tuple[bool, str]:
    """Execute one notebook in memory; return (ok, message)."""
    nb = nbformat.read(path, as_version=4)
    with tempfile.TemporaryDirectory(prefix="mentaltrack-nb-") as cwd:
        # IPC (Unix sockets in the temporary folder) rather than TCP on loopback.
        # The client makes (and so shuts down) the kernel manager itself.
        config = Config({"KernelManager": {"transport": "ipc", "ip": str(Path(cwd) / "kernel")}})
        client = NotebookClient(
            nb,
            config=config,
            timeout=timeout,
            startup_timeout=startup_timeout,
            kernel_name=KERNEL_NAME,
            resources={"metadata": {"path": cwd}},
            allow_errors=False,
            record_timing=False,
        )
        try:
            client.execute()
        except CellTimeoutError as exc:
            return False, f"a cell ran past the {timeout} s timeout\n{exc}"
        except CellExecutionError as exc:
            return False, ANSI.sub("", str(exc))
        except DeadKernelError as exc:
            return False, f"the kernel died: {exc}"
    return True, "ok"


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="*", help="notebooks or folders (default: notebooks/)")
    ap.add_argument(
        "--timeout",
        type=int,
        default=int(os.environ.get("MENTALTRACK_NB_TIMEOUT", "600")),
        help="per-cell timeout in seconds (default 600, or $MENTALTRACK_NB_TIMEOUT)",
    )
    ap.add_argument("--startup-timeout", type=int, default=120, help="kernel start timeout, s")
    ap.add_argument("--strip", action="store_true", help="strip stored outputs in place and exit")
    ap.add_argument(
        "--check-stored",
        action="store_true",
        help="only check that the notebooks are stored without outputs (no execution)",
    )
    args = ap.parse_args(argv)

    notebooks = find_notebooks(args.paths)
    if not notebooks:
        print("run_notebooks: no notebooks found; nothing to do")
        return 0

    if args.strip:
        for p in notebooks:
            nb = nbformat.read(p, as_version=4)
            if stored_outputs(nb):
                strip(nb)
                nbformat.write(nb, p)
                print(f"run_notebooks: stripped {p}")
        return 0

    if args.check_stored:
        bad = [p for p in notebooks if stored_outputs(nbformat.read(p, as_version=4))]
        for p in bad:
            print(f"FAIL {p}: stored with outputs (python scripts/run_notebooks.py --strip {p})")
        print(f"run_notebooks: {len(notebooks) - len(bad)} stored without outputs, {len(bad)} with")
        return 1 if bad else 0

    failures: list[str] = []
    with tempfile.TemporaryDirectory(prefix="mentaltrack-kernels-") as jp:
        write_kernelspec(Path(jp))
        os.environ["JUPYTER_PATH"] = os.pathsep.join(
            [jp] + [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep) if p]
        )
        os.environ.setdefault("MPLBACKEND", "Agg")
        for p in notebooks:
            rel = p.resolve().relative_to(ROOT) if p.resolve().is_relative_to(ROOT) else p
            nb = nbformat.read(p, as_version=4)
            n_out = stored_outputs(nb)
            if n_out:
                msg = (
                    f"{rel}: stored with outputs in {n_out} code cell(s); notebooks are kept "
                    f"without outputs (python scripts/run_notebooks.py --strip {rel})"
                )
                print(f"FAIL {msg}")
                failures.append(msg)
                continue
            t0 = time.perf_counter()
            ok, msg = run_one(p, args.timeout, args.startup_timeout)
            dt = time.perf_counter() - t0
            print(f"{'ok  ' if ok else 'FAIL'} {rel} ({dt:.1f} s)", flush=True)
            if not ok:
                print(msg, flush=True)
                failures.append(f"{rel}: {msg.splitlines()[0] if msg else 'failed'}")

    print(f"run_notebooks: {len(notebooks) - len(failures)} passed, {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
