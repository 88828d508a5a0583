"""Every sentence of the README's long-occlusion section comes from the runs it reports.

``scripts/refresh_occlusion.py`` renders the section (between the markers
``<!-- occlusion:begin -->`` and ``<!-- occlusion:end -->``) from the
``occlusion.json`` of each run, committed in ``docs/results/<run>/``. The
README must be exactly that rendering, and the files must be runs of the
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
    spec = importlib.util.spec_from_file_location("refresh_occlusion",
                                                  ROOT / "scripts" / "refresh_occlusion.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_occlusion_section_is_the_rendering_of_the_committed_runs():
    rr = _script()
    section = rr.readme_section((ROOT / "README.md").read_text())
    assert section == rr.render(rr.load()), (
        "README occlusion section is stale or edited by hand: "
        "python scripts/refresh_occlusion.py --render")


def test_every_number_of_the_section_is_in_the_rendering_of_the_runs():
    rr = _script()
    section = rr.readme_section((ROOT / "README.md").read_text())
    numbers = re.findall(r"\d+(?:\.\d+)?", section)
    assert len(numbers) > 80
    assert numbers == re.findall(r"\d+(?:\.\d+)?", rr.render(rr.load()))


@pytest.mark.parametrize("name", list(_script().RUNS))
def test_the_committed_runs_are_the_configurations_named(name):
    rr = _script()
    data = json.loads((rr.RESULTS / name / "occlusion.json").read_text())
    config = dict(data["config"])
    loops = config.pop("occlusion_loops")
    key = config.pop("occlusion_key")
    expected = rr.config_for(name)
    assert config == expected.to_dict(), (
        f"docs/results/{name} was run with another configuration than today's defaults: "
        "python scripts/refresh_occlusion.py")
    from mentaltrack.tasks.occlusion import DEFAULT_LOOPS, occlusion_key

    assert data["loops"] == list(DEFAULT_LOOPS) and loops == max(DEFAULT_LOOPS)
    assert config["tracker_options"] == {}  # the memories ran on their defaults, as rendered
    assert key == occlusion_key(expected, loops)


def test_the_rendering_follows_the_numbers_not_a_text():
    """Change a committed number: the sentence that states it changes with it."""
    rr = _script()
    runs = rr.load()
    text = rr.render(runs)
    runs["occlusion"]["trackers"]["learned-rollout"]["correct_unoccluded"]["mean"][0] = 0.97
    changed = rr.render(runs)
    assert changed != text and "97% (learned-rollout)" in changed
    assert "learned-rollout reaches the 95% target" in changed
