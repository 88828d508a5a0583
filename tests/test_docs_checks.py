"""The documentation's contract, checked without building it.

The Sphinx build (``./scripts/test``'s docs step) executes every page and
fails on a broken check; these tests keep the pieces that make that meaningful
from eroding, in a second or two:

- every derivation page is in the derivations' table of contents, is executed
  (a kernelspec in its front matter), carries at least one code cell with an
  ``assert`` (a check against the code), and cross-references the library
  objects it derives; every ``{func}``/``{class}``/``{meth}``/``{attr}``
  target written with its full ``mentaltrack.`` path names a real object;
- the API reference (``docs/api.md``) lists every public function and class of
  every public module of the library;
- the analysis notebooks are the six expected ones, stored without outputs,
  with their parameters (plain assignments of literals) in a first code cell
  tagged ``parameters``;
- ``docs/conf.py`` executes pages and fails the build on a cell error.

The last tests feed the checkers deliberately bad input, so this file can fail.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import json
import pkgutil
import re
from pathlib import Path
from typing import Any

import pytest

import mentaltrack

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
DERIVATIONS = DOCS / "derivations"
NOTEBOOKS = ROOT / "notebooks"
EXPECTED_NOTEBOOKS = (
    "01_model_and_sensors",
    "02_learning_to_track",
    "03_three_cups",
    "04_trackers_compared",
    "05_beyond_the_paper",
    "06_development",
    "07_long_occlusion",
)
ROLE = re.compile(r"\{(func|class|meth|attr|data|mod)\}`([^`]+)`")
CODE_CELL = re.compile(r"^```\{code-cell\}[^\n]*\n(.*?)^```", re.S | re.M)


# ------------------------------------------------------------------ helpers
def _front_matter(text: str) -> str:
    if not text.startswith("---\n"):
        return ""
    end = text.find("\n---", 4)
    return text[4:end] if end > 0 else ""


def _toctree_entries(index_text: str) -> list[str]:
    blocks = re.findall(r"```\{toctree\}\n(.*?)```", index_text, re.S)
    out = []
    for block in blocks:
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith(":"):
                out.append(line)
    return out


def _role_target(raw: str) -> str:
    """``"title <target>"`` or ``"~target"`` -> ``"target"``."""
    m = re.search(r"<([^>]+)>$", raw)
    target = m.group(1) if m else raw
    return target.lstrip("~.!").strip()


def _resolve(dotted: str) -> Any:
    """The object named by a full dotted path (module, then attributes)."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


def page_problems(name: str, text: str) -> list[str]:
    """What a derivation page lacks (empty when it is fine)."""
    problems = []
    if "kernelspec" not in _front_matter(text):
        problems.append(f"{name}: no kernelspec in the front matter (the page is not executed)")
    cells = CODE_CELL.findall(text)
    if not any(re.search(r"^\s*assert\b", c, re.M) for c in cells):
        problems.append(f"{name}: no code cell with an assert (no executed check against the code)")
    refs = [_role_target(t) for _, t in ROLE.findall(text)]
    if not any(r.startswith("mentaltrack.") for r in refs):
        problems.append(f"{name}: cross-references no mentaltrack function or class")
    for r in refs:
        if r.startswith("mentaltrack."):
            try:
                _resolve(r)
            except (ImportError, AttributeError):
                problems.append(f"{name}: reference to {r!r}, which does not exist")
    return problems


def documented_objects(api_text: str) -> set[int]:
    """ids of the objects ``api.md`` documents (autosummary items and auto* directives)."""
    out: set[int] = set()
    module = None
    in_summary = False
    for line in api_text.splitlines():
        stripped = line.strip()
        m = re.match(r"\.\. (?:currentmodule|automodule|py:module):: (\S+)", stripped)
        if m:
            module = m.group(1)
            in_summary = False
            continue
        if stripped.startswith(".. autosummary::"):
            in_summary = True
            continue
        m = re.match(r"\.\. auto(?:class|function|data|exception):: (\S+)", stripped)
        if m:
            in_summary = False
            target = m.group(1)
            full = target if target.startswith("mentaltrack.") else f"{module}.{target}"
            out.add(id(_resolve(full)))
            continue
        if in_summary:
            if not stripped or stripped.startswith(":"):
                continue
            if stripped.startswith("```") or stripped.startswith(".."):
                in_summary = False
                continue
            if line.startswith("   ") and module:
                out.add(id(_resolve(f"{module}.{stripped}")))
    return out


def _own(obj: Any) -> bool:
    return (getattr(obj, "__module__", None) or "").split(".")[0] == "mentaltrack"


def public_api() -> dict[str, Any]:
    """``{"module.name": obj}`` for every public function and class of the library."""
    found = {}
    names = ["mentaltrack"] + [
        m.name for m in pkgutil.walk_packages(mentaltrack.__path__, "mentaltrack.")
    ]
    for modname in names:
        if any(part.startswith("_") for part in modname.split(".")):
            continue
        mod = importlib.import_module(modname)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and _own(obj):
                found[f"{modname}.{name}"] = obj
    return found


def missing_from_api(api_text: str, api: dict[str, Any]) -> list[str]:
    """Public names whose object ``api.md`` does not document under any name."""
    documented = documented_objects(api_text)
    return sorted(name for name, obj in api.items() if id(obj) not in documented)


def notebook_problems(name: str, nb: dict) -> list[str]:
    """What a notebook lacks (empty when it is fine)."""
    problems = []
    cells = nb.get("cells", [])
    code = [c for c in cells if c.get("cell_type") == "code"]
    stored = [c for c in code if c.get("outputs") or c.get("execution_count") is not None]
    if stored:
        problems.append(f"{name}: {len(stored)} code cell(s) stored with outputs")
    if not code:
        return problems + [f"{name}: no code cell"]
    first = next(c for c in cells if c.get("cell_type") == "code")
    if cells.index(first) != 0:
        problems.append(f"{name}: the first cell is not the parameters' code cell")
    if "parameters" not in first.get("metadata", {}).get("tags", []):
        problems.append(f"{name}: the first code cell is not tagged 'parameters'")
    src = "".join(first.get("source", ""))
    try:
        tree = ast.parse(src)
    except SyntaxError as exc:
        return problems + [f"{name}: the parameters cell does not parse ({exc})"]
    if not tree.body:
        problems.append(f"{name}: the parameters cell is empty")
    for stmt in tree.body:
        simple = isinstance(stmt, ast.Assign) and all(isinstance(t, ast.Name) for t in stmt.targets)
        if not simple:
            problems.append(f"{name}: the parameters cell holds more than assignments: "
                            f"{ast.unparse(stmt)[:60]!r}")
            continue
        try:
            ast.literal_eval(stmt.value)
        except ValueError:
            problems.append(f"{name}: parameter {ast.unparse(stmt.targets[0])} is not a literal")
    if not any(c.get("cell_type") == "markdown" for c in cells):
        problems.append(f"{name}: no markdown (a notebook is an analysis, not a script)")
    return problems


# -------------------------------------------------------------------- tests
def derivation_pages() -> list[Path]:
    return sorted(p for p in DERIVATIONS.glob("*.md") if p.name != "index.md")


def test_every_derivation_page_is_in_the_toctree() -> None:
    entries = _toctree_entries((DERIVATIONS / "index.md").read_text())
    pages = [p.stem for p in derivation_pages()]
    assert pages, "docs/derivations/ has no page"
    assert sorted(entries) == sorted(pages), (entries, pages)


REQUIRED_TOPICS = {
    "unicycle": "RobotModel.f",
    "relative_motion": "point_in_next_frame",
    "sensation": "RobotModel.Hx",
    "egocentric": "egocentric_rate",
    "distal_teacher": "DistalTeacher",
    "ekf": "EKFTracker",
    "mpc": "GazeMPC",
}


@pytest.mark.parametrize("stem", sorted(REQUIRED_TOPICS))
def test_required_derivation_page_exists_and_references_its_code(stem: str) -> None:
    path = DERIVATIONS / f"{stem}.md"
    assert path.is_file(), f"missing derivation page {path.relative_to(ROOT)}"
    refs = [_role_target(t) for _, t in ROLE.findall(path.read_text())]
    assert any(r.endswith(REQUIRED_TOPICS[stem]) for r in refs), (stem, refs)


@pytest.mark.parametrize("path", derivation_pages(), ids=lambda p: p.stem)
def test_derivation_page_has_an_executed_check_and_valid_references(path: Path) -> None:
    assert page_problems(path.name, path.read_text()) == []


def test_user_guide_is_executed_and_runs_a_custom_tracker() -> None:
    text = (DOCS / "user_guide.md").read_text()
    assert "kernelspec" in _front_matter(text)
    cells = CODE_CELL.findall(text)
    quick = next(c for c in cells if "mental_tracking_trip" in c)
    lines = [ln for ln in quick.strip().splitlines() if ln.strip()]
    assert len(lines) <= 20, f"the quick start has {len(lines)} lines (at most 20)"
    assert any("TrackerStep(" in c and "mental_tracking_trip" in c for c in cells)
    for heading in ("## Install", "## The two commands", "## Quick start",
                    "## Adding your own tracker", "## Adding your own task or variant"):
        assert heading in text, heading
    assert "./scripts/reproduce" in text and "./scripts/test" in text


def test_api_reference_lists_every_public_function_and_class() -> None:
    missing = missing_from_api((DOCS / "api.md").read_text(), public_api())
    assert missing == [], f"not in docs/api.md: {missing}"


def test_notebooks_are_the_expected_ones() -> None:
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(EXPECTED_NOTEBOOKS)


@pytest.mark.parametrize("stem", EXPECTED_NOTEBOOKS)
def test_notebook_stored_without_outputs_with_parameters_first(stem: str) -> None:
    path = NOTEBOOKS / f"{stem}.ipynb"
    if not path.exists():
        pytest.fail(f"missing notebook {path.relative_to(ROOT)}")
    assert notebook_problems(path.name, json.loads(path.read_text())) == []


def test_conf_executes_pages_and_fails_on_errors() -> None:
    tree = ast.parse((DOCS / "conf.py").read_text())
    values = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
            target = stmt.targets[0]
            if isinstance(target, ast.Name):
                try:
                    values[target.id] = ast.literal_eval(stmt.value)
                except ValueError:
                    pass
    assert values.get("nb_execution_mode") in ("force", "cache", "auto")
    assert values.get("nb_execution_raise_on_error") is True
    assert values.get("nb_execution_allow_errors", False) is False
    assert values.get("nitpicky") is True


# ------------------------------------------------- the checkers can fail
def test_page_checker_rejects_a_page_without_checks_or_with_a_stale_reference() -> None:
    bad = "# A page\n\nSee {func}`mentaltrack.dynamics.no_such_function`.\n"
    problems = page_problems("bad.md", bad)
    assert any("kernelspec" in p for p in problems)
    assert any("no code cell with an assert" in p for p in problems)
    assert any("does not exist" in p for p in problems)
    good = ("---\nkernelspec:\n  name: python3\n---\n# Ok\n{func}`mentaltrack.dynamics.stage`\n"
            "```{code-cell} ipython3\nassert 1 + 1 == 2\n```\n")
    assert page_problems("good.md", good) == []


def test_api_checker_reports_a_missing_name() -> None:
    from mentaltrack.dynamics import RobotModel, stage

    api = {"mentaltrack.dynamics.stage": stage, "mentaltrack.dynamics.RobotModel": RobotModel}
    text = ("```{eval-rst}\n.. currentmodule:: mentaltrack.dynamics\n\n.. autosummary::\n"
            "   :toctree: api/generated\n\n   RobotModel\n```\n")
    assert missing_from_api(text, api) == ["mentaltrack.dynamics.stage"]
    text2 = text + "```{eval-rst}\n.. autofunction:: mentaltrack.dynamics.stage\n```\n"
    assert missing_from_api(text2, api) == []


def test_notebook_checker_rejects_outputs_and_code_in_the_parameters_cell() -> None:
    nb = {"cells": [
        {"cell_type": "code", "metadata": {}, "source": "import numpy\nRUNS = 2\n",
         "outputs": [{"output_type": "stream", "text": "x"}], "execution_count": 1},
        {"cell_type": "markdown", "metadata": {}, "source": "# title"},
    ]}
    problems = notebook_problems("bad.ipynb", nb)
    assert any("stored with outputs" in p for p in problems)
    assert any("tagged 'parameters'" in p for p in problems)
    assert any("more than assignments" in p for p in problems)
    nb["cells"][0] = {"cell_type": "code", "metadata": {"tags": ["parameters"]},
                      "source": "RUNS = 2\nQUICK = True\n", "outputs": [], "execution_count": None}
    assert notebook_problems("good.ipynb", nb) == []
