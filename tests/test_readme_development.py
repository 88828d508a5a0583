"""Every sentence of the README's development section comes from the sweeps it reports.

``scripts/refresh_development.py`` renders the section (between the markers
``<!-- development:begin -->`` and ``<!-- development:end -->``) from the
``development.json`` of each sweep, committed in ``docs/results/<sweep>/``
with its ``development.csv``. The README must be exactly that rendering, the
files must be sweeps of the configurations the section names with today's
defaults, and each file's per-run table must give its summary.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _script():
    spec = importlib.util.spec_from_file_location("refresh_development",
                                                  ROOT / "scripts" / "refresh_development.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_development_section_is_the_rendering_of_the_committed_sweeps():
    rd = _script()
    section = rd.readme_section((ROOT / "README.md").read_text())
    assert section == rd.render(rd.load()), (
        "README development section is stale or edited by hand: "
        "python scripts/refresh_development.py --render")


def test_every_number_of_the_section_is_in_the_rendering():
    rd = _script()
    section = rd.readme_section((ROOT / "README.md").read_text())
    numbers = re.findall(r"\d+(?:\.\d+)?", section)
    assert len(numbers) > 60
    assert numbers == re.findall(r"\d+(?:\.\d+)?", rd.render(rd.load()))


def test_the_section_states_each_conditions_transition_point():
    rd = _script()
    d = rd.load()["development"]
    section = rd.readme_section((ROOT / "README.md").read_text())
    for name, c in d["conditions"].items():
        row = next(line for line in section.splitlines() if line.startswith(f"| {name} |"))
        cells = [x.strip() for x in row.strip("|").split("|")]
        assert cells[5] == rd._transition(c) and cells[6] == rd._steps(
            c["transition_pooled_steps"])


@pytest.mark.parametrize("name", _script().SWEEPS)
def test_the_committed_sweeps_are_the_configurations_named(name):
    rd = _script()
    data = rd.load()[name]
    assert data["config"] == rd.config_for(name).to_dict(), (
        f"docs/results/{name} was run with another configuration than today's defaults: "
        "python scripts/refresh_development.py")


@pytest.mark.parametrize("name", _script().SWEEPS)
def test_the_per_run_table_gives_the_summary(name):
    rd = _script()
    data = rd.load()[name]
    rows = list(csv.DictReader(io.StringIO(
        (rd.RESULTS / name / "development.csv").read_text())))
    n = len(data["checkpoints"])
    for cond, c in data["conditions"].items():
        mine = [r for r in rows if r["condition"] == cond]
        assert len(mine) == c["runs"] * n
        for k in range(n):
            at = [r for r in mine if int(r["checkpoint"]) == k]
            assert {int(r["steps"]) for r in at} == {data["checkpoints"][k]}
            for what in ("correct", "agree_egocentric"):
                mean = np.mean([float(r[what]) for r in at])
                assert mean == pytest.approx(c[what]["mean"][k], abs=1e-12), (cond, k, what)
