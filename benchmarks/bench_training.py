"""Benchmark: the full training protocol against a plain per-run PyTorch loop.

The protocol: 3 stages x ``--runs`` seeds (default 10), both networks, the
paper's stop rule with its 50 000-step budget, default experience and
hyperparameters, the stages trained independently (all 30 runs in one batched
computation per process). Measured in this run:

``protocol``
    wall time of :func:`mentaltrack.learners.train_stages` (experience
    generation included), split into experience and training, and the steps
    each network took (the forward model uses its whole budget: with camera
    noise its one-step error cannot reach 0.0005; the inverse model meets the
    criterion after a few thousand steps);
``baseline``
    the same training written plainly: one ``nn.Module`` (the library's
    ``ForwardModel``/``InverseModel``) and one ``torch.optim.SGD`` per run,
    one run at a time, minibatch of the same size, single-threaded PyTorch;
    timed for ``--baseline-steps`` steps of each network on one run and scaled
    to the steps the protocol took.

Targets on 2 cores: the protocol in at most 10 s, and at least 50x faster
than the plain loop. ``--downstream`` then runs the three-cups test of every
trained (stage, seed) and prints the numbers the experiment's claims use
(egocentric agreement in stages 1-2, target rate in stage 3); ``--schedule``
picks how the stages are trained (``independent``, ``curriculum``, ``both``).

Run as ``python benchmarks/bench_training.py [--runs N] [--n-jobs J] [--downstream]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

try:
    import mentaltrack  # noqa: F401
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mentaltrack.dynamics import stage
from mentaltrack.learners import DistalTeacher, ExperienceConfig, generate_experience, train_stages
from mentaltrack.tasks import ThreeCupsScene

TARGET_SECONDS = 10.0
TARGET_RATIO = 50.0


def _baseline_step_times(n_steps: int) -> tuple[float, float]:
    """Seconds per step of a plain nn.Module + optim.SGD loop (forward model, inverse model)."""
    import torch

    from mentaltrack.learners.training import _run_data

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = ThreeCupsScene().robot_model()
        exp = generate_experience(model, 3, [0], ExperienceConfig(n_episodes=8, n_steps=500))
        teacher = DistalTeacher()
        spec = teacher.spec()
        xf, tf, xi, e0, _, sc = _run_data(exp, 0, spec, "standardize", 0, 0.0)
        from mentaltrack.learners import ForwardModel, InverseModel

        fwd = ForwardModel(spec, sc, dtype=torch.float32)
        inv = InverseModel(spec, sc, dtype=torch.float32)
        X, T = torch.tensor(xf, dtype=torch.float32), torch.tensor(tf, dtype=torch.float32)
        XI, E0 = torch.tensor(xi, dtype=torch.float32), torch.tensor(e0, dtype=torch.float32)
        rng = np.random.default_rng(0)
        B = teacher.batch_size

        opt = torch.optim.SGD(fwd.parameters(), lr=1e-3, momentum=0.9)
        idx = rng.integers(0, len(X), size=(n_steps, B))
        t0 = time.perf_counter()
        for s in range(n_steps):
            i = torch.from_numpy(idx[s])
            opt.zero_grad()
            loss = ((fwd.core(X[i]) - T[i]) ** 2).mean()
            loss.backward()
            opt.step()
            float(loss.detach())  # the stop rule reads every step's error
        t_fwd = (time.perf_counter() - t0) / n_steps

        for p in fwd.parameters():
            p.requires_grad_(False)
        opt = torch.optim.SGD(inv.parameters(), lr=1e-3, momentum=0.9)
        idx = rng.integers(0, len(XI), size=(n_steps, B))
        t0 = time.perf_counter()
        for s in range(n_steps):
            i = torch.from_numpy(idx[s])
            opt.zero_grad()
            x = XI[i]
            u = inv.core(x)
            o = fwd.core(torch.cat([x, u], dim=-1))[:, 0]
            e = E0[i] + o
            (jac,) = torch.autograd.grad(o.sum(), u, retain_graph=True)
            loss = (e**2).mean()
            loss.backward()
            opt.step()
            float(((jac[:, 0] * e.detach()) ** 2).mean())  # the stop rule's command error
        t_inv = (time.perf_counter() - t0) / n_steps
    finally:
        torch.set_num_threads(threads)
    return t_fwd, t_inv


def _downstream(training, label: str) -> None:
    from mentaltrack.tasks.protocol import mental_tracking_trip
    from mentaltrack.trackers import LearnedTracker

    scene = ThreeCupsScene()
    occ, ego = scene.occluded(), scene.egocentric_prediction
    print(f"three-cups test ({label}): pooled over {training.n_seeds} runs")
    for spl in (10, 15):
        parts = []
        for k in (1, 2, 3):
            pairs = training.pairs.get(k, training.pairs.get(3))
            chosen = np.array([
                mental_tracking_trip(LearnedTracker(p, abilities=stage(k)), scene,
                                     np.random.default_rng(10_000 + i),
                                     steps_per_location=spl).chosen
                for i, p in enumerate(pairs)
            ])
            if k < 3:
                parts.append(f"stage {k} agree_egocentric {np.mean((chosen == ego)[:, ~occ]):.3f}")
            else:
                per = (chosen == scene.target).mean(axis=1)
                parts.append(f"stage 3 correct {per.mean():.3f} (runs {per.min():.2f}-"
                             f"{per.max():.2f})")
        print(f"  steps_per_location {spl}: " + "; ".join(parts))
    print("  claims: stages 1-2 agree_egocentric >= 0.85; stage 3 correct >= 0.75")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="seeds per stage")
    parser.add_argument("--n-jobs", type=int, default=2, help="processes (the target: 2 cores)")
    parser.add_argument("--baseline-steps", type=int, default=300,
                        help="steps of the plain loop timed per network")
    parser.add_argument("--schedule", default="independent",
                        choices=("independent", "curriculum", "both"))
    parser.add_argument("--downstream", action="store_true",
                        help="also run the three-cups test of every trained network")
    parser.add_argument("--teacher", default="{}",
                        help="JSON of DistalTeacher hyperparameters to change (default none)")
    parser.add_argument("--experience", default="{}",
                        help="JSON of ExperienceConfig fields to change (default none)")
    args = parser.parse_args(argv)
    import json

    teacher = DistalTeacher(**json.loads(args.teacher))
    config = ExperienceConfig(**json.loads(args.experience))

    model = ThreeCupsScene().robot_model()
    schedules = ("independent", "curriculum") if args.schedule == "both" else (args.schedule,)
    results = {}
    for schedule in schedules:
        t0 = time.perf_counter()
        tr = train_stages(model, list(range(args.runs)), stages=(1, 2, 3), schedule=schedule,
                          teacher=teacher, config=config, n_jobs=args.n_jobs)
        wall = time.perf_counter() - t0
        results[schedule] = (tr, wall)
        steps = tr.steps()  # (stage, seed, network)
        print(f"protocol ({schedule}): 3 stages x {args.runs} runs, both networks, stop rule "
              f"0.0005 x 50 / 50 000 steps, n_jobs={args.n_jobs}")
        print(f"  wall time {wall:6.2f} s  (experience {tr.experience_time:.2f} s, training "
              f"{tr.training_time:.2f} s, summed over jobs; CPU time of the busiest job "
              f"{tr.cpu_time:.2f} s)")
        for i, k in enumerate(tr.stages):
            f, v = steps[i, :, 0], steps[i, :, 1]
            conv = tr.results[k].inverse.converged.sum()
            print(f"  stage {k}: forward steps {f.min()}-{f.max()} (converged "
                  f"{tr.results[k].forward.converged.sum()}/{args.runs}), inverse steps "
                  f"{v.min()}-{v.max()} (converged {conv}/{args.runs})")

    tr, wall = results[schedules[0]]
    t_fwd, t_inv = _baseline_step_times(args.baseline_steps)
    steps = tr.steps()
    n_fwd, n_inv = int(steps[..., 0].sum()), int(steps[..., 1].sum())
    plain = n_fwd * t_fwd + n_inv * t_inv
    print(f"baseline (plain nn.Module + optim.SGD, one run at a time, measured on "
          f"{args.baseline_steps} steps each): {t_fwd * 1e3:.3f} ms/forward step, "
          f"{t_inv * 1e3:.3f} ms/inverse step")
    print(f"  for the protocol's {n_fwd} + {n_inv} steps: {plain:8.1f} s")
    ratio = plain / wall
    ok_t = wall <= TARGET_SECONDS
    ok_r = ratio >= TARGET_RATIO
    print(f"speed-up (baseline training / protocol wall time incl. experience): {ratio:6.1f}x")
    print(f"target: protocol <= {TARGET_SECONDS:.0f} s: {'met' if ok_t else 'NOT met'}; "
          f">= {TARGET_RATIO:.0f}x the plain loop: {'met' if ok_r else 'NOT met'}")
    if args.downstream:
        for schedule, (trs, _) in results.items():
            _downstream(trs, schedule)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
