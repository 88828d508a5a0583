"""Benchmark: MPC time per control step, against CasADi + Ipopt and python-control.

Every side solves the same problem -- the gaze MPC of
:class:`mentaltrack.controllers.GazeMPC` (target bearing, pan centering and
rate penalties over ``H`` steps, rate and pan-angle limits, stage 3: locomotion
known and held over the horizon, turret and pan free) -- in one closed loop
round the circle of test locations (``--steps`` control steps, the robot's true
state fed back, warm-started from the previous plan shifted by one step):

``qp/daqp`` (the library's default)
    one Gauss-Newton QP (exact here: the residuals are affine in the rates)
    solved by CasADi's ``daqp`` plugin;
``qp/qrqp``
    the same QP solved by CasADi's ``qrqp``;
``sqpmethod``
    CasADi's SQP (``qrqp`` subproblems) on the nonlinear program;
``ipopt``
    CasADi + Ipopt on the nonlinear program (the baseline named by the issue);
``python-control``
    ``control.optimal.OptimalControlProblem`` on ``RobotModel.to_iosystem()``
    (SciPy SLSQP, finite differences), the same cost (with the last state's
    terms as its terminal cost, scaled by 1e3 for SLSQP's absolute tolerance)
    and constraints, only ``--control-steps`` steps at the horizons of
    ``--control-horizons`` (it takes seconds to a minute per solve). Its first
    command is checked against ours.

The time is that of one ``GazeMPC.command`` call (argument checks, solve,
limit checks, result) or one ``compute_trajectory`` call, per control step.
The rounds of the CasADi solvers are interleaved step by step, so a load on the
machine hits them alike. Target: median <= 0.5 ms at H = 20 for ``qp/daqp``.
Also printed: the loop's solver failures (must be 0), its largest target
bearing and whether any rate or joint limit was exceeded.

Run as ``python benchmarks/bench_mpc.py`` (``--help`` for the options).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

try:
    import mentaltrack  # noqa: F401
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mentaltrack.controllers import GazeMPC
from mentaltrack.dynamics import PAN
from mentaltrack.tasks import ThreeCupsScene

CASADI_SOLVERS = {
    "qp/daqp": {"method": "qp", "qp_solver": "daqp"},
    "qp/qrqp": {"method": "qp", "qp_solver": "qrqp"},
    "sqpmethod": {"method": "sqpmethod"},
    "ipopt": {"method": "ipopt"},
}
OURS = "qp/daqp"
#: Scale of the python-control cost (SLSQP's tolerance is absolute).
SCALE = 1e3


def closed_loop(horizon: int, steps: int) -> dict[str, dict]:
    """Run the CasADi solvers side by side round the circle; per-step times and checks."""
    scene = ThreeCupsScene()
    model = scene.robot_model()
    p = model.params
    target = scene.target
    locomotion = scene.circle_locomotion(15, model.dt)[:steps]
    ctrls = {name: GazeMPC(model, horizon=horizon, **kw) for name, kw in CASADI_SOLVERS.items()}
    for c in ctrls.values():
        c.build(target)
    state = {name: (scene.start_state(), None) for name in ctrls}
    out = {name: {"times": [], "fail": 0, "max_b": 0.0, "limits_ok": True, "first": []}
           for name in ctrls}
    rmax = np.array([p.turret_rate_max, p.pan_rate_max])
    lo, hi = p.pan_limits
    for u_m in locomotion:
        for name, c in ctrls.items():
            x, warm = state[name]
            t0 = time.perf_counter()
            sol = c.command(x, target, u_m, body_rotation=True, warm=warm)
            out[name]["times"].append(time.perf_counter() - t0)
            r = out[name]
            r["fail"] += not sol.ok
            r["first"].append(sol.joint_rates)
            raw_pan = x[PAN] + p.dt * sol.joint_rates[1]
            if np.any(np.abs(sol.joint_rates) > rmax + 1e-12) or not lo <= raw_pan <= hi:
                r["limits_ok"] = False
            x = model.f(x, np.array([u_m[0], u_m[1], *sol.joint_rates, 0.0]))
            r["max_b"] = max(r["max_b"], abs(float(model.bearing(x)[target])))
            state[name] = (x, sol.warm)
    return out


def python_control_loop(horizon: int, steps: int) -> dict:
    """The same MPC with control.optimal for a few steps; times and first commands."""
    import control.optimal as opt

    scene = ThreeCupsScene()
    model = scene.robot_model()
    p = model.params
    ref = GazeMPC(model, horizon=horizon)
    target = scene.target
    sys_ = model.to_iosystem()
    timepts = np.arange(horizon + 1) * model.dt
    qb, qc = ref.bearing_weight, ref.pan_centering_weight
    rt, rp = ref.turret_rate_weight, ref.pan_rate_weight

    # python-control sums L(x_k, u_k) for k < H and adds a terminal cost on x_H; ours
    # sums the state terms over x_1..x_H (x_0 is given) and the rates over u_0..u_{H-1}:
    # the same minimiser. Scaled by SCALE so that SLSQP's absolute tolerance is met
    # near the optimum (the minimiser does not change).
    def state_cost(x: np.ndarray) -> float:
        b = float(model.bearing(np.asarray(x, dtype=float))[target])
        return SCALE * (qb * b * b + qc * x[PAN] ** 2)

    def cost(x: np.ndarray, u: np.ndarray) -> float:
        return state_cost(x) + SCALE * (rt * u[2] ** 2 + rp * u[3] ** 2)

    def terminal(x: np.ndarray, u: np.ndarray) -> float:
        return state_cost(x)

    u_m = scene.circle_locomotion(15, model.dt)[0]
    big = 1e6
    lo_u = [u_m[0], u_m[1], -p.turret_rate_max, -p.pan_rate_max, 0.0]
    hi_u = [u_m[0], u_m[1], p.turret_rate_max, p.pan_rate_max, 0.0]
    lo_x = [-big, -big, -big, -big, p.pan_limits[0], -big]
    hi_x = [big, big, big, big, p.pan_limits[1], big]
    constraints = [
        opt.input_range_constraint(sys_, lo_u, hi_u),
        opt.state_range_constraint(sys_, lo_x, hi_x),
    ]
    guess = np.zeros((5, horizon + 1))
    guess[0], guess[1] = u_m[0], u_m[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ocp = opt.OptimalControlProblem(
            sys_, timepts, cost, trajectory_constraints=constraints, terminal_cost=terminal
        )
    x = scene.start_state()
    warm = None
    times, diffs, ok = [], [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = ocp.compute_trajectory(x, initial_guess=guess, print_summary=False)
        times.append(time.perf_counter() - t0)
        rates = np.asarray(res.inputs)[2:4, 0]
        sol = ref.command(x, target, u_m, body_rotation=True, warm=warm)
        warm = sol.warm
        diffs.append(float(np.abs(rates - sol.joint_rates).max()))
        ok.append(bool(res.success))
        inputs = np.asarray(res.inputs)
        guess = np.concatenate([inputs[:, 1:], inputs[:, -1:]], axis=1)
        x = model.f(x, np.array([u_m[0], u_m[1], *sol.joint_rates, 0.0]))
    return {"times": times, "diff": max(diffs), "ok": all(ok)}


def _ms(times: list[float]) -> tuple[float, float]:
    t = np.asarray(times) * 1e3
    return float(np.median(t)), float(np.percentile(t, 95))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table (returns 0 when the target is met)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="closed-loop control steps")
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 30])
    ap.add_argument("--control-steps", type=int, default=2,
                    help="python-control steps per horizon (0 to skip)")
    ap.add_argument("--control-horizons", type=int, nargs="*", default=[10, 20, 30],
                    help="horizons at which python-control runs (roughly 5 s per solve at"
                         " H = 10, 50 s at H = 20, 70 s at H = 30 on 2 cores)")
    args = ap.parse_args(argv)

    rows = []
    met = True
    print(f"MPC time per control step, {args.steps}-step closed loop round the circle"
          " (stage 3, warm-started)")
    print(f"{'solver':<16}{'H':>4}{'median ms':>11}{'p95 ms':>9}{'x ours':>9}"
          f"{'fails':>7}{'max|b| deg':>12}{'limits':>8}")
    for H in args.horizons:
        res = closed_loop(H, args.steps)
        base = _ms(res[OURS]["times"])[0]
        for name, r in res.items():
            med, p95 = _ms(r["times"])
            rows.append((name, H, med))
            print(f"{name:<16}{H:>4}{med:>11.3f}{p95:>9.3f}{med / base:>9.1f}"
                  f"{r['fail']:>7d}{math.degrees(r['max_b']):>12.4f}"
                  f"{'ok' if r['limits_ok'] else 'EXCEEDED':>8}")
            if name == OURS and (r["fail"] or not r["limits_ok"]):
                met = False
        agree = max(float(np.abs(np.asarray(r["first"]) - np.asarray(res[OURS]["first"])).max())
                    for r in res.values())
        print(f"{'':<16}{H:>4}  largest difference of first commands between CasADi solvers:"
              f" {agree:.2e} rad/s")
        if H == 20 and base > 0.5:
            met = False
        if args.control_steps > 0 and H in args.control_horizons:
            pc = python_control_loop(H, args.control_steps)
            med, p95 = _ms(pc["times"])
            print(f"{'python-control':<16}{H:>4}{med:>11.1f}{p95:>9.1f}{med / base:>9.0f}"
                  f"{'' if pc['ok'] else '  (not converged)':>7}  ({args.control_steps} steps;"
                  f" first command differs from ours by {pc['diff']:.1e} rad/s)")
    ours20 = [m for n, h, m in rows if n == OURS and h == 20]
    if ours20:
        verdict = "met" if met else "NOT met"
        print(f"target (qp/daqp median <= 0.5 ms at H = 20, no failure, limits kept): {verdict}"
              f" ({ours20[0]:.3f} ms)")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
