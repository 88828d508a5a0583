"""Benchmark: the MPC step, ours against CasADi (daqp, Ipopt) and python-control.

Every side solves the same problem -- the gaze MPC of
:class:`mentaltrack.controllers.GazeMPC` (target bearing, pan centering and
rate penalties over ``H`` steps, rate and pan-angle limits; stage 3: the
locomotion known and held over the horizon, turret and pan free) -- at every
step of one closed loop round the circle of test locations (``--steps``
control steps from the start state, the true state fed back). Ours drives the
loop; at each step every solver solves the same problem on the same state,
warm-started from its own previous solution shifted by one step, and the
solvers' calls are interleaved step by step, so that a load on the machine
hits them alike:

``ours``
    ``GazeMPC(model)``: the library's dense Goldfarb--Idnani dual active-set
    method on the condensed QP (NumPy; Hessian factorised once, warm active set);
``casadi daqp``
    ``qp_solver="daqp"``: the same QP built by CasADi from the robot's CasADi
    functions and solved by the ``daqp`` plugin (the previous default);
``casadi ipopt``
    ``method="ipopt"``: CasADi + Ipopt on the nonlinear programme;
``python-control``
    ``control.optimal.OptimalControlProblem`` on ``RobotModel.to_iosystem()``
    (SciPy SLSQP with finite differences), the same cost (the last state's
    terms as its terminal cost, scaled by 1e3 for SLSQP's absolute tolerance)
    and constraints, only ``--control-steps`` steps (default 2) at each horizon
    of ``--control-horizons``: it takes seconds to a minute per solve.

``--extra`` adds the other CasADi plugins of this build (qrqp, osqp, qpoases,
hpipm, proxqp, highs, and sqpmethod). The time is that of one
``GazeMPC.command`` call (argument checks, solve, limit checks, result) or one
``compute_trajectory`` call. Also printed: failures (must be 0), whether a rate
or joint limit was exceeded, and the largest difference of each solver's first
command from Ipopt's over the loop.

Target at H = 20 for ``ours``: median <= 0.1 ms, p95 <= 0.2 ms, 0 failures,
limits kept, first command equal to Ipopt's to 1e-6.

Measured in one sitting (``python benchmarks/bench_mpc.py --profile``; 2 cores
shared with other sessions, load average 3-7; 5 rounds of 300 steps per CasADi
solver and ours, 2 solves per horizon for python-control; medians move by
10-20 % from run to run on this machine)::

    solver               H  median ms    p95 ms   x ours  fails  limits   |first - ipopt| rad/s
    ours                10      0.091     0.156      1.0      0      ok                 5.7e-11
    casadi daqp         10      0.177     0.381      1.9      0      ok                 5.7e-11
    casadi ipopt        10      1.560     2.348     17.1      0      ok                 0.0e+00
    python-control      10     5587.2    7053.2    61352   (2 solves; vs ours 3.1e-05)
    ours                20      0.086     0.143      1.0      0      ok                 5.4e-11
    casadi daqp         20      0.225     1.366      2.6      0      ok                 5.4e-11
    casadi ipopt        20      2.143     7.404     25.0      0      ok                 0.0e+00
    python-control      20    32015.2   42528.4   373096   (2 solves; vs ours 6.6e-05)
    ours                30      0.091     0.167      1.0      0      ok                 5.4e-11
    casadi daqp         30      0.374     0.899      4.1      0      ok                 5.4e-11
    casadi ipopt        30      2.667     7.019     29.3      0      ok                 0.0e+00
    python-control      30   119385.7  128303.6  1311880   (2 solves; vs ours 1.1e-04)
    target at H = 20 (...): met (median 0.086 ms, p95 0.143 ms, 0 failures, |first - ipopt| 5.4e-11)

No limit binds on this loop once the head is on the target (ours changes its
active set at none of the 300 steps); ``--start-offset 90`` starts the target
90 degrees off, so that the rates saturate over the first steps: the median is
unchanged and the p95 rises to about 0.18 ms (the first, cold step makes 19
active-set changes; after it the warm start, the shifted active set, is right).
python-control's SLSQP stops 3e-5 to 1e-4 rad/s from the optimum (finite
differences, its tolerance), the CasADi solvers within 1e-10.

Where a step of ours goes (wall time per segment of ``GazeMPC.command``, median
of 3000 steps, instrumented with ``time.perf_counter_ns``; total 89 us): the
argument checks 6 us; clipping the locomotion, the warm plan and the bounds 5
us; the target's bearings along the base's path with the head still (the exact
chord of each step, complex arithmetic) 20 us and their unwrapping along the
warm plan 6 us; the QP proper -- the unconstrained optimum (one matrix-vector
product), the check that no limit is violated, the multipliers -- 18 us; the
status, the clip of the command and the wrap of the bearings 6 us; the
shifted, validated warm start 14 us; the result (read-only copies, the cost)
11 us. cProfile's top lines by own time (``--profile``, 3000 commands;
cProfile's overhead inflates every line alike)::

    ncalls  tottime  cumtime  function
      3000    0.161    1.312  mpc.py(GazeMPC.command)
      3000    0.101    0.250  mpc.py(_head_still_bearing)
     15000    0.096    0.175  _validation.py(check_array)
      3000    0.073    0.233  mpc.py(_GazeQP.solve)
      3000    0.065    0.150  mpc.py(_dual_active_set)
      9000    0.057    0.058  mpc.py(_shift)
      3000    0.055    0.066  backends.py(NumpyOps.sinc)
      3000    0.045    0.046  mpc.py(_GazeQP.bounds)
      3000    0.042    0.044  mpc.py(GazeMPC._cost)

About 60 small NumPy calls of 1-2 us each on this machine: that per-call
overhead, not the arithmetic (40 x 20 and 60 x 40 matrix-vector products), sets
the floor; the QP itself is a fifth of the step.

Run as ``python benchmarks/bench_mpc.py`` (``--help`` for the options).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import math
import pstats
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    import mentaltrack  # noqa: F401
except ImportError:  # run from a source checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mentaltrack.controllers import GazeMPC
from mentaltrack.dynamics import PAN, THETA
from mentaltrack.tasks import ThreeCupsScene

OURS = "ours"
REFERENCE = "casadi ipopt"
SOLVERS: dict[str, dict] = {
    OURS: {},
    "casadi daqp": {"qp_solver": "daqp"},
    REFERENCE: {"method": "ipopt"},
}
EXTRA: dict[str, dict] = {
    "casadi qrqp": {"qp_solver": "qrqp"},
    "casadi osqp": {"qp_solver": "osqp"},
    "casadi qpoases": {"qp_solver": "qpoases"},
    "casadi hpipm": {"qp_solver": "hpipm"},
    "casadi proxqp": {"qp_solver": "proxqp"},
    "casadi highs": {"qp_solver": "highs"},
    "casadi sqpmethod": {"method": "sqpmethod"},
}
#: Scale of the python-control cost (SLSQP's tolerance is absolute).
SCALE = 1e3
#: Targets of ``ours`` at H = 20.
TARGET_MEDIAN_MS, TARGET_P95_MS, TARGET_AGREEMENT = 0.1, 0.2, 1e-6


@dataclass
class LoopResult:
    """One solver's record over the closed loop."""

    times: list[float] = field(default_factory=list)  # s per command
    failures: int = 0
    limits_kept: bool = True
    first: list[np.ndarray] = field(default_factory=list)  # (2,) first command per step
    iterations: list[int] = field(default_factory=list)  # solver iterations per step


def closed_loop(
    horizon: int, steps: int, solvers: dict[str, dict], rounds: int = 1,
    start_offset: float = 0.0,
) -> dict[str, LoopResult]:
    """Every solver at every step of the loop driven by the first solver of ``solvers``.

    Parameters
    ----------
    horizon : int
        ``H``.
    steps : int
        Control steps round the circle (at most 300: 20 locations x 15 steps).
    solvers : dict of str to dict
        Name -> keyword arguments of :class:`GazeMPC`; the first drives the loop.
    rounds : int
        Timed passes over the loop per solver, taken in turn (solver 1, solver 2,
        ..., solver 1, ...), each pass warm-started along the loop from rest.
    start_offset : float
        Heading added to the start state, rad: the target starts that far off
        the centre of view, so that the first steps saturate the rates.

    Returns
    -------
    dict of str to LoopResult
        Per solver: the times of all its passes, and from its first pass the
        failures, whether every limit was kept and the first commands.
    """
    scene = ThreeCupsScene()
    model = scene.robot_model()
    p = model.params
    target = scene.target
    locomotion = scene.circle_locomotion(15, model.dt)[:steps]
    ctrls = {name: GazeMPC(model, horizon=horizon, **kw) for name, kw in solvers.items()}
    for c in ctrls.values():
        c.build(target)
    # the loop, closed by the first solver
    driver = next(iter(ctrls.values()))
    x, warm, states = scene.start_state(), None, []
    x[THETA] += start_offset
    for u_m in locomotion:
        states.append(x)
        sol = driver.command(x, target, u_m, body_rotation=True, warm=warm)
        warm = sol.warm
        x = model.f(x, np.array([u_m[0], u_m[1], *sol.joint_rates, 0.0]))
    out = {name: LoopResult() for name in ctrls}
    rmax = np.array([p.turret_rate_max, p.pan_rate_max])
    lo, hi = p.pan_limits
    for round_ in range(rounds):
        for name, c in ctrls.items():
            r, warm = out[name], None
            for x, u_m in zip(states, locomotion, strict=True):
                t0 = time.perf_counter()
                sol = c.command(x, target, u_m, body_rotation=True, warm=warm)
                r.times.append(time.perf_counter() - t0)
                warm = sol.warm
                if round_ > 0:
                    continue
                r.failures += not sol.ok
                r.first.append(sol.joint_rates)
                r.iterations.append(sol.iterations)
                raw_pan = x[PAN] + p.dt * sol.joint_rates[1]
                if np.any(np.abs(sol.joint_rates) > rmax + 1e-12) or not lo <= raw_pan <= hi:
                    r.limits_kept = False
    return out


def python_control_loop(horizon: int, steps: int) -> dict:
    """The same MPC with control.optimal for a few steps of the loop; times and commands."""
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


def profile_ours(horizon: int, steps: int, lines: int = 14) -> str:
    """cProfile's top lines (by own time) of ours over ``steps`` commands of the loop."""
    scene = ThreeCupsScene()
    model = scene.robot_model()
    ctrl = GazeMPC(model, horizon=horizon)
    ctrl.build(scene.target)
    locomotion = scene.circle_locomotion(15, model.dt)
    x, warm, calls = scene.start_state(), None, []
    for u_m in locomotion[:steps]:
        calls.append((x, u_m, warm))
        sol = ctrl.command(x, scene.target, u_m, warm=warm)
        warm = sol.warm
        x = model.f(x, np.array([u_m[0], u_m[1], *sol.joint_rates, 0.0]))
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(10):
        for x, u_m, warm in calls:
            ctrl.command(x, scene.target, u_m, warm=warm)
    prof.disable()
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(lines)
    return text.getvalue()


def _ms(times: list[float]) -> tuple[float, float]:
    t = np.asarray(times) * 1e3
    return float(np.median(t)), float(np.percentile(t, 95))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table (returns 0 when the target is met)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="closed-loop control steps")
    ap.add_argument("--rounds", type=int, default=5,
                    help="timed passes over the loop per solver, taken in turn")
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 30])
    ap.add_argument("--extra", action="store_true",
                    help="also the other CasADi plugins (qrqp, osqp, qpoases, hpipm, proxqp,"
                         " highs) and sqpmethod")
    ap.add_argument("--control-steps", type=int, default=2,
                    help="python-control solves per horizon (0 to skip)")
    ap.add_argument("--control-horizons", type=int, nargs="*", default=[10, 20, 30],
                    help="horizons at which python-control runs (roughly 5 s per solve at"
                         " H = 10, 50 s at H = 20, 70 s at H = 30 on 2 cores)")
    ap.add_argument("--start-offset", type=float, default=0.0,
                    help="target this far off the centre of view at the start, deg (limits bind"
                         " over the first steps)")
    ap.add_argument("--profile", action="store_true",
                    help="print cProfile's top lines of ours at H = 20")
    args = ap.parse_args(argv)
    solvers = dict(SOLVERS, **(EXTRA if args.extra else {}))

    verdict: list[str] = []
    print(f"MPC time per control step, {args.steps}-step closed loop round the circle"
          " (stage 3, warm-started; ours drives the loop, every solver solves each step)")
    print(f"{'solver':<18}{'H':>4}{'median ms':>11}{'p95 ms':>10}{'x ours':>9}"
          f"{'fails':>7}{'limits':>8}{'|first - ipopt| rad/s':>24}")
    for H in args.horizons:
        res = closed_loop(H, args.steps, solvers, args.rounds, math.radians(args.start_offset))
        base = _ms(res[OURS].times)[0]
        ref_first = np.asarray(res[REFERENCE].first)
        for name, r in res.items():
            med, p95 = _ms(r.times)
            gap = float(np.abs(np.asarray(r.first) - ref_first).max())
            print(f"{name:<18}{H:>4}{med:>11.3f}{p95:>10.3f}{med / base:>9.1f}"
                  f"{r.failures:>7d}{'ok' if r.limits_kept else 'EXCEEDED':>8}{gap:>24.1e}")
            if name == OURS and H == 20:
                met = (med <= TARGET_MEDIAN_MS and p95 <= TARGET_P95_MS and r.failures == 0
                       and r.limits_kept and gap <= TARGET_AGREEMENT)
                verdict.append(
                    f"target at H = 20 (ours: median <= {TARGET_MEDIAN_MS} ms, p95 <="
                    f" {TARGET_P95_MS} ms, 0 failures, limits kept, first command = Ipopt's to"
                    f" {TARGET_AGREEMENT:g}): {'met' if met else 'NOT met'} (median {med:.3f} ms,"
                    f" p95 {p95:.3f} ms, {r.failures} failures, |first - ipopt| {gap:.1e})"
                )
        changes = np.asarray(res[OURS].iterations)
        print(f"{'':<18}{H:>4}  ours changed its active set at {np.count_nonzero(changes)} of"
              f" {changes.size} steps (at most {changes.max()} changes in a step)")
        if args.control_steps > 0 and H in args.control_horizons:
            pc = python_control_loop(H, args.control_steps)
            med, p95 = _ms(pc["times"])
            note = "" if pc["ok"] else ", not converged"
            print(f"{'python-control':<18}{H:>4}{med:>11.1f}{p95:>10.1f}{med / base:>9.0f}"
                  f"   ({args.control_steps} solves{note}; first command differs from ours by"
                  f" {pc['diff']:.1e} rad/s)")
    print("\n".join(verdict))
    if args.profile:
        print(f"\ncProfile of ours, H = 20, {10 * min(args.steps, 300)} commands:")
        print(profile_ours(20, min(args.steps, 300)))
    return 0 if all(": met" in v for v in verdict) else 1


if __name__ == "__main__":
    sys.exit(main())
