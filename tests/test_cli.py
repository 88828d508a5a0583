"""Tests of the ``mentaltrack`` command line (``mentaltrack.cli``).

Bad arguments must give one line on stderr and exit code 2 before any work,
with nothing written; ``--help`` must not import the heavy libraries; a run
must write the documented outputs and a rerun must reuse every finished run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mentaltrack import cli
from mentaltrack.tasks.config import TRACKER_NAMES
from mentaltrack.tasks.registry import EXTRA_TRACKER_NAMES

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("torch", "casadi", "control", "filterpy", "matplotlib", "joblib", "scipy", "tqdm")


def _python(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=kw.get("cwd", ROOT), timeout=120)


def test_help_imports_nothing_heavy():
    code = (
        "import sys\n"
        "from mentaltrack.cli import main\n"
        "for argv in (['--help'], ['reproduce', '--help'], ['variants', '--help'],\n"
        "             ['occlusion', '--help']):\n"
        "    assert main(argv) == 0\n"
        f"heavy = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    proc = _python("-c", code)
    assert proc.returncode == 0, proc.stderr
    assert "HEAVY []" in proc.stdout
    assert "--trackers" in proc.stdout and "--quick" in proc.stdout and "--out" in proc.stdout


def test_module_entry_point_runs():
    proc = _python("-m", "mentaltrack.cli", "--help")
    assert proc.returncode == 0 and "reproduce" in proc.stdout


def test_default_trackers_are_the_librarys():
    assert cli._DEFAULT_TRACKERS.split(",") == list(TRACKER_NAMES)
    args = cli.build_parser().parse_args(["reproduce", "--out", "x"])
    assert args.trackers.split(",") == list(TRACKER_NAMES) and args.runs is None
    assert args.progress and args.seed == 0 and not args.quick


def _bad_cases(tmp_path):
    afile = tmp_path / "a-file"
    afile.write_text("x")
    out = str(tmp_path / "out")
    return [
        ["reproduce", "--out", out, "--trackers", "learned,nope"],
        ["reproduce", "--out", out, "--trackers", "ekf,,mpc"],
        ["reproduce", "--out", out, "--trackers", "ekf,ekf"],
        ["reproduce", "--out", out, "--runs", "0"],
        ["reproduce", "--out", out, "--runs", "-3"],
        ["reproduce", "--out", out, "--runs", "two"],
        ["reproduce", "--out", out, "--seed", "-1"],
        ["reproduce", "--out", out, "--jobs", "0"],
        ["reproduce", "--out", out, "--backend", "mpi"],
        ["reproduce", "--out", out, "--scheduler", "tcp://127.0.0.1:1"],
        ["reproduce", "--out", str(afile)],
        ["reproduce", "--out", str(afile / "sub")],
        ["reproduce", "--out", "/proc/mentaltrack-out"],
        ["reproduce"],
        ["variants", "--out", out, "--runs", "0"],
        ["frobnicate"],
        [],
    ]


def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys):
    for argv in _bad_cases(tmp_path):
        before = sorted(p.name for p in tmp_path.iterdir())
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, (argv, err)
        assert "error" in err
        assert sorted(p.name for p in tmp_path.iterdir()) == before, argv


def test_bad_arguments_name_the_problem(tmp_path, capsys):
    out = str(tmp_path / "o")
    for argv, words in [
        (["reproduce", "--out", out, "--trackers", "nope"], ["--trackers", "'nope'", "learned"]),
        (["reproduce", "--out", out, "--runs", "0"], ["--runs", ">= 1", "0"]),
        (["reproduce", "--out", "/proc/x/y"], ["--out", "/proc/x/y", "writable"]),
    ]:
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        for w in words:
            assert w in err, (w, err)


def test_bad_arguments_from_the_shell_exit_2(tmp_path):
    proc = _python("-m", "mentaltrack.cli", "reproduce", "--out", str(tmp_path / "o"),
                   "--trackers", "nope")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert proc.stdout == "" and not (tmp_path / "o").exists()


def test_reproduce_writes_the_outputs_and_a_rerun_reuses_every_run(tmp_path, capsys):
    out = tmp_path / "res"
    argv = ["reproduce", "--out", str(out), "--trackers", "ekf,servo", "--quick", "--jobs", "1",
            "--no-progress", "--seed", "3"]
    assert cli.main(argv) == 0
    first = capsys.readouterr().out
    assert "12 of 12 runs computed" in first and "ekf" in first
    for name in ("summary.json", "choices.csv", "figure5.png", "figure6.png", "figure7.png",
                 "trackers.png"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["seed"] == 3 and summary["config"]["runs"] == 2
    assert summary["config"]["trackers"] == ["ekf", "servo"]
    csv_before = (out / "choices.csv").read_bytes()
    assert cli.main(argv) == 0
    assert "0 of 12 runs computed" in capsys.readouterr().out
    assert (out / "choices.csv").read_bytes() == csv_before
    # --runs 3 reuses the two finished runs of each (tracker, stage)
    assert cli.main(argv + ["--runs", "3"]) == 0
    assert "6 of 18 runs computed" in capsys.readouterr().out


def test_interrupt_exits_130_with_a_resume_hint(tmp_path, capsys, monkeypatch):
    import mentaltrack.tasks.reproduction as reproduction

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(reproduction, "reproduce", interrupted)
    code = cli.main(["reproduce", "--out", str(tmp_path), "--trackers", "ekf", "--no-progress"])
    assert code == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "rerun" in err


def test_variants_command(tmp_path, capsys):
    out = tmp_path / "var"
    argv = ["variants", "--out", str(out), "--trackers", "servo", "--quick", "--runs", "1",
            "--jobs", "1", "--no-progress"]
    assert cli.main(argv) == 0
    data = json.loads((out / "variants.json").read_text())
    fams = {r["family"] for r in data["rows"]}
    assert fams == {"locomotion", "landmark"}  # servo does not learn: no curriculum
    assert (out / "variants.png").read_bytes()[:4] == b"\x89PNG"
    assert "variants.json" in capsys.readouterr().out


def test_extra_tracker_names_are_accepted():
    assert "servo" in EXTRA_TRACKER_NAMES
    args = cli.build_parser().parse_args(["reproduce", "--out", "x", "--trackers", "servo"])
    assert cli._check_args(args)["trackers"] == ("servo",)


def test_reproduce_runs_the_ukf_by_name(tmp_path, capsys):
    out = tmp_path / "ukf"
    argv = ["reproduce", "--out", str(out), "--trackers", "ukf", "--quick", "--jobs", "1",
            "--no-progress"]
    assert "ukf" in EXTRA_TRACKER_NAMES
    assert cli.main(argv) == 0
    assert "ukf" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    stages = summary["trackers"]["ukf"]
    # dead reckoning with the efference copy: allocentric in stage 3, egocentric before
    assert stages["stage3"]["correct"] > summary["egocentric_rate_geometry"] + 0.4
    assert stages["stage1"]["agree_egocentric"] == 1.0


def test_offered_backends_support_the_sweeps_result_generator(tmp_path):
    """joblib's multiprocessing and Ray backends refuse ``return_as="generator_unordered"``.

    The sweep asks for it, so the CLI does not offer them; when joblib lifts the
    restriction this test fails, and the backends can be offered again.
    """
    import joblib

    assert set(cli._BACKENDS) == {"loky", "threading", "dask"}
    for backend in ("loky", "threading"):
        with joblib.parallel_config(backend=backend):
            joblib.Parallel(n_jobs=2, return_as="generator_unordered")
    with joblib.parallel_config(backend="multiprocessing"):
        with pytest.raises(ValueError, match="does not support return_as"):
            joblib.Parallel(n_jobs=2, return_as="generator_unordered")
    for refused in ("ray", "multiprocessing"):
        proc = _python("-m", "mentaltrack.cli", "reproduce", "--out", str(tmp_path / refused),
                       "--backend", refused)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
        assert "invalid choice" in proc.stderr and not (tmp_path / refused).exists()
