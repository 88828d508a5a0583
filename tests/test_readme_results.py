"""Every sentence of the README's results section comes from the runs it reports.

``scripts/refresh_results.py`` renders the section (between the markers
``<!-- results:begin -->`` and ``<!-- results:end -->``) from the
``summary.json`` of each run, committed in ``docs/results/<run>/``. The README
must be exactly that rendering -- so every number in it is a field of those
files (or computed from them) -- and the files must be runs of the
configurations the section names, with today's defaults.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _script():
    spec = importlib.util.spec_from_file_location("refresh_results",
                                                  ROOT / "scripts" / "refresh_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_results_section_is_the_rendering_of_the_committed_runs():
    rr = _script()
    section = rr.readme_section((ROOT / "README.md").read_text())
    assert section == rr.render(rr.load()), (
        "README results are stale or edited by hand: python scripts/refresh_results.py --render")


def test_every_number_of_the_section_is_in_the_rendering_of_the_runs():
    """Belt and braces: the numbers, one by one, against the same rendering."""
    rr = _script()
    section = rr.readme_section((ROOT / "README.md").read_text())
    numbers = re.findall(r"\d+(?:\.\d+)?(?:e[-+]?\d+)?", section)
    assert len(numbers) > 100
    rendered = re.findall(r"\d+(?:\.\d+)?(?:e[-+]?\d+)?", rr.render(rr.load()))
    assert numbers == rendered


@pytest.mark.parametrize("name", list(_script().RUNS))
def test_the_committed_runs_are_the_configurations_named(name):
    rr = _script()
    summary = json.loads((rr.RESULTS / name / "summary.json").read_text())
    assert summary["config"] == rr.config_for(name).to_dict(), (
        f"docs/results/{name} was run with another configuration than today's defaults: "
        "python scripts/refresh_results.py")


def test_the_crossover_claim_is_measured_not_assumed():
    """Issue 9 item 6: the README said every stage-3 miss sits at a crossover."""
    rr = _script()
    text = rr.render(rr.load())
    assert "remaining stage-3 misses sit at the crossovers" not in text
    s = rr.load()["learned-scripted-library"]["trackers"]["learned"]["stage3"]["misses"]
    assert f"{s['elsewhere']} elsewhere (drift)" in text
