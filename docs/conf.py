"""Sphinx configuration for the mentaltrack documentation.

Build (what ``./scripts/test`` runs)::

    sphinx-build -E -W --keep-going -b html docs docs/_build/html

Pages are MyST Markdown (``.md``) or notebooks (``.ipynb``), both read by
myst-nb. Docstrings are numpydoc.

**Execution.** Every page with code cells -- the user guide, each derivation
page and each analysis notebook -- is *executed during the build*
(``nb_execution_mode = "force"``), and an exception in any cell stops the build
(``nb_execution_raise_on_error = True``): the derivation pages' checks compare
the formulas with the code, so a disagreement breaks the docs. The analysis
notebooks live in the repository's ``notebooks/`` folder, stored without
outputs; at every build they are mirrored into ``docs/notebooks/`` (generated,
git-ignored) and executed there with the small parameters of their first cell.
This build is the one place they are executed in CI
(``scripts/test``'s notebook step then only checks that they are stored without
outputs); ``scripts/run_notebooks.py`` executes them without building the docs.

Cells run in a kernel of the interpreter running Sphinx (a kernelspec written
to a temporary folder put first on ``JUPYTER_PATH``, as
``scripts/run_notebooks.py`` does), in a temporary working directory, with the
inline matplotlib backend and one BLAS thread. The kernel's environment names a
fresh folder of run records, ``MENTALTRACK_NOTEBOOK_RUNS``, through which the
notebooks of one build share the experiment they all run (see
``_NOTEBOOK_RUNS``).
"""

from __future__ import annotations

import atexit
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import mentaltrack

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent

# -- Project -----------------------------------------------------------------
project = "mentaltrack"
author = "mentaltrack developers"
copyright = "2026, mentaltrack developers"
release = mentaltrack.__version__
version = ".".join(release.split(".")[:2])

# -- General -----------------------------------------------------------------
extensions = [
    "myst_nb",  # MyST Markdown and notebooks (includes myst_parser)
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
templates_path = ["_templates"]
exclude_patterns = ["_build", "**.ipynb_checkpoints", "Thumbs.db", ".DS_Store"]
root_doc = "index"
# Every cross-reference must resolve: with -W a broken {func}/{class}/{meth} fails
# the build. Short names in docstrings (``:func:`run_experiment``` written inside
# mentaltrack.tasks.experiment, documented here as mentaltrack.tasks.run_experiment)
# are resolved by _resolve_short_names below; names of other libraries are not
# linked (no intersphinx, no network).
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|scipy|torch|casadi|control|filterpy|joblib|matplotlib|tqdm|dask)(\..*)?"),
    # NumPy names written without their module in docstrings
    (r"py:.*", r"(SeedSequence|Generator|ndarray)(\..*)?"),
]

# No network at build time: intersphinx stays off.

# -- MyST / myst-nb ----------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
nb_execution_mode = "force"  # execute every page with code cells, at every build
nb_execution_raise_on_error = True  # a failing check or notebook cell fails the build
nb_execution_show_tb = True  # ... with its traceback in the log
nb_execution_timeout = 600  # per cell, s
nb_execution_in_temp = True  # files written by a cell land in a temporary folder
nb_merge_streams = True
nb_output_stderr = "remove-warn"  # stderr would be noise (warnings go to the log)


# -- The kernel: this interpreter, inline figures ------------------------------
def _temporary_dir(prefix: str) -> Path:
    """A fresh folder, removed when the build ends."""
    where = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, where, ignore_errors=True)
    return where


#: Run records shared by the notebooks of *this* build: notebooks 03-05 run the same
#: experiment configuration, and run_experiment reuses records by configuration key
#: (bit-identical results), so the second and third notebook load what the first
#: computed. A fresh folder per build: nothing stale survives a change of the code.
_NOTEBOOK_RUNS = _temporary_dir("mentaltrack-docs-runs-")


def _kernelspec_dir() -> str:
    """A folder holding a ``python3`` kernelspec that starts *this* interpreter."""
    where = _temporary_dir("mentaltrack-docs-kernels-")
    spec_dir = where / "kernels" / "python3"
    spec_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (mentaltrack docs)",
        "language": "python",
        "env": {
            "MPLBACKEND": "module://matplotlib_inline.backend_inline",
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
            "MKL_NUM_THREADS": os.environ.get("MKL_NUM_THREADS", "1"),
            "MENTALTRACK_NOTEBOOK_RUNS": str(_NOTEBOOK_RUNS),
        },
        "metadata": {"debugger": False},
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec, indent=1))
    return str(where)


os.environ["JUPYTER_PATH"] = os.pathsep.join(
    [_kernelspec_dir()] + [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep) if p]
)

# -- autodoc / autosummary / numpydoc ------------------------------------------
autosummary_generate = True
autodoc_typehints = "none"  # types are written in the numpydoc sections
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

# -- HTML --------------------------------------------------------------------
html_theme = "sphinx_book_theme"
html_title = f"mentaltrack {release}"
html_static_path: list[str] = []
html_theme_options = {
    "show_toc_level": 2,
    "use_download_button": False,
    "use_fullscreen_button": False,
}


# -- Notebooks: mirror ../notebooks into docs/notebooks/ ------------------------
def _write_if_changed(path: Path, data: bytes) -> None:
    if not path.exists() or path.read_bytes() != data:
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)


def _mirror_notebooks() -> None:
    src = ROOT / "notebooks"
    dst = DOCS / "notebooks"
    dst.mkdir(exist_ok=True)
    notebooks = sorted(p for p in src.glob("*.ipynb")) if src.is_dir() else []
    keep = {"index.md"} | {p.name for p in notebooks}
    for old in dst.iterdir():
        if old.name not in keep:
            if old.is_dir():
                shutil.rmtree(old)
            else:
                old.unlink()
    for nb in notebooks:
        _write_if_changed(dst / nb.name, nb.read_bytes())
    lines = [
        "# Notebooks",
        "",
        "<!-- Generated by docs/conf.py from the repository's notebooks/ folder; do not edit. -->",
        "",
        "The analysis notebooks of the repository's `notebooks/` folder, executed while",
        "this documentation was built, with the small run counts of their first cell",
        "(`RUNS`, `QUICK`). They are stored without outputs; to run them at full size,",
        "open them with the project's `.venv` as kernel and change that cell.",
        "",
    ]
    if notebooks:
        lines += ["```{toctree}", ":maxdepth: 1", ""]
        lines += [nb.stem for nb in notebooks]
        lines += ["```", ""]
    else:
        lines += ["No notebook has been written yet.", ""]
    _write_if_changed(dst / "index.md", "\n".join(lines).encode())


_mirror_notebooks()


# -- Cross-references by short name ----------------------------------------------
def _resolve_short_names(app, env, node, contnode):  # noqa: ANN001 - Sphinx event signature
    """Resolve a Python reference that names a documented object by a shorter path.

    The API reference documents most objects under their subpackage
    (``mentaltrack.tasks.run_experiment``), while docstrings name them from their
    own module (``run_experiment``, ``ExperimentConfig.locomotion``,
    ``mentaltrack.tasks.scoring.choose``). A reference that Sphinx could not
    resolve is matched to the documented object whose full name ends with the
    longest tail of the target (preferring the module the reference is written
    in); an attribute that is not documented on its own (a dataclass field)
    links to its class. A private name (``_helper``) is shown unlinked.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "").lstrip("~.")
    if not target:
        return None
    if any(part.startswith("_") for part in target.split(".")):
        return contnode
    objects = env.get_domain("py").objects
    module = node.get("py:module") or ""
    parts = target.split(".")
    # tails of the full name (at least two components), then the owner of an
    # undocumented attribute, then the bare last name
    tails = [".".join(parts[i:]) for i in range(len(parts) - 1)]
    tails += [".".join(parts[i:-1]) for i in range(len(parts) - 1)]
    tails += [parts[-1]]

    def closeness(name: str) -> tuple[int, int]:
        common = 0
        for a, b in zip(name.split("."), module.split("."), strict=False):
            if a != b:
                break
            common += 1
        return (-common, len(name))

    for tail in tails:
        hits = [n for n in objects if n == tail or n.endswith("." + tail)]
        if hits:
            from sphinx.util.nodes import make_refnode

            best = min(hits, key=closeness)  # nearest the referring module
            entry = objects[best]
            return make_refnode(
                app.builder, node["refdoc"], entry.docname, entry.node_id, contnode, best
            )
    return None


def _log_cell_errors() -> None:
    """Print a failing cell's traceback before myst-nb stops the build.

    With ``nb_execution_raise_on_error`` myst-nb raises an ``ExecutionError``
    that names only the page; the cell's traceback (the failed check's message)
    would be left in Sphinx's crash file. This wraps myst-nb's executor so that
    the traceback is written to the build log first.
    """
    try:
        from myst_nb.core.execute import direct
    except ImportError:  # another myst-nb layout: keep its own behaviour
        return
    run = getattr(direct, "single_nb_execution", None)
    if run is None or getattr(run, "_mentaltrack_wrapped", False):
        return

    def logged(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        result = run(*args, **kwargs)
        if getattr(result, "err", None) is not None:
            sys.stderr.write(f"\nmyst-nb: a cell failed:\n{result.exc_string}\n")
        return result

    logged._mentaltrack_wrapped = True  # type: ignore[attr-defined]
    direct.single_nb_execution = logged


def setup(app):  # noqa: ANN001, ANN201 - Sphinx hook
    """Register the short-name resolver and the cell-error log."""
    app.connect("missing-reference", _resolve_short_names)
    _log_cell_errors()
    return {"parallel_read_safe": True, "parallel_write_safe": True}
