"""``mentaltrack develop`` from the command line (issue 10).

``develop --quick`` is the CI run of the command: it must write the four
documented outputs with their manifest, and a rerun must reuse every unit and
write the same bytes. Bad arguments exit 2 with one line, before anything is
written; ``--help`` imports nothing heavy.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from mentaltrack import cli
from mentaltrack.tasks.development import DEVELOPMENT_CONDITIONS, DevelopmentConfig
from mentaltrack.tasks.store import Store

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("torch", "casadi", "control", "filterpy", "matplotlib", "joblib", "scipy", "tqdm")


def test_the_command_lists_the_librarys_conditions():
    assert cli._CONDITIONS == DEVELOPMENT_CONDITIONS
    args = cli.build_parser().parse_args(["develop", "--out", "x"])
    assert args.conditions.split(",") == list(DEVELOPMENT_CONDITIONS)
    assert args.runs is None and args.seed == 0 and args.preset == "paper" and args.progress


def test_develop_help_imports_nothing_heavy():
    code = ("import sys\nfrom mentaltrack.cli import main\n"
            "assert main(['develop', '--help']) == 0\n"
            f"print('HEAVY', [m for m in {HEAVY!r} if m in sys.modules])\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "HEAVY []" in proc.stdout and "--conditions" in proc.stdout


def test_develop_quick_writes_the_outputs_and_a_rerun_reuses_every_unit(tmp_path, capsys):
    out = tmp_path / "dev"
    argv = ["develop", "--out", str(out), "--quick", "--no-progress"]
    assert cli.main(argv) == 0
    first = capsys.readouterr().out
    assert "12 of 12 (condition, run) units computed" in first
    for name in DEVELOPMENT_CONDITIONS:
        assert name in first
    names = ("development.json", "development.csv", "development.png", "conditions.png")
    for name in names:
        assert (out / name).is_file(), name
    with Store.open(out) as store:
        assert store.verify_outputs("develop") == ()
    data = json.loads((out / "development.json").read_text())
    assert DevelopmentConfig.from_dict(data["config"]) == DevelopmentConfig.quick()
    assert set(data["conditions"]) == set(DEVELOPMENT_CONDITIONS)  # (keys sorted in the file)
    assert len(data["checkpoints"]) == 8 and data["checkpoints"][0] == 0
    before = {n: (out / n).read_bytes() for n in names if n != "development.json"}
    assert cli.main(argv) == 0
    assert "0 of 12 (condition, run) units computed" in capsys.readouterr().out
    assert {n: (out / n).read_bytes() for n in before} == before
    again = json.loads((out / "development.json").read_text())
    data.pop("seconds"), again.pop("seconds")
    assert again == data
    # one condition more runs: the finished units are kept
    assert cli.main(argv + ["--runs", "3", "--conditions", "staged"]) == 0
    assert "1 of 3 (condition, run) units computed" in capsys.readouterr().out


def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys):
    afile = tmp_path / "a-file"
    afile.write_text("x")
    out = str(tmp_path / "out")
    cases = [
        (["develop", "--out", out, "--conditions", "staged,crawling"], ["--conditions",
                                                                        "'crawling'"]),
        (["develop", "--out", out, "--conditions", "staged,,gradual"], ["--conditions", "empty"]),
        (["develop", "--out", out, "--conditions", "staged,staged"], ["--conditions", "repeated"]),
        (["develop", "--out", out, "--runs", "0"], ["--runs", ">= 1"]),
        (["develop", "--out", out, "--runs", "ten"], ["--runs"]),
        (["develop", "--out", out, "--runs", "1000000000000"], ["--runs", "at most"]),
        (["develop", "--out", out, "--seed", "-2"], ["--seed"]),
        (["develop", "--out", out, "--jobs", "0"], ["--jobs"]),
        (["develop", "--out", out, "--backend", "mpi"], ["--backend"]),
        (["develop", "--out", out, "--preset", "mine"], ["--preset"]),
        (["develop", "--out", out, "--scheduler", "tcp://127.0.0.1:1"], ["--scheduler"]),
        (["develop", "--out", str(afile)], ["--out", "a-file"]),
        (["develop", "--out", str(afile / "sub")], ["--out"]),
        (["develop", "--out", ""], ["--out"]),
        (["develop"], ["--out"]),
    ]
    for argv, words in cases:
        before = sorted(p.name for p in tmp_path.iterdir())
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, (argv, err)
        assert err.startswith("mentaltrack develop: error:") or "error:" in err, err
        for w in words:
            assert w in err, (argv, w, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == before, argv


def test_an_interrupted_develop_says_where_its_units_are(tmp_path, capsys, monkeypatch):
    import mentaltrack.tasks.development as development

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(development, "develop", interrupted)
    assert cli.main(["develop", "--out", str(tmp_path), "--quick", "--no-progress"]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and os.path.join(str(tmp_path), "development") in err
