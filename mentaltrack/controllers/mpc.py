"""Optimal visual tracking: a CasADi model-predictive gaze controller.

:class:`GazeMPC` is the classical reference for the paper's *inverse model*: given
the robot's state ``x``, the locomotion ``u_m`` it is about to execute (the
efference copy, held constant over the horizon; zero when there is none) and the
target cup, it chooses the turret and pan rates over a horizon of ``H`` steps
that keep the target in the centre of view, and returns the first of them.

The internal *forward model* is the library's own ``f`` and ``g``
(:class:`mentaltrack.dynamics.RobotModel`) evaluated on CasADi symbols, with the
actuators' saturations (rate clipping, joint stops) replaced by explicit
constraints of the optimisation: the plan never relies on hitting a stop, so
the real robot executes it unclipped.

The redundancy of head and body -- the paper's many-to-one problem -- is
resolved by the cost: small rate penalties on each joint and a *pan-centering*
term that makes the turret (body) take the large, lasting rotations and leaves
the faster camera pan for the transients. In stage 1 (no body rotation) the
turret rate is fixed to zero and the centering term is dropped.

Solvers (``method``):

``"qp"`` (default)
    One Gauss--Newton step, solved by a CasADi ``conic`` QP plugin (``daqp`` by
    default). The base's trajectory over the horizon does not depend on the
    joint rates and the bearing is affine in the gaze angle, so the residuals
    are affine in the decision variables and the quadratic model is *exact*:
    one QP solve is the optimum of the nonlinear problem (tested against Ipopt).
``"sqpmethod"``
    CasADi's SQP (``qrqp`` subproblems) on the same nonlinear program.
``"ipopt"``
    Ipopt on the same nonlinear program (interior point).

All three are built once per configuration (cached at module level) and called
as ``casadi.Function`` objects, warm-started from the previous plan shifted by
one step; the warm start travels in :class:`MPCSolution.warm` (no hidden state).
A solver failure never raises: :meth:`GazeMPC.command` reports it (``ok=False``
with the solver's status) and returns a safe, limit-respecting fallback command.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mentaltrack.controllers.servo import GazeServo
from mentaltrack.dynamics import PAN, TURRET, RobotModel, RobotParams
from mentaltrack.dynamics._validation import (
    check_array,
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
    frozen_array,
)

__all__ = ["GazeMPC", "MPCSolution", "MPCWarmStart", "MPC_METHODS", "QP_SOLVERS"]

#: Optimisation methods of :class:`GazeMPC`.
MPC_METHODS: tuple[str, ...] = ("qp", "sqpmethod", "ipopt")
#: CasADi ``conic`` plugins accepted by ``method="qp"``.
QP_SOLVERS: tuple[str, ...] = ("daqp", "qrqp")

#: Rate limit given to the internal model's joints: the real limits are
#: constraints of the problem, so the model's own clipping must never act.
_FREE_RATE = 1e9
#: Tolerance on limits when checking a solver's answer, rad or rad/s.
_FEAS_TOL = 1e-6




@dataclass(frozen=True, eq=False)
class MPCWarmStart:
    """Warm start of :meth:`GazeMPC.command`: a plan and the solver's multipliers.

    Parameters
    ----------
    plan : array_like, shape (H, 2)
        Turret and pan rates over the horizon, rad/s (step 0 first).
    lam_x : array_like, shape (2 H,)
        Multipliers of the rate bounds, in the solver's variable order
        ``(turret_0, pan_0, turret_1, ...)``.
    lam_a : array_like, shape (n_con,)
        Multipliers of the joint-angle constraints.
    """

    plan: Any
    lam_x: Any
    lam_a: Any

    def __post_init__(self) -> None:
        plan = check_array("plan", self.plan, last=(2,), ndim=2)
        h = plan.shape[0]
        lam_x = check_array("lam_x", self.lam_x, last=(2 * h,), ndim=1)
        lam_a = check_array("lam_a", self.lam_a, ndim=1)
        object.__setattr__(self, "plan", frozen_array(plan))
        object.__setattr__(self, "lam_x", frozen_array(lam_x))
        object.__setattr__(self, "lam_a", frozen_array(lam_a))

    @property
    def horizon(self) -> int:
        """Number of steps ``H`` of the plan."""
        return int(self.plan.shape[0])

    def shifted(self) -> MPCWarmStart:
        """The warm start for the next step: everything moved one step earlier.

        Returns
        -------
        MPCWarmStart
            Plan and multipliers shifted by one step, the last step repeated.
        """
        plan = np.concatenate([self.plan[1:], self.plan[-1:]])
        lam_x = np.concatenate([self.lam_x[2:], self.lam_x[-2:]])
        lam_a = _shift(self.lam_a, self.lam_a.shape[0] // self.horizon)
        return _unchecked_warm(plan, lam_x, lam_a)


@dataclass(frozen=True, eq=False)
class MPCSolution:
    """Result of one :meth:`GazeMPC.command`.

    Attributes
    ----------
    joint_rates : numpy.ndarray, shape (2,)
        The command to execute now: turret and pan rates, rad/s (within the
        rate limits, and keeping both joints within their angle limits).
    gaze_rate : float
        ``u_v``, their sum, rad/s: the rate of the gaze relative to the base.
    plan : numpy.ndarray, shape (H, 2)
        The optimal turret and pan rates over the horizon, rad/s (on failure:
        the fallback command followed by the previous plan, shifted).
    predicted_bearing : numpy.ndarray, shape (H,)
        The target's bearing after each step of the plan, as the internal model
        predicts it, rad (positive to the right).
    cost : float
        Value of the cost (see :class:`GazeMPC`) of ``plan``, dimensionless.
    ok : bool
        Whether the solver succeeded; ``False`` means ``joint_rates`` is the
        fallback command.
    status : str
        The solver's return status.
    iterations : int
        Solver iterations (-1 when the solver does not count them).
    warm : MPCWarmStart
        Warm start for the *next* step (this plan shifted by one step).
    """

    joint_rates: np.ndarray
    gaze_rate: float
    plan: np.ndarray
    predicted_bearing: np.ndarray
    cost: float
    ok: bool
    status: str
    iterations: int
    warm: MPCWarmStart


# --------------------------------------------------------------------- building
@dataclass(frozen=True)
class _Key:
    """Everything a built solver depends on (hashable, for the module cache)."""

    params: RobotParams
    target_xy: tuple[float, float]
    landmark_height: float
    horizon: int
    method: str
    qp_solver: str
    max_iter: int | None


def _unchecked_warm(plan: np.ndarray, lam_x: np.ndarray, lam_a: np.ndarray) -> MPCWarmStart:
    """An :class:`MPCWarmStart` from arrays already checked (the inner loop)."""
    warm = object.__new__(MPCWarmStart)
    for name, value in (("plan", plan), ("lam_x", lam_x), ("lam_a", lam_a)):
        value = np.array(value, dtype=float)
        value.setflags(write=False)
        object.__setattr__(warm, name, value)
    return warm


class _Built:
    """CasADi objects for one configuration (never modified after construction).

    For ``method="qp"`` one CasADi function maps the packed vector
    ``z = (x0, u_m, sqrt_weights, w0, lam_x0, lam_a0, rate_bounds)`` to the QP's
    data and the target bearings along the warm-start plan, so that NumPy
    arrays are converted to CasADi once per step; the QP data go to the
    ``conic`` function as CasADi matrices.
    """

    def __init__(self, key: _Key) -> None:
        import casadi as ca

        p = key.params
        H = key.horizon
        inf = math.inf
        free = p.replace(
            turret_rate_max=_FREE_RATE,
            pan_rate_max=_FREE_RATE,
            tilt_rate_max=_FREE_RATE,
            turret_limits=(-inf, inf),
            pan_limits=(-inf, inf),
            tilt_limits=(-inf, inf),
        )
        inner = RobotModel(free, np.array([key.target_xy]), key.landmark_height)
        n = 2 * H
        w = ca.SX.sym("w", n)
        x0 = ca.SX.sym("x0", 6)
        u_m = ca.SX.sym("u_m", 2)
        sw = ca.SX.sym("sqrt_weights", 4)  # bearing, centering, turret rate, pan rate
        P = ca.vertcat(x0, u_m, sw)
        lim = p.joint_limits
        # joints with a finite limit are constrained at every step
        rows = [(j, k) for j, k in ((TURRET, 0), (PAN, 1)) if np.isfinite(lim[k]).any()]
        x = x0
        res, bear, con = [], [], []
        for k in range(H):
            x = inner.f(x, ca.vertcat(u_m, w[2 * k], w[2 * k + 1], 0.0))
            b = inner.g(x)[0]
            bear.append(b)
            res += [sw[0] * b, sw[1] * x[PAN], sw[2] * w[2 * k], sw[3] * w[2 * k + 1]]
            con += [x[j] for j, _ in rows]
        r = ca.vertcat(*res)
        bearings = ca.vertcat(*bear)
        c = ca.vertcat(*con) if con else ca.SX(0, 1)
        self.n = n
        self.n_con = int(c.shape[0])
        self.per_step = len(rows)
        self.horizon = H
        self.dt = p.dt
        self.method = key.method
        self.lbg = np.array([lim[k, 0] for _, k in rows] * H, dtype=float)
        self.ubg = np.array([lim[k, 1] for _, k in rows] * H, dtype=float)
        if key.method == "qp":
            lin = ca.Function(
                "mpc_lin", [P, w], [r, ca.jacobian(r, w), c, ca.jacobian(c, w), bearings]
            )
            nz = P.shape[0] + 3 * n + self.n_con
            z = ca.MX.sym("z", nz)
            i = P.shape[0]
            Pm, w0 = z[:i], z[i : i + n]
            lam_x0, lam_a0 = z[i + n : i + 2 * n], z[i + 2 * n : i + 2 * n + self.n_con]
            ubx = z[i + 2 * n + self.n_con :]
            r0, J, c0, A, b0 = lin(Pm, w0)
            Hm = ca.densify(2.0 * ca.mtimes(J.T, J))
            g = 2.0 * ca.mtimes(J.T, r0) - ca.mtimes(Hm, w0)
            offset = c0 - ca.mtimes(A, w0)
            outs = {
                "h": Hm, "g": g, "a": A, "lba": ca.DM(self.lbg) - offset,
                "uba": ca.DM(self.ubg) - offset, "lbx": -ubx, "ubx": ubx, "x0": w0,
                "lam_x0": lam_x0, "lam_a0": lam_a0,
            }
            self.qp_names = tuple(outs)
            self.prep = ca.Function(
                "mpc_qp_data", [z], [*outs.values(), b0], ["z"], [*outs, "bearings"]
            )
            self.solver = ca.conic(
                "mpc_qp", key.qp_solver, {"h": Hm.sparsity(), "a": A.sparsity()},
                _conic_options(key.qp_solver, key.max_iter),
            )
        else:
            self.prep = ca.Function("mpc_bearings", [P, w], [bearings], ["p", "w"], ["bearings"])
            nlp = {"x": w, "p": P, "f": ca.sumsqr(r), "g": c}
            self.solver = ca.nlpsol(
                "mpc_nlp", key.method, nlp, _nlp_options(key.method, key.max_iter)
            )

    def solve(
        self, pvec: np.ndarray, w0: np.ndarray, lam_x: np.ndarray, lam_a: np.ndarray,
        ubx: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Solve once: (rates w, lam_x, lam_a, target bearings along w, solver stats)."""
        if self.method == "qp":
            d = self.prep(np.concatenate([pvec, w0, lam_x, lam_a, ubx]))
            sol = self.solver.call(dict(zip(self.qp_names, d[:-1], strict=True)))
            stats = self.solver.stats()
            w = np.array(sol["x"].nonzeros())
            dw = (w - w0).reshape(-1, 2).sum(axis=1)
            # the bearing is affine in the rates: b(w) = b(w0) + dt * cumsum(gaze rate change)
            b = np.array(d[-1].nonzeros()) + self.dt * np.cumsum(dw)
            lam = np.array(sol["lam_x"].nonzeros()), np.array(sol["lam_a"].nonzeros())
            return w, lam[0], lam[1], b, stats
        sol = self.solver(
            x0=w0, p=pvec, lbx=-ubx, ubx=ubx, lbg=self.lbg, ubg=self.ubg,
            lam_x0=lam_x, lam_g0=lam_a,
        )
        stats = self.solver.stats()
        w = np.array(sol["x"].nonzeros())
        b = np.array(self.prep(pvec, w).nonzeros())
        return (w, np.array(sol["lam_x"].nonzeros()), np.array(sol["lam_g"].nonzeros()), b,
                stats)


def _conic_options(name: str, max_iter: int | None) -> dict:
    if name == "daqp":
        opts: dict = {"error_on_fail": False}
        if max_iter is not None:
            opts["daqp"] = {"iter_limit": max_iter}
        return opts
    opts = {"error_on_fail": False, "print_iter": False, "print_header": False,
            "print_info": False}
    if max_iter is not None:
        opts["max_iter"] = max_iter
    return opts


def _nlp_options(method: str, max_iter: int | None) -> dict:
    if method == "sqpmethod":
        opts: dict = {
            "error_on_fail": False, "qpsol": "qrqp",
            "qpsol_options": {"error_on_fail": False, "print_iter": False,
                              "print_header": False, "print_info": False},
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "tol_pr": 1e-10, "tol_du": 1e-10,
        }
        if max_iter is not None:
            opts["max_iter"] = max_iter
        return opts
    ipopt: dict = {"print_level": 0, "sb": "yes", "tol": 1e-12, "warm_start_init_point": "yes",
                   "mu_strategy": "adaptive"}
    if max_iter is not None:
        ipopt["max_iter"] = max_iter
    return {"error_on_fail": False, "print_time": False, "ipopt": ipopt}


@functools.lru_cache(maxsize=64)
def _build(key: _Key) -> _Built:
    return _Built(key)


# ------------------------------------------------------------------- controller
@dataclass(frozen=True, eq=False)
class GazeMPC:
    """Model-predictive visual-tracking controller over the robot's own ``f`` and ``g``.

    Parameters
    ----------
    model : RobotModel
        The internal model: robot parameters (step, rate and angle limits) and
        the landmarks (cup centres) whose bearing the controller tracks.
    horizon : int
        Number of steps ``H`` planned (>= 1).
    bearing_weight : float
        Weight :math:`q_b` of the squared target bearing at each step, rad^-2 (> 0).
    pan_centering_weight : float
        Weight :math:`q_c` of the squared pan angle at each step, rad^-2 (>= 0):
        the head/body split cost. Ignored when the body does not serve the gaze.
    turret_rate_weight, pan_rate_weight : float
        Weights :math:`r_t, r_p` of the squared joint rates, (rad/s)^-2 (> 0).
    method : {"qp", "sqpmethod", "ipopt"}
        How the problem is solved (see the module docstring).
    qp_solver : {"daqp", "qrqp"}
        CasADi ``conic`` plugin used by ``method="qp"``: ``daqp`` (dual
        active set, dense; the fastest here) or ``qrqp`` (CasADi's own active
        set, sparse QR).
    max_iter : int or None
        Iteration limit passed to the solver (>= 0; 0 forces a failure, which
        is useful to test the fallback); ``None`` keeps the solver's default.
    fallback_gain : float
        Gain of the proportional servo used as the fallback command, in (0, 1].

    Notes
    -----
    With decision variables :math:`w = (\\dot\\phi_k, \\dot\\psi_k)_{k=0}^{H-1}`
    (turret and pan rates; tilt rate 0), the locomotion :math:`u_m` held
    constant and :math:`x_{k+1} = f(x_k, (u_m, \\dot\\phi_k, \\dot\\psi_k, 0))`
    from :math:`x_0 = x`, the controller solves

    .. math::

        \\min_w \\sum_{k=1}^{H} \\left(q_b\\, b_t(x_k)^2 + q_c\\, \\psi_k^2\\right)
        + \\sum_{k=0}^{H-1} \\left(r_t \\dot\\phi_k^2 + r_p \\dot\\psi_k^2\\right)

    subject to :math:`|\\dot\\phi_k| \\le \\dot\\phi_{max}`,
    :math:`|\\dot\\psi_k| \\le \\dot\\psi_{max}` (``RobotParams.rate_limits``) and
    every finite joint-angle limit at every step (``RobotParams.joint_limits``);
    :math:`b_t = g(x)` is the target's bearing. Without body rotation,
    :math:`\\dot\\phi_k = 0` and :math:`q_c = 0`.

    Because the base's trajectory does not depend on :math:`w` and
    :math:`b_t(x_k) = b_t^0(x_k) + dt \\sum_{i<k} (\\dot\\phi_i + \\dot\\psi_i)`,
    every residual is affine in :math:`w`: the Gauss--Newton quadratic model is
    exact and ``method="qp"`` reaches the optimum in one QP.

    **Fallback.** When the solver fails (status not successful, a non-finite
    answer, or an answer outside the limits by more than 1e-6) the command is
    the proportional servo :class:`~mentaltrack.controllers.GazeServo` on the
    target's predicted bearing, given to the turret when it serves the gaze and
    otherwise to the pan, each rate clipped to its limit and to the rates that
    keep its joint within its angle limits next step (moving it back inside at
    full rate when it is already outside).
    """

    model: RobotModel
    horizon: int = 20
    bearing_weight: float = 1.0
    pan_centering_weight: float = 0.01
    turret_rate_weight: float = 1e-3
    pan_rate_weight: float = 1e-3
    method: str = "qp"
    qp_solver: str = "daqp"
    max_iter: int | None = None
    fallback_gain: float = 0.5
    _limits: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, RobotModel):
            raise TypeError(f"model must be a RobotModel, got {type(self.model).__name__}")
        if self.model.n_landmarks < 1:
            raise ValueError("model must have at least one landmark, got 0")
        object.__setattr__(self, "horizon", check_int("horizon", self.horizon, minimum=1))
        object.__setattr__(
            self, "bearing_weight", check_positive("bearing_weight", self.bearing_weight)
        )
        object.__setattr__(
            self, "pan_centering_weight",
            check_nonnegative("pan_centering_weight", self.pan_centering_weight),
        )
        for name in ("turret_rate_weight", "pan_rate_weight"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name, allowed in (("method", MPC_METHODS), ("qp_solver", QP_SOLVERS)):
            value = getattr(self, name)
            if not isinstance(value, str):
                raise TypeError(f"{name} must be a str, got {value!r}")
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        if self.max_iter is not None:
            object.__setattr__(self, "max_iter", check_int("max_iter", self.max_iter, minimum=0))
        object.__setattr__(
            self, "fallback_gain",
            check_interval("fallback_gain", self.fallback_gain, 0.0, 1.0, closed=(False, True)),
        )
        p = self.model.params
        object.__setattr__(
            self, "_limits",
            (p.dt, float(p.turret_rate_max), float(p.pan_rate_max), p.joint_limits[:2].copy()),
        )

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self.model.params.dt

    def _key(self, target: int) -> _Key:
        xy = self.model.landmarks[target]
        return _Key(
            self.model.params, (float(xy[0]), float(xy[1])), float(self.model.landmark_height),
            self.horizon, self.method, self.qp_solver if self.method == "qp" else "", self.max_iter,
        )

    def build(self, target: int = 0) -> None:
        """Build (and cache) the solver for one target now rather than at the first command.

        Parameters
        ----------
        target : int
            Index of the landmark to track.
        """
        _build(self._key(self._check_target(target)))

    def _check_target(self, target: Any) -> int:
        t = check_int("target", target, minimum=0)
        if t >= self.model.n_landmarks:
            raise ValueError(
                f"target must be < the number of landmarks {self.model.n_landmarks}, got {t}"
            )
        return t

    def command(
        self,
        x: Any,
        target: int,
        locomotion: Any = None,
        *,
        body_rotation: bool = True,
        warm: MPCWarmStart | None = None,
    ) -> MPCSolution:
        """Optimal turret and pan rates that keep the target in the centre of view.

        Parameters
        ----------
        x : array_like, shape (6,)
            Current state (believed or true), see
            :data:`mentaltrack.dynamics.STATE_NAMES`.
        target : int
            Index of the landmark to keep centred.
        locomotion : array_like of shape (2,), or None
            ``(v, omega)`` about to be executed (m/s, rad/s), held constant over
            the horizon; ``None`` means none known (zero).
        body_rotation : bool
            Whether the turret serves the gaze (stages 2-3); when ``False`` its
            rate is fixed to 0 (stage 1).
        warm : MPCWarmStart or None
            Warm start, usually the previous solution's ``warm``; ``None``
            starts from rest.

        Returns
        -------
        MPCSolution
            Never raises on a solver failure: ``ok`` is ``False`` and the
            command is the fallback (see Notes of :class:`GazeMPC`).
        """
        x = check_array("x", x, last=(6,), ndim=1)
        t = self._check_target(target)
        u_m = np.zeros(2) if locomotion is None else check_array(
            "locomotion", locomotion, last=(2,), ndim=1
        )
        if not isinstance(body_rotation, (bool, np.bool_)):
            raise TypeError(f"body_rotation must be a bool, got {body_rotation!r}")
        H = self.horizon
        if warm is not None:
            if not isinstance(warm, MPCWarmStart):
                raise TypeError(f"warm must be an MPCWarmStart or None, got {type(warm).__name__}")
            if warm.horizon != H:
                raise ValueError(
                    f"warm must have horizon {H}, got a plan of shape {warm.plan.shape}"
                )
        built = _build(self._key(t))
        _, rt_max, rp_max, _ = self._limits
        ubx = np.tile([rt_max if body_rotation else 0.0, rp_max], H)
        sw = np.sqrt([
            self.bearing_weight,
            self.pan_centering_weight if body_rotation else 0.0,
            self.turret_rate_weight,
            self.pan_rate_weight,
        ])
        pvec = np.concatenate([x, u_m, sw])
        if warm is not None and warm.lam_a.shape == (built.n_con,):
            w0 = np.clip(warm.plan.ravel(), -ubx, ubx)
            lam_x, lam_a = warm.lam_x, warm.lam_a
        else:
            w0, lam_x, lam_a = np.zeros(built.n), np.zeros(built.n), np.zeros(built.n_con)
        try:
            w, lx, la, b, stats = built.solve(pvec, w0, lam_x, lam_a, ubx)
            status = str(stats.get("return_status", ""))
            iterations = int(stats.get("iter_count", -1))
            ok = bool(stats.get("success", False))
        except RuntimeError as exc:  # a CasADi error: report it, never raise mid-experiment
            w = lx = la = b = np.full(1, np.nan)
            lines = str(exc).strip().splitlines() or [""]
            status, iterations, ok = "error: " + lines[-1], -1, False
        if ok and not self._feasible(x, w, lx, la, b, ubx):
            ok = False
            status += " (answer rejected: non-finite or outside the limits)"
        if ok:
            plan = w.reshape(H, 2)
            rates = self._clip_rates(x, plan[0], body_rotation)
            predicted = (b + math.pi) % (2.0 * math.pi) - math.pi
            warm_next = _unchecked_warm(
                np.concatenate([plan[1:], plan[-1:]]),
                np.concatenate([lx[2:], lx[-2:]]),
                _shift(la, built.per_step),
            )
        else:
            rates = self._fallback(x, t, u_m, body_rotation)
            prev = warm.shifted().plan if warm is not None else np.zeros((H, 2))
            plan = np.concatenate([rates[None, :], prev[1:]])
            predicted = self._simulate_bearing(x, u_m, plan, t)
            warm_next = _unchecked_warm(
                np.concatenate([plan[1:], plan[-1:]]), np.zeros(built.n), np.zeros(built.n_con)
            )
        return MPCSolution(
            joint_rates=frozen_array(rates),
            gaze_rate=float(rates[0] + rates[1]),
            plan=frozen_array(plan),
            predicted_bearing=frozen_array(predicted),
            cost=self._cost(x, plan, predicted, sw),
            ok=ok,
            status=status,
            iterations=iterations,
            warm=warm_next,
        )

    # ------------------------------------------------------------ helpers
    def _feasible(
        self, x: np.ndarray, w: np.ndarray, lx: np.ndarray, la: np.ndarray, b: np.ndarray,
        ubx: np.ndarray,
    ) -> bool:
        """Whether a solver's answer is finite and within every limit (to 1e-6)."""
        if not (np.isfinite(w).all() and np.isfinite(lx).all() and np.isfinite(la).all()
                and np.isfinite(b).all()):
            return False
        if w.shape != ubx.shape or (np.abs(w) > ubx + _FEAS_TOL).any():
            return False
        dt, _, _, jl = self._limits
        joints = x[[TURRET, PAN]] + dt * np.cumsum(w.reshape(-1, 2), axis=0)
        return bool(((joints >= jl[:, 0] - _FEAS_TOL) & (joints <= jl[:, 1] + _FEAS_TOL)).all())

    def _clip_rates(self, x: np.ndarray, rates: np.ndarray, body_rotation: bool) -> np.ndarray:
        """Clip rates to their limits and to what keeps each joint within its angle limits."""
        dt, rt_max, rp_max, jl = self._limits
        q = x[[TURRET, PAN]]
        rmax = np.array([rt_max if body_rotation else 0.0, rp_max])
        out = np.clip(np.asarray(rates, dtype=float), (jl[:, 0] - q) / dt, (jl[:, 1] - q) / dt)
        out = np.clip(out, -rmax, rmax)
        if not body_rotation:
            out[0] = 0.0
        return out

    def _fallback(
        self, x: np.ndarray, target: int, u_m: np.ndarray, body_rotation: bool
    ) -> np.ndarray:
        """The proportional servo's command, limited (see Notes of the class)."""
        m = self.model.n_landmarks
        y = self.model.g(x)
        b, r = float(y[target]), float(y[m + target])
        dt, rt_max, rp_max, _ = self._limits
        servo = GazeServo(dt=dt, gain=self.fallback_gain, max_rate=rt_max + rp_max)
        gb = float(x[TURRET] + x[PAN])
        if r > 0.0 and np.any(u_m != 0.0):
            u_v = float(servo.command(b, target_range=r, gaze_in_body=gb, efference_copy=u_m))
        else:
            u_v = float(servo.command(b))
        if body_rotation:
            turret = float(np.clip(u_v, -rt_max, rt_max))
            rates = np.array([turret, u_v - turret])
        else:
            rates = np.array([0.0, u_v])
        return self._clip_rates(x, rates, body_rotation)

    def _simulate_bearing(
        self, x: np.ndarray, u_m: np.ndarray, plan: np.ndarray, target: int
    ) -> np.ndarray:
        """Target bearing after each step of a plan, by the NumPy model (fallback path)."""
        inputs = np.zeros((plan.shape[0], 5))
        inputs[:, :2] = u_m
        inputs[:, 2:4] = plan
        _, ys = self.model.simulate(x, inputs)
        return ys[1:, target]

    def _cost(self, x: np.ndarray, plan: np.ndarray, b: np.ndarray, sw: np.ndarray) -> float:
        """The cost of a plan whose target bearings are ``b`` (see Notes of the class)."""
        pan = x[PAN] + self.dt * np.cumsum(plan[:, 1])
        terms = (sw[0] * b, sw[1] * pan, sw[2] * plan[:, 0], sw[3] * plan[:, 1])
        return float(sum(np.dot(v, v) for v in terms))


def _shift(lam_a: np.ndarray, per_step: int) -> np.ndarray:
    """Multipliers of the joint constraints moved one step earlier, the last repeated."""
    if per_step == 0 or lam_a.size == 0:
        return lam_a
    return np.concatenate([lam_a[per_step:], lam_a[-per_step:]])
