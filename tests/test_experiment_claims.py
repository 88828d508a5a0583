"""The paper's result with the library's trackers, at the default configuration.

The classical references (EKF dead reckoning, MPC) must search egocentrically
without an efference copy (stages 1-2) and allocentrically with one (stage 3),
over the default 10 runs. The learned tracker's check needs its training and
is marked slow. :func:`paper_claims` itself is checked on made-up summaries.
"""

from __future__ import annotations

import pytest

from mentaltrack.tasks.config import ExperimentConfig
from mentaltrack.tasks.experiment import run_experiment
from mentaltrack.tasks.scoring import paper_claims


def _summary(correct3=0.97, ego12=0.9, correct12=0.35, name="ekf"):
    stage12 = {"agree_egocentric": ego12, "correct": correct12}
    return {
        "egocentric_rate_geometry": 0.35,
        "trackers": {name: {"stage1": stage12, "stage2": stage12,
                            "stage3": {"correct": correct3, "agree_egocentric": 0.3}}},
    }


def test_claims_pass_and_fail_where_they_should():
    assert all(c.ok for c in paper_claims(_summary()))
    assert [c.ok for c in paper_claims(_summary(correct3=0.94))] == [True] * 4 + [False]
    assert paper_claims(_summary(correct3=0.80, name="learned"))[-1].ok
    assert not paper_claims(_summary(correct3=0.74, name="learned"))[-1].ok
    bad = paper_claims(_summary(ego12=0.84, correct12=0.46))
    assert [c.ok for c in bad] == [False, False, False, False, True]
    assert paper_claims(_summary(correct12=0.25))[1].ok  # within 10 points, inclusive
    with pytest.raises(TypeError, match="summary"):
        paper_claims({"x": 1})


@pytest.mark.parametrize("tracker", ["ekf", "mpc"])
def test_classical_trackers_reproduce_the_paper_at_the_defaults(tracker):
    cfg = ExperimentConfig(trackers=(tracker,))
    res = run_experiment(cfg, n_jobs=1)
    claims = paper_claims(res.summary_dict())
    assert len(claims) == 5
    assert all(c.ok for c in claims), [c for c in claims if not c.ok]


@pytest.mark.slow
def test_learned_tracker_reproduces_the_paper_with_the_librarys_scripted_loop():
    """The library's choices on recorded experience show the paper's pattern.

    The default (online, the paper's preset) does not, and the README says so with
    its numbers (tests/test_readme_results.py keeps those numbers measured).
    """
    import importlib.util

    from mentaltrack.tasks.registry import tracker_specs

    if importlib.util.find_spec("mentaltrack.trackers.learned") is None:
        pytest.skip("the learned tracker is not available")
    assert tracker_specs()["learned"].train is not None
    res = run_experiment(ExperimentConfig(trackers=("learned",), learning="scripted",
                                          preset="library"))
    claims = paper_claims(res.summary_dict())
    assert all(c.ok for c in claims), [c for c in claims if not c.ok]
    # and it is the library's loop of before online learning, choice for choice
    from pathlib import Path

    lines = (Path(__file__).parent / "data" / "learned_choices_before_online.txt").read_text()
    before = {(int(k), int(r)): c for k, r, c in
              (ln.split() for ln in lines.splitlines() if not ln.startswith("#"))}
    assert len(before) == 30
    for (k, r), chosen in before.items():
        assert "".join(map(str, res.record("learned", k, r).chosen)) == chosen, (k, r)
