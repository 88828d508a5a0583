#!/usr/bin/env python
"""Refresh the README's results from measurement, in one command.

Every sentence of the README's results section (between the markers
``<!-- results:begin -->`` and ``<!-- results:end -->``) is rendered here from
the ``summary.json`` of the runs it reports, kept in ``docs/results/<run>/``:

``default``
    ``mentaltrack reproduce`` with the defaults (every tracker);
``learned-online-library``, ``learned-scripted-paper``, ``learned-scripted-library``
    the learned tracker alone with the other learning loops and presets (the
    default run gives the fourth, online with the paper's preset);
``ukf``
    the UKF dead-reckoning tracker (not a default tracker), reported beside the
    EKF (each tracker draws its own streams, so a run of its own is the row it
    would have in the default run).

Usage::

    python scripts/refresh_results.py           # run all four, write docs/results/, the README
    python scripts/refresh_results.py --render  # only re-render the README from docs/results/
    python scripts/refresh_results.py --check   # exit 1 if the README is not the rendering

``tests/test_readme_results.py`` renders the section from the committed files
and compares it with the README, so a number can only change with its run.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"

#: The runs the section reports: ExperimentConfig changes on top of the defaults.
RUNS: dict[str, dict] = {
    "default": {},
    "learned-online-library": {"trackers": ["learned"], "learning": "online",
                               "preset": "library"},
    "learned-scripted-paper": {"trackers": ["learned"], "learning": "scripted",
                               "preset": "paper"},
    "learned-scripted-library": {"trackers": ["learned"], "learning": "scripted",
                                 "preset": "library"},
    "ukf": {"trackers": ["ukf"]},
}
NAMES = {"learned": "learned (Jordan–Rumelhart)", "ekf": "EKF dead reckoning",
         "ukf": "UKF dead reckoning (`--trackers ukf`)", "mpc": "MPC",
         "still": "still (null tracker)", "servo": "proportional servo"}
UNITS = {"rad2": "rad²", "scaled": "scaled"}


def config_for(name: str):
    """The ExperimentConfig of one reported run."""
    from mentaltrack.tasks.config import ExperimentConfig

    changes = dict(RUNS[name])
    if "trackers" in changes:
        changes["trackers"] = tuple(changes["trackers"])
    return ExperimentConfig(**changes)


def load() -> dict[str, dict]:
    """The committed summaries, by run name."""
    return {name: json.loads((RESULTS / name / "summary.json").read_text()) for name in RUNS}


# ------------------------------------------------------------------ rendering
def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _ci(stage: dict, key: str) -> str:
    lo, hi = stage["ci95"][key]
    return f"{_pct(stage[key])} [{100 * lo:.0f}–{100 * hi:.0f}]"


def _list(items: list[str]) -> str:
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else items[0]


def _claims(summary: dict) -> dict:
    from mentaltrack.tasks.scoring import paper_claims

    out: dict = {}
    for c in paper_claims(summary):
        out.setdefault(c.tracker, []).append(c)
    return out


def _learned_block(s: dict) -> dict:
    """Numbers of a learned tracker's three stages."""
    st = [s["trackers"]["learned"][f"stage{k}"] for k in (1, 2, 3)]
    tr = [x["training"] for x in st]
    return {"stages": st, "training": tr}


def render(summaries: dict[str, dict]) -> str:
    """The README's results section, every number from ``summaries``."""
    d = summaries["default"]
    cfg, scene = d["config"], d["scene"]
    n_loc = len(scene["locations"])
    n_keep = n_loc - sum(scene["occluded"])
    ego_rate = d["egocentric_rate_geometry"]
    trackers = [t for t in cfg["trackers"] if t in d["trackers"]]  # the config's order
    claims = _claims(d)
    lines = [
        BEGIN,
        "## What `./scripts/reproduce` gives",
        "",
        f"Default run ({cfg['runs']} runs per tracker and stage, every tracker, seed "
        f"{cfg['seed']}, `--learning {cfg['learning']} --preset {cfg['preset']}`; "
        f"{d['seconds']:.0f} s on this machine's 2 cores, shared with other work). \"correct\" "
        f"is the rate of choosing the target over the {n_loc} locations; \"egocentric\" the "
        f"agreement with the egocentric prediction at the {n_keep} locations where no cup hides "
        f"another. The geometry's egocentric rule is right at "
        f"{round(ego_rate * n_loc)} of {n_loc} locations ({_pct(ego_rate)}), computed from the "
        "scene, not typed in. Brackets: 95% intervals over runs and locations (Wilson's, with "
        "the design effect of the runs x locations table: "
        "`mentaltrack.tasks.scoring.rate_interval`).",
        "",
        "| tracker | stage 1 correct / egocentric | stage 2 correct / egocentric "
        "| stage 3 correct |",
        "|---|---|---|---|",
    ]
    extra = {n: summaries["ukf"]["trackers"][n] for n in ("ukf",) if "ukf" in summaries}
    table = dict(d["trackers"])
    rows_order = [n for t in trackers for n in ([t, *extra] if t == "ekf" else [t])]
    table.update(extra)
    for name in rows_order:
        s = table[name]
        cells = [f"{_pct(s[f'stage{k}']['correct'])} / {_ci(s[f'stage{k}'], 'agree_egocentric')}"
                 for k in (1, 2)]
        lines.append(f"| {NAMES.get(name, name)} | {cells[0]} | {cells[1]} | "
                     f"{_ci(s['stage3'], 'correct')} |")
    lines.append("")

    # the classical references and the null tracker
    classical = [t for t in ("ekf", "mpc") if t in trackers]
    if classical:
        ok = all(c.ok for t in classical for c in claims[t])
        ego = _list([_pct(d["trackers"][t][f"stage{k}"]["agree_egocentric"])
                     for t in classical for k in (1, 2)])
        cor = _list([_pct(d["trackers"][t]["stage3"]["correct"]) for t in classical])
        verdict = ("they are egocentric without an efference copy and allocentric with one: the "
                   "paper's result follows from the information available" if ok else
                   "they do not all meet the paper's pattern (stages 1–2 egocentric agreement "
                   ">= 85%, stage 3 correct >= 95% for the optimal references)")
        lines.append(
            f"The classical references ({', '.join(NAMES[t] for t in classical)}) agree with the "
            f"egocentric prediction at {ego} of the scored choices in stages 1–2 (no efference "
            f"copy, carried) and choose the target at {cor} in stage 3 (self-locomotion): "
            f"{verdict}.")
    if extra and "ekf" in trackers:
        u, e = extra["ukf"]["stage3"], d["trackers"]["ekf"]["stage3"]
        lines.append(
            "The UKF (filterpy's UnscentedKalmanFilter with Merwe sigma points on the same "
            "model functions as the EKF, `mentaltrack.dynamics.base_frame`; a run of its own, "
            f"`--trackers ukf`) chooses the target at {_ci(u, 'correct')} in stage 3, beside "
            f"the EKF's {_ci(e, 'correct')}.")
    if "still" in trackers:
        st = d["trackers"]["still"]
        lines.append(
            "The null tracker `still` keeps its head still relative to its body, so without an "
            "efference copy and without vision it is egocentric by construction (egocentric "
            f"agreement {_list([_pct(st[f'stage{k}']['agree_egocentric']) for k in (1, 2, 3)])} "
            "in stages 1, 2 and 3): in stages 1–2 an egocentric tracker has learnt not to drift, "
            "no more.")
    lines.append("")

    # the learned tracker of the default run
    if "learned" in trackers:
        lb = _learned_block(d)
        st, tr = lb["stages"], lb["training"]
        ok = all(c.ok for c in claims["learned"])
        ego12 = _list([_pct(st[k]["agree_egocentric"]) for k in (0, 1)])
        lines.append(
            f"The learned tracker ({cfg['learning']} learning, `{cfg['preset']}` preset) "
            + ("shows" if ok else "does not show")
            + f" the paper's pattern: it agrees with the egocentric prediction at {ego12} of "
            f"the scored choices in stages 1–2 (the pattern: >= 85%) and chooses the target at "
            f"{_pct(st[2]['correct'])} in stage 3 (the pattern: >= 75%).")
        met = _list([str(t["forward_converged"]) for t in tr])
        med = _list([f"{t['forward_steps']['median']:.0f}" for t in tr])
        rule = tr[0]["stop_rules"][0]
        if "reference_errors" in tr[0]:
            ident = tr[0]["reference_errors"]["identity"]
            floor = tr[0]["reference_errors"]["noise_floor"]
            fe = max(t["forward_error"] for t in tr)
            trip = cfg["steps_per_location"] * (n_loc - 1)
            lines.append(
                f"Its forward model met the stop rule ({rule['threshold']:g} "
                f"{UNITS[rule['units']]} for {rule['patience']} consecutive steps) in "
                f"{met} of {tr[0]['runs']} runs of stages 1, 2 and 3, after a median of {med} "
                f"steps. Predicting no change errs by {ident:.1e} rad² and the camera's noise "
                f"alone by {floor:.1e} rad², so the criterion asks for real learning; but at the "
                f"stop the forward model still errs by {fe:.1e} rad² a step "
                f"({math.degrees(math.sqrt(fe)):.2f}° rms; the median over runs, in the stage "
                f"where it is largest), and the test trip runs it {trip} steps without vision.")
        miss = st[2]["misses"]
        lines.append(
            f"Of its {miss['total']} stage-3 misses, {miss['at_crossovers']} are at the "
            f"crossovers (where one cup hides another) and {miss['elsewhere']} elsewhere "
            "(drift).")
        lines.append(
            "The default is the paper's model learning as the paper's robot does -- online, "
            "from its own behaviour -- and stopped by the paper's rule in the paper's units; it "
            "is not trained past that rule to make the figures look like the paper's, and the "
            "library's other choices are measured beside it (below).")
        lines.append("")

    # the learning loops and presets
    budget = summaries["default"]["trackers"]["learned"]["stage1"]["training"]["stop_rules"][0][
        "max_steps"]
    rows = [("default", cfg["preset"], cfg["learning"])] + [
        (name, RUNS[name]["preset"], RUNS[name]["learning"]) for name in RUNS
        if name.startswith("learned-")]
    lines += [
        "### The learning loops and presets",
        "",
        f"The learned tracker alone, one run of each ({cfg['runs']} runs per stage, seed "
        f"{cfg['seed']}). `paper`: "
        "the plain 6-15-3 / 5-15-1 networks, plain SGD, one sample a step, the performance "
        "error, the stop rule in rad²; `library`: shortcut and residual networks, Adam on "
        "minibatches of 32, the predicted performance error, the stop rule in the networks' "
        "scaled units. `online`: the robot learns from its own behaviour (phase 1 the forward "
        "model while the gaze babbles, phase 2 the inverse model driving the gaze); `scripted`: "
        "from experience recorded beforehand with a scripted servo. Steps: the median, per "
        "stage, of the steps the forward model trained; met: runs (of "
        f"{3 * cfg['runs']}) whose forward model met its stop rule before the budget.",
        "",
        f"The budget: {budget:,} steps per network and stage.".replace(",", " "),
        "",
        "| preset | learning | stage 1 egocentric | stage 2 egocentric | stage 3 correct | "
        "forward steps (stages 1, 2, 3) | met | seconds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    blocks = {}
    for name, preset, learning in rows:
        s = summaries[name]
        b = _learned_block(s)
        blocks[name] = b
        st, tr = b["stages"], b["training"]
        steps = ", ".join(f"{t['forward_steps']['median']:.0f}" for t in tr)
        met = sum(t["forward_converged"] for t in tr)
        secs = "–" if name == "default" else f"{s['seconds']:.0f}"
        lines.append(
            f"| {preset} | {learning} | {_ci(st[0], 'agree_egocentric')} | "
            f"{_ci(st[1], 'agree_egocentric')} | {_ci(st[2], 'correct')} | {steps} | {met} | "
            f"{secs} |")
    lines.append("")
    show = [name for name, _, _ in rows
            if all(c.ok for c in _claims(summaries[name])["learned"])]
    label = {name: f"`{p}`/{lg}" for name, p, lg in rows}
    if show:
        lines.append(f"Only {_list([label[n] for n in show])} show"
                     + ("s" if len(show) == 1 else "") + " the paper's pattern.")
    else:
        lines.append("None of the four shows the paper's pattern.")
    never = [name for name, _, _ in rows
             if sum(t["forward_converged"] for t in blocks[name]["training"]) == 0]
    if never:
        lines.append(
            f"The forward model of {_list([label[n] for n in never])} never met its stop rule: "
            "in scaled units the rule's 0.0005 lies below the floor the camera's noise sets, so "
            "it trains for the whole budget and its steps measure the budget, not learning.")
    sl = blocks["learned-scripted-library"]["stages"][2]["misses"]
    lines.append(
        f"Of the `library`/scripted tracker's {sl['total']} stage-3 misses, "
        f"{sl['at_crossovers']} are at the crossovers and {sl['elsewhere']} elsewhere (drift).")
    lines += [
        "",
        "`mentaltrack variants --out DIR` runs the beyond-the-paper experiments (curriculum vs "
        "all abilities at once, active vs passive locomotion with and without vision during the "
        "move, a distinctive landmark cup). `python scripts/refresh_results.py` reruns the "
        f"{len(RUNS)} runs above and rewrites this section.",
        END,
    ]
    return "\n".join(lines) + "\n"


def readme_section(text: str, begin: str = BEGIN, end: str = END) -> str:
    """The README's section between two markers (the results by default), markers included."""
    a, b = text.index(begin), text.index(end) + len(end)
    return text[a:b] + "\n"


def write_readme(section: str, begin: str = BEGIN, end: str = END) -> None:
    """Replace the README's section between two markers (the results by default)."""
    text = README.read_text()
    a, b = text.index(begin), text.index(end) + len(end)
    README.write_text(text[:a] + section.rstrip("\n") + text[b:])


# ------------------------------------------------------------------ running
def run_all(jobs: int | None) -> None:
    from mentaltrack.tasks.reproduction import reproduce

    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in RUNS:
            out = Path(tmp) / name
            print(f"refresh_results: {name} ...", file=sys.stderr)
            reproduce(config_for(name), out, n_jobs=jobs, progress=True)
            (RESULTS / name).mkdir(exist_ok=True)
            shutil.copyfile(out / "summary.json", RESULTS / name / "summary.json")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--render", action="store_true",
                       help="only re-render the README section from docs/results/")
    group.add_argument("--check", action="store_true",
                       help="exit 1 if the README section is not the rendering")
    parser.add_argument("--jobs", type=int, default=None, help="parallel jobs of each run")
    args = parser.parse_args(argv)
    if args.check:
        same = readme_section(README.read_text()) == render(load())
        print("README results: up to date" if same else "README results: stale "
              "(python scripts/refresh_results.py --render)")
        return 0 if same else 1
    if not args.render:
        run_all(args.jobs)
    write_readme(render(load()))
    print(f"refresh_results: wrote {README.relative_to(ROOT)} from {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
