#!/usr/bin/env python
"""Refresh the README's long-occlusion section from measurement, in one command.

The section between ``<!-- occlusion:begin -->`` and ``<!-- occlusion:end -->``
is rendered here from the ``occlusion.json`` of the runs it reports, kept in
``docs/results/<run>/``:

``occlusion``
    ``mentaltrack occlusion`` with its defaults (every tracker of
    ``OCCLUSION_TRACKERS``, loops 1, 2, 3, 5, the default configuration);
``occlusion-library-scripted``
    the same with ``--learning scripted --preset library``: the learned
    tracker's best one-step networks, on which the memories are measured too.

Usage::

    python scripts/refresh_occlusion.py           # run both, write docs/results/, the README
    python scripts/refresh_occlusion.py --render  # only re-render the README section
    python scripts/refresh_occlusion.py --check   # exit 1 if the README is not the rendering

``tests/test_readme_occlusion.py`` renders the section from the committed files
and compares it with the README, so a number can only change with its run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
BEGIN, END = "<!-- occlusion:begin -->", "<!-- occlusion:end -->"

#: The runs the section reports: ExperimentConfig changes on top of the command's defaults.
RUNS: dict[str, dict] = {
    "occlusion": {},
    "occlusion-library-scripted": {"learning": "scripted", "preset": "library"},
}
NAMES = {"learned": "learned (one-step training, iterated)",
         "learned-rollout": "learned-rollout (K-step rollouts, BPTT)",
         "elman": "elman (starting small)", "elman-full": "elman-full (full length)",
         "ekf": "EKF dead reckoning", "mpc": "MPC", "still": "still (null tracker)",
         "ukf": "UKF dead reckoning", "servo": "proportional servo"}
LEARNED = ("learned", "learned-rollout", "elman", "elman-full")
TARGET = 0.95


def config_for(name: str):
    """The ExperimentConfig of one reported run (as ``mentaltrack occlusion`` builds it)."""
    from mentaltrack.tasks.config import ExperimentConfig
    from mentaltrack.tasks.occlusion import OCCLUSION_TRACKERS

    return ExperimentConfig(trackers=OCCLUSION_TRACKERS, stages=(3,), **RUNS[name])


def load() -> dict[str, dict]:
    """The committed results, by run name."""
    return {name: json.loads((RESULTS / name / "occlusion.json").read_text()) for name in RUNS}


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _ci(d: dict, i: int | None = None) -> str:
    m, lo, hi = ((d["mean"], d["lo"], d["hi"]) if i is None
                 else (d["mean"][i], d["lo"][i], d["hi"][i]))
    return f"{_pct(m)} [{100 * lo:.0f}–{100 * hi:.0f}]"


def _list(items: list[str]) -> str:
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else items[0]


def _standard(t: dict) -> float:
    """The rate at the non-occluded locations of the first loop (the standard trip)."""
    return t["correct_unoccluded"]["mean"][0]


def render(results: dict[str, dict]) -> str:
    """The README's long-occlusion section, every number from ``results``."""
    d = results["occlusion"]
    cfg = d["config"]
    loops, secs = d["loops"], d["blind_seconds"]
    trackers = [t for t in cfg["trackers"] if t in d["trackers"]]
    tr = d["trackers"]
    from mentaltrack.learners import ElmanTeacher, RolloutTeacher

    el, ro = ElmanTeacher(), RolloutTeacher()  # the defaults the runs used (no tracker_options)
    lines = [
        BEGIN,
        "## Long occlusions and memory",
        "",
        f"`mentaltrack occlusion --out DIR` trains every tracker as `reproduce` does and drives "
        f"it round the circle {_list([str(k) for k in loops])} times without vision in stage 3 "
        "(self-locomotion: the efference copy is all it has); at each location passed it "
        "chooses the cup nearest the centre of its real view. The learned trackers with a "
        "memory run on the `learned` tracker's own networks (the same seeds), trained further "
        "on the stream of the trained robot's own behaviour: `learned-rollout` its forward "
        f"model on {ro.horizon}-step rollouts of itself (back-propagation through time), "
        "`elman` an Elman network that sees only the cups in view and must keep the rest in "
        f"its hidden state ({el.hidden} units), trained on blind windows growing from "
        f"{el.start_length} to {el.max_length} steps (\"starting small\", Elman 1993), "
        f"`elman-full` the same on {el.max_length}-step windows from the start (as many "
        "frames).",
        "",
        f"Default run ({cfg['runs']} runs, seed {cfg['seed']}, `--learning {cfg['learning']} "
        f"--preset {cfg['preset']}`; {d['seconds']:.0f} s on this machine's 2 cores, shared "
        "with other work). Rates: choosing the target at the locations of each loop, 95% "
        "intervals over runs and locations; \"with vision\": one loop with the camera on during "
        "the move (visual tracking). Last row: the EKF's predicted 95% band of the target's "
        "bearing (1.96 standard deviations from its covariance, median over runs and "
        "locations), what dead reckoning with this odometry can know.",
        "",
        "| tracker | " + " | ".join(
            f"{k} loop{'s' if k > 1 else ''} ({s:.0f} s blind)" for k, s in zip(loops, secs,
                                                                             strict=True))
        + " | with vision |",
        "|---|" + "---|" * (len(loops) + 1),
    ]
    for name in trackers:
        t = tr[name]
        cells = [_ci(t["correct"], i) for i in range(len(loops))]
        lines.append(f"| {NAMES.get(name, name)} | {' | '.join(cells)} | "
                     f"{_ci(t['with_vision']['correct'])} |")
    band = " | ".join(f"±{b:.1f}°" for b in d["ekf_band_deg"])
    lines.append(f"| EKF predicted 95% band of the target's bearing | {band} | |")
    lines += [
        "",
        "Belief error of the target's bearing, median (90th percentile) over runs and the "
        "loop's locations, deg:",
        "",
        "| tracker | " + " | ".join(f"{k} loop{'s' if k > 1 else ''}" for k in loops) + " |",
        "|---|" + "---|" * len(loops),
    ]
    for name in trackers:
        e = tr[name]["belief_error_deg"]
        lines.append(f"| {name} | " + " | ".join(
            f"{m:.1f} ({p:.1f})" for m, p in zip(e["median"], e["p90"], strict=True)) + " |")
    lines.append("")

    # the references against the bound
    if "ekf" in tr:
        e = tr["ekf"]
        med = e["belief_error_deg"]["median"][-1]
        within = "stays within" if med <= d["ekf_band_deg"][-1] else "exceeds"
        lines.append(
            f"The EKF's belief error {within} its band: median {med:.1f}° after "
            f"{loops[-1]} loops against "
            f"±{d['ekf_band_deg'][-1]:.1f}°, and it chooses the target at "
            f"{_pct(e['correct']['mean'][-1])} there"
            + (f" (the MPC, on the same analytic model: {_pct(tr['mpc']['correct']['mean'][-1])})"
               if "mpc" in tr else "") + ".")

    # the learned trackers on the standard trip
    learned = [n for n in LEARNED if n in tr]
    if learned:
        lib = results.get("occlusion-library-scripted", {}).get("trackers", {})
        rates = {n: _standard(tr[n]) for n in learned}
        reached = [n for n in learned if n != "learned" and rates[n] >= TARGET]
        lines.append("")
        lines.append(
            "On the standard trip (stage 3, one loop, the non-occluded locations) the learned "
            "trackers choose the target at "
            + _list([f"{_pct(rates[n])} ({n})" for n in learned])
            + (f": {_list(reached)} reach{'es' if len(reached) == 1 else ''} the 95% target."
               if reached else ": no memory reaches the 95% target."))
        seen = tr["learned"]["with_vision"]["correct_unoccluded"]
        lines.append(
            f"The reason is not memory: with vision during the move, its belief corrected by "
            f"the camera at every step, the `learned` tracker chooses the target at only "
            f"{_ci(seen)} of the non-occluded locations: the inverse model of the `"
            f"{cfg['preset']}` preset does not keep the target centred even when it sees it, "
            "so no forward model, however good its memory, lifts the blind trip above that."
            if seen["mean"] < TARGET else
            f"With vision during the move the `learned` tracker chooses the target at "
            f"{_ci(seen)} of the non-occluded locations.")
        if (tr.get("learned-rollout") or {}).get("memory"):
            m = tr["learned-rollout"]["memory"]
            lines.append(
                "Rollout training does shrink the drift of the belief (median belief error "
                f"after one loop {tr['learned-rollout']['belief_error_deg']['median'][0]:.1f}° "
                f"against {tr['learned']['belief_error_deg']['median'][0]:.1f}°; in stage-3 "
                "training its error over rollouts of the robot's own stream went from "
                f"{m['initial_rms_deg']:.1f}° to {m['final_rms_deg']:.1f}° rms, medians over "
                "runs), but not the choices.")
        if lib:
            lrates = {n: _standard(lib[n]) for n in learned if n in lib}
            memories = [n for n in lrates if n != "learned"]
            lbest = max(memories, key=lrates.get)
            lseen = lib["learned"]["with_vision"]["correct_unoccluded"]
            lmem = lib[lbest].get("memory") or {}
            err = lib[lbest]["belief_error_deg"]
            lines.append(
                "With the library's scripted networks (`--learning scripted --preset library`, "
                "whose inverse model does keep the target centred: with vision "
                f"{_ci(lseen)}), the standard trip gives "
                + _list([f"{_ci(lib[n]['correct_unoccluded'], 0)} ({n})" for n in lrates])
                + f". The best memory is {lbest} at {_pct(lrates[lbest])} (`learned`: "
                f"{_pct(lrates['learned'])})"
                + (": the 95% target is met." if lrates[lbest] >= TARGET else
                   ", short of 95%, and here the memory is the limit: on the trip its belief "
                   f"errs by {err['median'][0]:.1f}° (median; 90th percentile "
                   f"{err['p90'][0]:.1f}°) within the first loop, where the EKF's band is "
                   f"±{results['occlusion-library-scripted']['ekf_band_deg'][0]:.1f}° and the "
                   f"EKF errs by {lib['ekf']['belief_error_deg']['median'][0]:.1f}°"
                   + (f"; over the stretches of its experience it trained on, rollout "
                      f"training took its error only from {lmem['initial_rms_deg']:.2f}° to "
                      f"{lmem['final_rms_deg']:.2f}° rms." if lmem.get("initial_rms_deg")
                      is not None else ".")))
    if "elman" in tr and "elman-full" in tr:
        a, b = tr["elman"]["correct"]["mean"], tr["elman-full"]["correct"]["mean"]
        pairs = [f"{_pct(x)} vs {_pct(y)}" for x, y in zip(a, b, strict=True)]
        ma, mb = tr["elman"].get("memory") or {}, tr["elman-full"].get("memory") or {}
        lines.append(
            f"Starting small against full length (elman vs elman-full): {_list(pairs)} at "
            f"{_list([str(k) for k in loops])} loops"
            + (f"; on the same frames, starting small ends its training at "
               f"{ma['final_rms_deg']:.1f}° rms against {mb['final_rms_deg']:.1f}°"
               if ma.get("final_rms_deg") and mb.get("final_rms_deg") else "") + ".")
    lines += [
        "",
        "`python scripts/refresh_occlusion.py` reruns both runs and rewrites this section.",
        END,
    ]
    return "\n".join(lines) + "\n"


def readme_section(text: str) -> str:
    """The README's occlusion section, markers included."""
    a, b = text.index(BEGIN), text.index(END) + len(END)
    return text[a:b] + "\n"


def write_readme(section: str) -> None:
    text = README.read_text()
    a, b = text.index(BEGIN), text.index(END) + len(END)
    README.write_text(text[:a] + section.rstrip("\n") + text[b:])


def run_all(jobs: int | None) -> None:
    from mentaltrack.tasks.occlusion import occlusion

    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in RUNS:
            out = Path(tmp) / name
            print(f"refresh_occlusion: {name} ...", file=sys.stderr)
            occlusion(config_for(name), out, n_jobs=jobs, progress=True)
            (RESULTS / name).mkdir(exist_ok=True)
            shutil.copyfile(out / "occlusion.json", RESULTS / name / "occlusion.json")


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
        print("README occlusion: up to date" if same else "README occlusion: stale "
              "(python scripts/refresh_occlusion.py --render)")
        return 0 if same else 1
    if not args.render:
        run_all(args.jobs)
    write_readme(render(load()))
    print(f"refresh_occlusion: wrote {README.relative_to(ROOT)} from {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
