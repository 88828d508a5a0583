#!/usr/bin/env python
"""Refresh the README's development section and notebook 06's data, in one command.

The README's section between ``<!-- development:begin -->`` and
``<!-- development:end -->`` is rendered here, every number from the
``development.json`` of the sweeps it reports, kept (with their
``development.csv``) in ``docs/results/<sweep>/``:

``development``
    ``mentaltrack develop`` with its defaults (10 runs, every condition, the
    paper's preset and stop rule);
``development-budget``
    the same with no stop rule (a threshold no squared bearing error reaches,
    1e-12 rad²): every network trains its whole step budget, so the
    trajectories show what more experience teaches.

Usage::

    python scripts/refresh_development.py           # run both, write docs/results/, the README
    python scripts/refresh_development.py --render  # only re-render the README section
    python scripts/refresh_development.py --check   # exit 1 if the README is not the rendering

``--out DIR`` keeps the sweeps' units in ``DIR/<sweep>/`` (a rerun reuses them).
``tests/test_readme_development.py`` renders the section from the committed files
and compares it with the README, so a number can only change with its run.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("refresh_results",
                                               Path(__file__).with_name("refresh_results.py"))
_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_results)  # the README's results section: its helpers serve here too
_pct, _list = _results._pct, _results._list
RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
BEGIN, END = "<!-- development:begin -->", "<!-- development:end -->"
#: A stop threshold no step error reaches (the camera's noise alone gives 2.4e-5 rad²).
NO_STOP = 1e-12
SWEEPS = ("development", "development-budget")


def config_for(name: str):
    """The DevelopmentConfig of one reported sweep."""
    from mentaltrack.tasks.config import ExperimentConfig
    from mentaltrack.tasks.development import DevelopmentConfig

    if name == "development":
        return DevelopmentConfig()
    rule = {"threshold": NO_STOP}
    base = ExperimentConfig(training={"teacher": {"forward_stop": rule, "inverse_stop": rule}})
    return DevelopmentConfig(base=base)


def load() -> dict[str, dict]:
    """The committed ``development.json`` of each sweep."""
    return {name: json.loads((RESULTS / name / "development.json").read_text())
            for name in SWEEPS}


# ------------------------------------------------------------------ rendering
def _ci(block: dict, c: int) -> str:
    return (f"{_pct(block['mean'][c])} [{100 * block['lo'][c]:.0f}–"
            f"{100 * block['hi'][c]:.0f}]")


def _steps(s: float | None) -> str:
    return "never" if s is None else f"{s:,.0f}".replace(",", " ")


def _transition(c: dict) -> str:
    t = c["transition_steps"]
    n = sum(s is not None for s in c["run_transition_steps"])
    if t is None:
        return f"never ({n} of {c['runs']} runs)"
    hi = "never" if t["hi"] is None else _steps(t["hi"])
    return f"{_steps(t['median'])} [{_steps(t['lo'])}–{hi}] ({n} of {c['runs']} runs)"


def _overlap(a: dict, b: dict, c: int) -> bool:
    return a["lo"][c] <= b["hi"][c] and b["lo"][c] <= a["hi"][c]


def render(sweeps: dict[str, dict]) -> str:
    """The README's development section, every number from ``sweeps``."""
    d = sweeps["development"]
    cfg = d["config"]
    base = cfg["base"]
    conds = [n for n in cfg["conditions"] if n in d["conditions"]]
    C = d["conditions"]
    ego = d["egocentric_rate_geometry"]
    ckpt = d["checkpoints"]
    last = len(ckpt) - 1
    lines = [
        BEGIN,
        "## Development over experience: `mentaltrack develop`",
        "",
        f"`mentaltrack develop --out DIR` trains the learned tracker online under each "
        f"condition and, at {len(ckpt)} checkpoints of experience (0, the untrained networks, "
        f"then log-spaced from {_steps(ckpt[1])} to the staged curriculum's budget, "
        f"{_steps(ckpt[-1])} world steps), gives a frozen copy of its networks the standard "
        f"test (stage 3: it moves itself, no vision). Default run: {base['runs']} runs per "
        f"condition, seed {base['seed']}, `--preset {base['preset']}` with the paper's stop "
        f"rule; {d['seconds']:.0f} s on this machine's 2 cores, shared with other work. "
        "Conditions: `active`/`passive` locomotion during training x `tracking`/`still` gaze "
        "during the moves (after Acredolo, Adams & Goodwyn 1984; one training, body and head "
        "serving the gaze), `gradual` (the body's share of the gaze and self-produced "
        f"locomotion grow along logistic curves, half grown at "
        f"{_steps(cfg['maturation']['body_midpoint'])} and "
        f"{_steps(cfg['maturation']['self_midpoint'])} steps) and `staged` (the paper's "
        "curriculum). Correct: the target chosen, over the 20 locations and the runs, with its "
        "95% interval. Transition point: the first checkpoint from which a run's correct rate "
        f"stays above the egocentric rule's {_pct(ego)} with its interval clear of it -- the "
        "median run [quartiles] (how many runs ever do) -- and pooled over the runs.",
        "",
        "| condition | correct, untrained | correct, end of training | egocentric agreement, "
        "end | learning stopped after (median steps) | transition: median run | pooled |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in conds:
        c = C[n]
        lines.append(
            f"| {n} | {_ci(c['correct'], 0)} | {_ci(c['correct'], last)} | "
            f"{_ci(c['agree_egocentric'], last)} | {_steps(c['experience']['median'])} | "
            f"{_transition(c)} | {_steps(c['transition_pooled_steps'])} |")
    lines.append("")
    made = [n for n in conds if C[n]["transition_pooled_steps"] is not None]
    if made:
        lines.append(f"{_list([f'`{n}`' for n in made])} "
                     f"{'makes' if len(made) == 1 else 'make'} the transition (pooled): at "
                     f"{_list([_steps(C[n]['transition_pooled_steps']) for n in made])} steps.")
    never = [n for n in conds if C[n]["transition_pooled_steps"] is None]
    if never:
        clear = [n for n in never if any(lo > ego for lo in C[n]["correct"]["lo"])]
        stops = [C[n]["experience"]["median"] for n in never]
        lines.append(
            f"{'No condition' if not made else _list([f'`{n}`' for n in never])} "
            f"{'makes' if not made or len(never) == 1 else 'make'} the transition: "
            + ("the lower end of the interval of the correct rate is at or below the egocentric "
               f"rule's {_pct(ego)} at every checkpoint" if not clear else
               f"{_list([f'`{n}`' for n in clear])} clear{'s' if len(clear) == 1 else ''} the "
               f"egocentric rule's {_pct(ego)} at some checkpoint but not for good")
            + f"; learning stops (the stop rule) after a median of {_steps(min(stops))} to "
            f"{_steps(max(stops))} steps.")
    agree = [C[n]["agree_egocentric"]["mean"][last] for n in conds]
    lines.append(
        f"At the end the choices agree with the egocentric prediction at {_pct(min(agree))} to "
        f"{_pct(max(agree))}: neither egocentric (a tracker whose head keeps still relative to "
        "its body agrees at 100%) nor allocentric.")
    acr = [n for n in ("active-tracking", "active-still", "passive-tracking", "passive-still")
           if n in C]
    if len(acr) == 4:
        at, ps = C["active-tracking"]["correct"], C["passive-still"]["correct"]
        same = _overlap(at, ps, last)
        lines.append(
            f"Acredolo et al.'s best condition, `active-tracking`, ends at {_ci(at, last)}, "
            f"their worst, `passive-still`, at {_ci(ps, last)}: the intervals "
            + ("overlap, so the model does not reproduce the advantage of walking while "
               "watching" if same else "do not overlap")
            + " (the four conditions end at "
            f"{_list([_pct(C[n]['correct']['mean'][last]) for n in acr])}).")
    if "gradual" in C and "staged" in C:
        g, s = C["gradual"], C["staged"]
        same = _overlap(g["correct"], s["correct"], last)
        lines.append(
            f"`gradual` ends at {_ci(g['correct'], last)} after a median of "
            f"{_steps(g['experience']['median'])} steps of learning, `staged` at "
            f"{_ci(s['correct'], last)} after {_steps(s['experience']['median'])} (its stages "
            f"begin, on average, at {_steps(s['stage_starts']['stage2'])} and "
            f"{_steps(s['stage_starts']['stage3'])} steps): "
            + ("the intervals overlap." if same else "the intervals do not overlap."))
    b = sweeps.get("development-budget")
    if b is not None:
        B = b["conditions"]
        lb = len(b["checkpoints"]) - 1
        madeb = [n for n in conds if n in B and B[n]["transition_pooled_steps"] is not None]
        single = [B[n]["experience"]["max"] for n in conds if n in B
                  and n not in ("staged", "gradual")]
        others = f", {_steps(max(single))} for the others" if single else ""
        lines.append(
            f"Without the stop rule (`scripts/refresh_development.py`'s second sweep: every "
            f"network trains its whole budget, {_steps(b['checkpoints'][-1])} world steps for "
            f"`staged` and `gradual`{others}) the conditions end at "
            + _list([f"{_pct(B[n]['correct']['mean'][lb])} (`{n}`)" for n in conds if n in B])
            + ("; " + _list([f'`{n}`' for n in madeb]) + " then "
               + ("makes" if len(madeb) == 1 else "make") + " the transition."
               if madeb else "; none makes the transition."))
    lines += [
        "",
        "Notebook `notebooks/06_development.ipynb` draws the trajectories from the committed "
        "files (`docs/results/development*/`); `python scripts/refresh_development.py` reruns "
        "both sweeps and rewrites this section.",
        END,
    ]
    return "\n".join(lines) + "\n"


def readme_section(text: str) -> str:
    """The README's development section, markers included."""
    return _results.readme_section(text, BEGIN, END)


def write_readme(section: str) -> None:
    """Replace the README's development section."""
    _results.write_readme(section, BEGIN, END)


# ------------------------------------------------------------------ running
def run_all(jobs: int | None, out: Path | None) -> None:
    from mentaltrack.tasks.development import develop

    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(tmp) if out is None else out
        for name in SWEEPS:
            folder = where / name
            print(f"refresh_development: {name} ...", file=sys.stderr)
            develop(config_for(name), folder, n_jobs=jobs, progress=True)
            (RESULTS / name).mkdir(exist_ok=True)
            for f in ("development.json", "development.csv"):
                shutil.copyfile(folder / f, RESULTS / name / f)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--render", action="store_true",
                       help="only re-render the README section from docs/results/")
    group.add_argument("--check", action="store_true",
                       help="exit 1 if the README section is not the rendering")
    parser.add_argument("--jobs", type=int, default=None, help="parallel jobs of each sweep")
    parser.add_argument("--out", type=Path, default=None,
                        help="keep the sweeps' folders here (default: a temporary folder)")
    args = parser.parse_args(argv)
    if args.check:
        same = readme_section(README.read_text()) == render(load())
        print("README development: up to date" if same else "README development: stale "
              "(python scripts/refresh_development.py --render)")
        return 0 if same else 1
    if not args.render:
        run_all(args.jobs, args.out)
    write_readme(render(load()))
    print(f"refresh_development: wrote {README.relative_to(ROOT)} from "
          f"{RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
