"""Benchmark: the training protocol, online and scripted, against batched or plain PyTorch.

``--learning online`` (default): the protocol of ``mentaltrack reproduce`` --
3 stages x ``--runs`` seeds (default 10), the staged curriculum (stage 2 from
stage 1, stage 3 from stage 2), the ``"paper"`` preset's online loop (the
robot learns from its own behaviour, one sample a step, the stop rule in rad²
with its 50 000-step budget), the runs split over ``--n-jobs`` processes.
Measured in this run:

``protocol``
    wall time of :func:`mentaltrack.learners.train_stages`, and the steps
    each network took (median, range, runs that met the criterion);
``baseline``
    the same online loop written with batched PyTorch autograd (``torch.bmm``
    over the runs, ``loss.backward()``, SGD; the world, the association and
    the gaze commands unchanged): the fair baseline. It and the library's
    loop are timed on the same batch (one job's runs) for
    ``--baseline-steps`` steps of each phase; the ratio is of their times per
    step.

Targets on 2 cores: the protocol in at most 10 s, and faster per step than
the batched-autograd loop.

``--learning scripted``: the library's offline loop on experience recorded
beforehand (the ``"library"`` preset: every forward model runs its whole
budget), against a plain per-run ``nn.Module`` + ``optim.SGD`` loop; targets
10 s and 50x.

``--downstream`` then runs the three-cups test of every trained (stage, seed)
and prints the numbers the experiment's claims use (egocentric agreement in
stages 1-2, target rate in stage 3).

Run as ``python benchmarks/bench_training.py [--learning online|scripted] [--runs N]
[--n-jobs J] [--downstream]``.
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
from mentaltrack.learners import (
    DistalTeacher,
    ExperienceConfig,
    OnlineExperience,
    World,
    generate_experience,
    train_stages,
)
from mentaltrack.tasks import ThreeCupsScene

TARGET_SECONDS = 10.0
TARGET_RATIO = 50.0
TARGET_ONLINE_RATIO = 1.0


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


def _torch_loop_step_time(teacher, world, n_steps: int) -> tuple[float, float]:
    """Seconds per step of the online loop with batched torch autograd networks, and ours.

    The same world, association, gaze commands and stop-free SGD as
    :class:`~mentaltrack.learners.OnlineLearning` with the paper's preset
    (plain networks, one sample a step, the performance error), for
    ``n_steps`` steps of phase 1 (forward model) then ``n_steps`` of phase 2
    (inverse model); only the networks' arithmetic differs: ``torch.bmm``
    over the runs, ``loss.backward()``, in-place SGD. Returns
    ``(torch seconds per step, NumPy seconds per step)``, the NumPy loop timed
    on the same batch for the same steps.
    """
    import torch

    from mentaltrack.learners import OnlineLearning, StopRule
    from mentaltrack.sensors import LabelledObservation, associate

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        # ours: forward phase then inverse phase, n_steps each (no early stop)
        fixed = DistalTeacher(**teacher.get_params()).set_params(
            forward_stop=StopRule(threshold=1e-30, max_steps=n_steps),
            inverse_stop=StopRule(threshold=1e-30, max_steps=n_steps))
        loop = OnlineLearning(fixed, world)
        start = loop.start()
        t0 = time.perf_counter()
        loop.advance(start)
        t_numpy = (time.perf_counter() - t0) / (2 * n_steps)

        h, sc, spec = loop.h, loop.scaling, loop.spec
        m, R, tg = world.n_cups, world.n_runs, h.target
        dt = torch.float64
        lay_f, lay_i = spec.forward_layout, spec.inverse_layout

        def params(layout, flat):
            w1, wo = layout.views(flat)
            return (torch.tensor(w1.copy(), dtype=dt, requires_grad=True),
                    torch.tensor(wo.copy(), dtype=dt, requires_grad=True))

        def net(p, x):  # x (R, 1, I + 1) with a column of ones
            a = torch.tanh(torch.bmm(x, p[0]))
            ones = torch.ones(a.shape[:-1] + (1,), dtype=dt)
            return torch.bmm(torch.cat([a, ones], dim=-1), p[1])

        pf, pi = params(lay_f, start.forward_weights), params(lay_i, start.inverse_weights)
        in_scale, out_scale = sc.input_scale, sc.output_scale
        ws, sensed = world.start()
        frame, joints = sensed.restart, sensed.restart_joints
        rest = joints.sum(axis=-1)
        noise = loop._robot_noise(0)
        t_ep = 0
        t0 = time.perf_counter()
        for step in range(2 * n_steps):
            phase1 = step < n_steps
            y0, vis0, gaze = frame.bearing, frame.visible, joints.sum(axis=-1)
            x_np = np.ones((R, 1, m + 3))
            x_np[:, 0, :m] = y0 / in_scale[:m]
            x_np[:, 0, m : m + 2] = sensed.efference_copy / in_scale[m : m + 2]
            x_i = torch.from_numpy(x_np)
            o_i = net(pi, x_i)
            u_inv = o_i.detach().numpy()[:, 0, 0] * in_scale[-1]
            u_v = (((rest - gaze) / h.babble_tau + h.babble_std * noise[:, t_ep, 0]) if phase1
                   else u_inv + h.explore_std * noise[:, t_ep, 1])
            u_v = np.clip(u_v, -sensed.gaze_limit, sensed.gaze_limit)
            ws, sensed = world.step(ws, u_v)
            turned = sensed.joints.sum(axis=-1) - gaze
            frame1 = associate(sensed.detections, LabelledObservation(
                y0 + turned[:, None], frame.range, frame.elevation, vis0), range_gate=h.range_gate)
            y1, vis1 = frame1.bearing, frame1.visible
            if phase1:  # forward model on the cups seen at both frames
                x_f = torch.from_numpy(np.concatenate(
                    [x_np[..., : m + 2], (u_v / in_scale[-1])[:, None, None],
                     np.ones((R, 1, 1))], axis=-1))
                mask = torch.from_numpy((vis0 & vis1)[:, None, :].astype(float))
                target = torch.from_numpy((y1 / out_scale)[:, None, :])
                n = mask.sum(dim=(1, 2)).clamp(min=1.0)
                err = (((net(pf, x_f) - target) * mask) ** 2).sum(dim=(1, 2)) / n
                err.sum().backward()
                float(err.detach().max())  # the stop rule reads every step's error
                with torch.no_grad():
                    for p in pf:
                        p -= h.forward_lr * p.grad
                        p.grad = None
            else:  # inverse model: the world's error carried by the forward model's J
                x_f = torch.cat([x_i[..., : m + 2], o_i, x_i[..., m + 2 :]], dim=-1)
                o_t = net(tuple(p.detach() for p in pf), x_f)[..., tg]
                seen = torch.from_numpy((vis0[:, tg] & vis1[:, tg]).astype(float))
                e = torch.from_numpy((y1[:, tg] - h.desired_bearing) / out_scale[tg])
                (2.0 * (e * seen)[:, None] * o_t).sum().backward()
                float(((e * seen) ** 2).max())
                with torch.no_grad():
                    for p in pi:
                        p -= h.inverse_lr * p.grad
                        p.grad = None
            t_ep += 1
            if sensed.restart is not None:
                frame, joints, t_ep = sensed.restart, sensed.restart_joints, 0
                rest = joints.sum(axis=-1)
                noise = loop._robot_noise(step + 1)
            else:
                frame, joints = frame1, sensed.joints
        t_torch = (time.perf_counter() - t0) / (2 * n_steps)
    finally:
        torch.set_num_threads(threads)
    return t_torch, t_numpy


def _online(args: argparse.Namespace) -> int:
    import json

    model = ThreeCupsScene().robot_model()
    teacher = DistalTeacher.preset("paper", **json.loads(args.teacher))
    config = OnlineExperience(**json.loads(args.experience))
    t0 = time.perf_counter()
    tr = train_stages(model, list(range(args.runs)), stages=(1, 2, 3), schedule="curriculum",
                      teacher=teacher, config=config, n_jobs=args.n_jobs)
    wall = time.perf_counter() - t0
    print(f"protocol (online, paper preset, curriculum): 3 stages x {args.runs} runs, stop rule "
          f"0.0005 rad² x 50 / 50 000 steps, n_jobs={args.n_jobs}")
    print(f"  wall time {wall:6.2f} s  (training {tr.training_time:.2f} s summed over jobs; CPU "
          f"time of the busiest job {tr.cpu_time:.2f} s)")
    for k in tr.stages:
        res = tr.results[k]
        f, v = res.forward.steps, res.inverse.steps
        print(f"  stage {k}: forward steps median {np.median(f):.0f} ({f.min()}-{f.max()}, "
              f"criterion met {res.forward.converged.sum()}/{args.runs}), inverse steps median "
              f"{np.median(v):.0f} ({v.min()}-{v.max()}, met {res.inverse.converged.sum()}/"
              f"{args.runs})")
    per_job = -(-args.runs // args.n_jobs)
    world = World(model, stage(3), list(range(per_job)), config)
    t_torch, t_numpy = _torch_loop_step_time(teacher, world, args.baseline_steps)
    ratio = t_torch / t_numpy
    print(f"baseline (the same online loop, batched torch autograd, {per_job} runs, "
          f"{args.baseline_steps} steps of each phase): {t_torch * 1e6:.0f} us/step; "
          f"the library's loop on the same batch and steps: {t_numpy * 1e6:.0f} us/step")
    print(f"speed-up per step (batched autograd / library): {ratio:5.2f}x")
    ok_t, ok_r = wall <= TARGET_SECONDS, ratio >= TARGET_ONLINE_RATIO
    print(f"target: protocol <= {TARGET_SECONDS:.0f} s: {'met' if ok_t else 'NOT met'}; "
          f"faster than batched autograd: {'met' if ok_r else 'NOT met'}")
    if args.downstream:
        _downstream(tr, "online, curriculum")
    return 0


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
    parser.add_argument("--learning", default="online", choices=("online", "scripted"))
    parser.add_argument("--runs", type=int, default=10, help="seeds per stage")
    parser.add_argument("--n-jobs", type=int, default=2, help="processes (the target: 2 cores)")
    parser.add_argument("--baseline-steps", type=int, default=None,
                        help="steps of the baseline timed per network (default: 300 scripted, "
                        "1000 online)")
    parser.add_argument("--schedule", default="independent",
                        choices=("independent", "curriculum", "both"))
    parser.add_argument("--downstream", action="store_true",
                        help="also run the three-cups test of every trained network")
    parser.add_argument("--teacher", default="{}",
                        help="JSON of DistalTeacher hyperparameters to change (default none)")
    parser.add_argument("--experience", default="{}",
                        help="JSON of ExperienceConfig (scripted) or OnlineExperience (online) "
                        "fields to change (default none)")
    args = parser.parse_args(argv)
    import json

    if args.baseline_steps is None:
        args.baseline_steps = 1000 if args.learning == "online" else 300
    if args.learning == "online":
        return _online(args)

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
