"""``mentaltrack occlusion`` on the command line.

Bad arguments give one line on stderr and exit code 2 before any work, with
nothing written; a quick run writes the documented outputs and a rerun
reuses every trip; the defaults the help states are the module's.
"""

from __future__ import annotations

import json

import pytest

from mentaltrack import cli
from mentaltrack.tasks.occlusion import DEFAULT_LOOPS, OCCLUSION_TRACKERS


def test_the_defaults_are_the_modules():
    assert cli._OCCLUSION_TRACKERS.split(",") == list(OCCLUSION_TRACKERS)
    assert tuple(int(k) for k in cli._OCCLUSION_LOOPS.split(",")) == DEFAULT_LOOPS
    args = cli.build_parser().parse_args(["occlusion", "--out", "x"])
    assert args.trackers == cli._OCCLUSION_TRACKERS and args.loops is None


@pytest.mark.parametrize("extra,words", [
    (["--loops", "0"], ["--loops", ">= 1"]),
    (["--loops", "1,x"], ["--loops", "'1,x'"]),
    (["--loops", "2,2"], ["--loops", "repeated"]),
    (["--loops", ""], ["--loops"]),
    (["--loops", "500"], ["--loops", "100"]),
    (["--trackers", "elman,nope"], ["--trackers", "'nope'"]),
    (["--trackers", "elman,elman"], ["--trackers", "repeated"]),
    (["--runs", "0"], ["--runs"]),
    (["--jobs", "0"], ["--jobs"]),
])
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, extra, words):
    before = sorted(p.name for p in tmp_path.iterdir())
    assert cli.main(["occlusion", "--out", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "error" in err, err
    for w in words:
        assert w in err, (w, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_a_quick_run_writes_the_outputs_and_a_rerun_reuses_every_trip(tmp_path, capsys):
    out = tmp_path / "occ"
    argv = ["occlusion", "--out", str(out), "--quick", "--no-progress", "--trackers",
            "still,learned-rollout"]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "(6 of 6 trips computed, 0 reused)" in text and "learned-rollout" in text
    data = json.loads((out / "occlusion.json").read_text())
    assert data["loops"] == [1, 2] and set(data["trackers"]) == {"still", "learned-rollout"}
    for name in ("occlusion.csv", "occlusion.png", "occlusion.manifest.json"):
        assert (out / name).is_file()
    assert cli.main(argv) == 0
    assert "(0 of 6 trips computed, 6 reused)" in capsys.readouterr().out


def test_reproduce_runs_the_memory_trackers_by_name(tmp_path, capsys):
    argv = ["reproduce", "--out", str(tmp_path / "r"), "--quick", "--no-progress",
            "--trackers", "learned-rollout,elman,elman-full"]
    assert cli.main(argv) == 0
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert set(summary["trackers"]) == {"learned-rollout", "elman", "elman-full"}
    assert summary["config"]["tracker_options"]["elman"]["stream_steps"] == 600
