"""Optimal visual tracking: a model-predictive gaze controller over the robot's own model.

:class:`GazeMPC` is the classical reference for the paper's *inverse model*: given
the robot's state ``x``, the locomotion ``u_m`` it is about to execute (the
efference copy, held constant over the horizon; zero when there is none) and the
target cup, it chooses the turret and pan rates over a horizon of ``H`` steps
that keep the target in the centre of view, and returns the first of them.

The internal *forward model* is the library's own ``f`` and ``g``
(:class:`mentaltrack.dynamics.RobotModel`), with the actuators' saturations
(rate clipping, joint stops) replaced by explicit constraints of the
optimisation: the plan never relies on hitting a stop, so the real robot
executes it unclipped.

The redundancy of head and body -- the paper's many-to-one problem -- is
resolved by the cost: small rate penalties on each joint and a *pan-centering*
term that makes the turret (body) take the large, lasting rotations and leaves
the faster camera pan for the transients. In stage 1 (no body rotation) the
turret rate is fixed to zero and the centering term is dropped.

**The problem is a convex QP.** The base's path over the horizon does not
depend on the joint rates, and the target's bearing is affine in the gaze
angle, so every residual of the cost is affine in the rates and every
constraint linear: the problem is a strictly convex quadratic programme whose
Hessian depends only on the weights, the horizon and ``dt`` -- never on the
state (:doc:`/derivations/mpc`).

**Solvers.** ``method="qp"`` (default) solves that QP, by the solver named
``qp_solver``:

``"goldfarb_idnani"`` (default)
    The library's own dense dual active-set method (Goldfarb & Idnani 1983) in
    NumPy on the *condensed* QP: the Hessian is factorised once per
    configuration, the unconstrained optimum is one matrix-vector product, and
    the active set of the previous step, shifted, is the warm start. Exact (it
    ends on the optimum's active set and solves its KKT system), tested against
    CasADi's solvers to 1e-9.
any CasADi ``conic`` plugin of this build
    ``"daqp"``, ``"qrqp"``, ``"osqp"``, ``"qpoases"``, ``"hpipm"``,
    ``"proxqp"``, ``"highs"``, ... on the same QP, built symbolically from the
    robot's CasADi functions (the reference the benchmark compares against).

``method`` may instead name a CasADi ``nlpsol`` plugin (``"sqpmethod"``,
``"ipopt"``, ...): the same problem as a nonlinear programme, solved from the
warm start. An SQP method's subproblem solver is its ``"qpsol"`` option.

``solver_options`` is passed through to the CasADi plugin, merged over the
library's defaults (which silence the solver's printing and set tolerances
tight enough for the answers of all solvers to agree to 1e-6), nested
dictionaries key by key.

**Status.** Whatever the solver, :attr:`MPCSolution.status
<mentaltrack.controllers.MPCSolution.status>` is one of
:data:`~mentaltrack.controllers.MPC_STATUSES`: ``"solved"``; ``"iteration_limit"`` (stopped at
``max_iter`` or the solver's own limit); ``"infeasible"`` (no plan meets every
limit, e.g. a joint already beyond its stop); ``"rejected"`` (a CasADi solver
reported success but its answer is not finite or breaks a limit by more than
1e-6; the library's own solver stops only once no limit is broken by more than
1e-10); ``"failed"`` (any other failure the solver reported); ``"error"`` (the
solver raised). ``MPCSolution.solver_status`` keeps the solver's own words.
A failure never raises: :meth:`GazeMPC.command` returns a safe,
limit-respecting fallback command with ``ok=False``.

Every solver is built once per configuration (cached at module level) and
warm-started from the previous plan and multipliers, shifted by one step; the
warm start travels in :class:`MPCSolution.warm` (no hidden state).
"""

from __future__ import annotations

import copy
import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mentaltrack.controllers.servo import GazeServo
from mentaltrack.dynamics import (
    PAN,
    PX,
    PY,
    THETA,
    TURRET,
    RobotModel,
    RobotParams,
    base_displacement,
    wrap_angle,
)
from mentaltrack.dynamics._validation import (
    check_array,
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
    frozen_array,
)

__all__ = [
    "GazeMPC",
    "MPCSolution",
    "MPCWarmStart",
    "MPC_STATUSES",
    "OWN_QP_SOLVER",
    "CASADI_QP_SOLVERS",
]

#: The library's own QP solver (``qp_solver`` of :class:`GazeMPC`): dense dual active set.
OWN_QP_SOLVER = "goldfarb_idnani"
#: CasADi ``conic`` plugins whose default options :class:`GazeMPC` sets (silent output,
#: tolerances for 1e-6 agreement, warm start); any other plugin is accepted as it is.
CASADI_QP_SOLVERS: tuple[str, ...] = (
    "daqp", "qrqp", "osqp", "qpoases", "hpipm", "proxqp", "highs",
)
#: Values of :attr:`MPCSolution.status`, whatever the solver (see the module docstring).
MPC_STATUSES: tuple[str, ...] = (
    "solved", "iteration_limit", "infeasible", "rejected", "failed", "error",
)

#: Tolerance on limits when checking a solver's answer, rad or rad/s.
_FEAS_TOL = 1e-6
#: Largest violation of a constraint the active-set method leaves, rad or rad/s.
_QP_TOL = 1e-10
#: A multiplier of a warm start larger than this in magnitude marks its constraint active.
_ACTIVE_LAM = 1e-10
#: CasADi's unified return status -> the vocabulary of :data:`MPC_STATUSES`.
_UNIFIED = {
    "SOLVER_RET_SUCCESS": "solved",
    "SOLVER_RET_LIMITED": "iteration_limit",
    "SOLVER_RET_INFEASIBLE": "infeasible",
}
#: Numeric return codes the unified status leaves unknown: DAQP's exit flags and
#: HPIPM's status (``(plugin, code)`` -> vocabulary).
_CODES = {
    ("daqp", "-1"): "infeasible",
    ("daqp", "-4"): "iteration_limit",
    ("hpipm", "1"): "iteration_limit",
}


@dataclass(frozen=True, eq=False)
class MPCWarmStart:
    """Warm start of :meth:`GazeMPC.command`: a plan and the multipliers of its limits.

    Every solver of :class:`GazeMPC` makes and takes the same warm start, in
    CasADi's sign convention (positive at an upper limit, negative at a lower
    one, zero for a limit not in force).

    Parameters
    ----------
    plan : array_like, shape (H, 2)
        Turret and pan rates over the horizon, rad/s (step 0 first).
    lam_x : array_like, shape (2 H,)
        Multipliers of the rate limits, in the order ``(turret_0, pan_0,
        turret_1, ...)``.
    lam_a : array_like, shape (n_con,)
        Multipliers of the joint-angle limits: for each step, one per joint
        with a finite limit (turret, then pan).
    """

    plan: np.ndarray
    lam_x: np.ndarray
    lam_a: np.ndarray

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
        per_step = self.lam_a.shape[0] // self.horizon
        return MPCWarmStart(
            _shift(self.plan, 1), _shift(self.lam_x, 2), _shift(self.lam_a, per_step)
        )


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
        Whether the solver succeeded (``status == "solved"``); ``False`` means
        ``joint_rates`` is the fallback command.
    status : str
        One of :data:`MPC_STATUSES`, whatever the solver: ``"solved"``,
        ``"iteration_limit"``, ``"infeasible"``, ``"rejected"``, ``"failed"``
        or ``"error"`` (see the module docstring).
    solver_status : str
        The solver's own return status (or the exception's last line), for
        diagnosis.
    iterations : int
        Solver iterations (-1 when the solver does not count them); for
        ``"goldfarb_idnani"``, the changes of the active set.
    lam_x : numpy.ndarray, shape (2 H,)
        Multipliers of the rate limits of ``plan`` (order ``(turret_0, pan_0,
        turret_1, ...)``), in CasADi's signs: positive at an upper limit,
        negative at a lower one, 0 where the limit does not bind; the
        derivative of the optimal cost with respect to that limit, with the
        sign flipped. All 0 on failure.
    lam_a : numpy.ndarray, shape (n_con,)
        Multipliers of the joint-angle limits (for each step, one per joint
        with a finite limit: turret, then pan), same signs. All 0 on failure.
    warm : MPCWarmStart
        Warm start for the *next* step (this plan and its multipliers shifted
        by one step).
    """

    joint_rates: np.ndarray
    gaze_rate: float
    plan: np.ndarray
    predicted_bearing: np.ndarray
    cost: float
    ok: bool
    status: str
    solver_status: str
    iterations: int
    lam_x: np.ndarray
    lam_a: np.ndarray
    warm: MPCWarmStart


@dataclass(frozen=True, eq=False)
class _Answer:
    """What a solver returns to :meth:`GazeMPC.command` (before the limit checks)."""

    w: np.ndarray  # (2 H,) rates, turret and pan interleaved
    lam_x: np.ndarray  # (2 H,)
    lam_a: np.ndarray  # (n_con,)
    bearing: np.ndarray  # (H,) target bearing along w, not wrapped
    status: str  # one of MPC_STATUSES
    solver_status: str
    iterations: int


# ----------------------------------------------------------- the problem's layout
def _limited_joints(params: RobotParams) -> list[tuple[int, int]]:
    """``(state index, row of joint_limits)`` of the joints with a finite limit."""
    lim = params.joint_limits
    return [(j, k) for j, k in ((TURRET, 0), (PAN, 1)) if np.isfinite(lim[k]).any()]


def _head_still_bearing(
    params: RobotParams, target_xy: np.ndarray, x: np.ndarray, u_m: np.ndarray,
    steps: np.ndarray,
) -> np.ndarray:
    """The target's bearing after each of the steps ``0, 1, ..., H - 1`` of ``u_m``, head still.

    The base's path under the constant locomotion ``u_m`` (within its limits),
    by the exact chord of each step (:func:`mentaltrack.dynamics.base_displacement`,
    the step of :meth:`RobotModel.f <mentaltrack.dynamics.RobotModel.f>`), and
    the bearing of :meth:`RobotModel.g <mentaltrack.dynamics.RobotModel.g>`
    along it, rad; shape (H,), not wrapped. Points of the plane are complex numbers:
    the chord :math:`d` of a step taken at heading :math:`\\theta_k` moves the
    base by :math:`e^{i\\theta_k} d`.
    """
    dx, dy, dth = base_displacement(float(u_m[0]), float(u_m[1]), params.dt)
    heading = x[THETA] + dth * steps  # at the start of each step
    base = complex(x[PX], x[PY]) + np.cumsum(np.exp(1j * heading) * complex(dx, dy))
    gaze = heading + (dth + x[TURRET] + x[PAN])  # after each step
    to_target = complex(target_xy[0], target_xy[1]) - base
    return gaze - np.arctan2(to_target.imag, to_target.real)


# ----------------------------------------------------- the condensed QP (NumPy)
@dataclass(frozen=True, eq=False)
class _GazeQP:
    """The gaze QP of one configuration: everything that does not change between steps.

    The decision vector ``w`` (shape (2 H,)) holds the turret and pan rates,
    interleaved. Its limits are the rows of ``C`` (shape (2 H + n_con, 2 H)):
    first the rate limits (the identity), then, step by step, the angle of
    each joint with a finite limit (CasADi's order of ``lam_x`` and
    ``lam_a``); at state ``x``, ``lo - shift(x) <= C w <= hi - shift(x)``, with
    ``shift`` the joint's present angle on a joint row (0 on a rate row).

    The *condensed* problem is over the free rates ``w[cols]`` (all of them;
    only the pan's in stage 1, where the turret rate is 0) and the rows
    ``rows`` of ``C`` that involve them: with the bearings ``b = c + G w[cols]``
    after each step, its unconstrained optimum is ``K c + k psi_0`` and
    ``QiCt``, ``M`` are ``Q^-1 C_r'`` and ``C_r Q^-1 C_r'`` for the reduced rows
    ``C_r = C[rows][:, cols]``. Built by :meth:`build`.
    """

    ubx: np.ndarray  # (2 H,) rate limits of w (turret 0 in stage 1)
    C: np.ndarray  # (2 H + n_con, 2 H) limit rows
    lo: np.ndarray  # (2 H + n_con,) their lower bounds with the joints at 0
    hi: np.ndarray  # (2 H + n_con,) their upper bounds with the joints at 0
    joints: np.ndarray  # (n_con,) state index of the joint of each joint row
    cols: np.ndarray  # (n,) the free rates
    rows: np.ndarray  # (m,) the rows of C that involve them
    const: np.ndarray  # the other rows (a stage-1 turret stop: met or infeasible)
    Cr: np.ndarray  # (m, n) C[rows][:, cols]
    fixed: np.ndarray  # (2 H - n,) the rates fixed to 0 (the turret's, in stage 1)
    G: np.ndarray  # (H, n) bearing change after each step per unit free rate
    K: np.ndarray  # (n, H) unconstrained optimum = K @ c + k * psi_0
    k: np.ndarray  # (n,)
    QiCt: np.ndarray  # (n, m)
    M: np.ndarray  # (m, m)
    fixed_grad_w: np.ndarray  # (2 H - n, n) gradient of the cost on the fixed rates:
    fixed_grad_c: np.ndarray  # (2 H - n, H)   fixed_grad_w @ w[cols] + fixed_grad_c @ c
    steps: np.ndarray  # (H,) 0, 1, ..., H - 1
    pan_change: np.ndarray  # (H, 2 H) the pan angle's change after each step per unit rate
    rate_weight: np.ndarray  # (2 H,) r_t, r_p, r_t, ...

    @classmethod
    def build(
        cls, params: RobotParams, horizon: int, weights: tuple[float, float, float, float],
        body_rotation: bool,
    ) -> _GazeQP:
        """Condense the QP of one configuration (see ``docs/derivations/mpc.md``).

        Parameters
        ----------
        params : RobotParams
            Step, rate and angle limits.
        horizon : int
            ``H``.
        weights : tuple of float
            ``(q_b, q_c, r_t, r_p)`` (``q_c`` already 0 in stage 1).
        body_rotation : bool
            Whether the turret is free.
        """
        H, dt = horizon, params.dt
        qb, qc, rt, rp = weights
        S = dt * np.tril(np.ones((H, H)))  # row k sums the rates of steps 0..k
        T = np.zeros((H, 2 * H))
        P = np.zeros((H, 2 * H))
        T[np.arange(H), 0::2] = np.eye(H)
        P[np.arange(H), 1::2] = np.eye(H)
        bearing, turret, pan = S @ (T + P), S @ T, S @ P  # changes after each step
        hess = 2.0 * (qb * bearing.T @ bearing + qc * pan.T @ pan + rt * T.T @ T + rp * P.T @ P)
        ubx = np.tile([float(params.turret_rate_max) if body_rotation else 0.0,
                       float(params.pan_rate_max)], H)
        lim = params.joint_limits
        joints = _limited_joints(params)
        blocks = [np.eye(2 * H)] + [
            (turret if j == TURRET else pan)[step][None, :]
            for step in range(H) for j, _ in joints
        ]
        lo = np.concatenate([-ubx, [lim[row, 0] for _ in range(H) for _, row in joints]])
        hi = np.concatenate([ubx, [lim[row, 1] for _ in range(H) for _, row in joints]])
        C = np.vstack(blocks)
        cols = np.arange(2 * H) if body_rotation else np.arange(1, 2 * H, 2)
        fixed = np.setdiff1d(np.arange(2 * H), cols)
        rows = np.flatnonzero(np.abs(C[:, cols]).sum(axis=1) > 0.0)
        # factorised once: Q = L L' (Cholesky, which also proves Q positive definite)
        L_inv = np.linalg.inv(np.linalg.cholesky(hess[np.ix_(cols, cols)]))
        Qinv = L_inv.T @ L_inv
        G = bearing[:, cols]
        Cr = C[np.ix_(rows, cols)]
        QiCt = Qinv @ Cr.T
        return cls(
            ubx=ubx, C=C, lo=lo, hi=hi,
            joints=np.array([j for _ in range(H) for j, _ in joints], dtype=int),
            cols=cols, rows=rows, const=np.setdiff1d(np.arange(C.shape[0]), rows), Cr=Cr,
            fixed=fixed, G=G,
            K=-Qinv @ (2.0 * qb * G.T),
            k=-Qinv @ (2.0 * qc * pan[:, cols].T @ np.ones(H)),
            QiCt=QiCt, M=Cr @ QiCt,
            fixed_grad_w=hess[np.ix_(fixed, cols)],
            fixed_grad_c=2.0 * qb * bearing[:, fixed].T,
            steps=np.arange(H),
            pan_change=pan, rate_weight=np.tile([rt, rp], H),
        )

    def bounds(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``C w`` at state ``x``, shape (2 H + n_con,) each."""
        n = self.ubx.shape[0]
        shift = np.concatenate([np.zeros(n), x[self.joints]])
        return self.lo - shift, self.hi - shift

    def solve(
        self, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray,
        warm: MPCWarmStart | None, max_iter: int,
    ) -> _Answer:
        """The optimum for the linearised bearings ``c`` (shape (H,)) within ``lo``, ``hi``."""
        n = self.ubx.shape[0]
        w_unc = self.K @ c + self.k * x[PAN]
        if warm is not None and warm.lam_a.shape == (self.C.shape[0] - n,):
            guess = np.concatenate([warm.lam_x, warm.lam_a])
        else:
            guess = np.zeros(self.C.shape[0])
        if not self.fixed.size:  # stages 2-3: every rate is free and every row involves one
            w, lam, status, iterations = _dual_active_set(
                w_unc, self.Cr, lo, hi, self.QiCt, self.M, guess, max_iter
            )
            return _Answer(w, lam[:n], lam[n:], c + self.G @ w, status, status, iterations)
        # stage 1: the turret's rates are 0, and a row of its stops is met or nothing is
        const = self.const
        if const.size and ((lo[const] > _QP_TOL) | (hi[const] < -_QP_TOL)).any():
            free, lam_r, status, iterations = w_unc, np.zeros(self.rows.size), "infeasible", 0
        else:
            free, lam_r, status, iterations = _dual_active_set(
                w_unc, self.Cr, lo[self.rows], hi[self.rows], self.QiCt, self.M,
                guess[self.rows], max_iter,
            )
        w = np.zeros(n)
        w[self.cols] = free
        lam = np.zeros(self.C.shape[0])
        lam[self.rows] = lam_r
        # a rate fixed to 0 carries its whole gradient: lam = -dJ/dw there
        lam[self.fixed] = -(self.fixed_grad_w @ free + self.fixed_grad_c @ c)
        return _Answer(w, lam[:n], lam[n:], c + self.G @ free, status, status, iterations)


def _dual_active_set(
    w_unc: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray, QiCt: np.ndarray,
    M: np.ndarray, guess: np.ndarray, max_iter: int,
) -> tuple[np.ndarray, np.ndarray, str, int]:
    """Goldfarb--Idnani dual active-set method for ``min w'Qw/2 + g'w, lo <= C w <= hi``.

    Parameters
    ----------
    w_unc : numpy.ndarray, shape (n,)
        The unconstrained minimiser ``-Q^-1 g``.
    C : numpy.ndarray, shape (m, n)
        Constraint rows.
    lo, hi : numpy.ndarray, shape (m,)
        Their bounds (``-inf``/``inf`` allowed; ``lo < hi``).
    QiCt, M : numpy.ndarray, shapes (n, m) and (m, m)
        ``Q^-1 C'`` and ``C Q^-1 C'``, computed once.
    guess : numpy.ndarray, shape (m,)
        Multipliers of a previous solution (CasADi's signs): the constraints
        with a nonzero one start active.
    max_iter : int
        Largest number of changes of the active set.

    Returns
    -------
    w : numpy.ndarray, shape (n,)
        The minimiser.
    lam : numpy.ndarray, shape (m,)
        Its multipliers, positive at an upper bound, negative at a lower one.
    status : str
        ``"solved"``, ``"infeasible"`` or ``"iteration_limit"``.
    iterations : int
        Changes of the active set made.

    Notes
    -----
    In Goldfarb and Idnani's convention a constraint ``i`` on side ``s`` (+1
    upper, -1 lower) reads :math:`n_i^\\top w \\ge b_i` with :math:`n_i = -s\\,c_i`,
    :math:`b_i = -s \\cdot` bound, and the optimum satisfies :math:`Q w + g =
    \\sum_i u_i n_i`, :math:`u \\ge 0` (so CasADi's multiplier is :math:`s\\,u_i`).
    On an active set :math:`A` the minimiser is :math:`w = w_{unc} + Q^{-1} N_A
    u_A` with :math:`N_A^\\top Q^{-1} N_A\\, u_A = b_A - N_A^\\top w_{unc}`; the
    entries of :math:`N_A^\\top Q^{-1} N_A` are those of ``M`` times the sides'
    signs, so no step factorises more than the active set. Each step takes the
    most violated constraint :math:`p` and the directions :math:`r =
    (N_A^\\top Q^{-1} N_A)^{-1} N_A^\\top Q^{-1} n_p` (dual) and :math:`z = Q^{-1}
    (n_p - N_A r)` (primal, which keeps the active constraints); the step
    length is the smaller of the one that meets :math:`p`'s bound,
    :math:`-(n_p^\\top w - b_p) / z^\\top n_p`, and the one at which a
    multiplier :math:`u_a - t\\,r_a` of :math:`A` reaches 0. The first adds
    :math:`p` to :math:`A`; the second drops that constraint and tries
    :math:`p` again. A violated :math:`p` that no step can reach (:math:`z = 0`
    and no :math:`r_a > 0`) proves the problem infeasible. The guess is first
    reduced to an active set with nonnegative multipliers (a dual feasible
    start), and the final active set's KKT system is solved once more, in
    index order, so that the answer depends on the active set only.
    """
    m = C.shape[0]
    iterations = 0
    active = [int(i) for i in np.flatnonzero(np.abs(guess) > _ACTIVE_LAM)]
    sides = [1.0 if guess[i] > 0 else -1.0 for i in active]

    def on_active_set(idx: list[int], sg: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """Minimiser and multipliers with the constraints ``idx`` held at their bounds."""
        a, s = np.array(idx, dtype=int), np.array(sg)
        bound = np.where(s > 0, hi[a], lo[a])
        Maa = M[np.ix_(a, a)] * np.outer(s, s)
        u = np.linalg.solve(Maa, s * (C[a] @ w_unc - bound))
        return w_unc - QiCt[:, a] @ (s * u), u

    # a dual feasible start: the guess with its negative multipliers dropped
    w, u0 = w_unc, np.zeros(0)
    while active:
        try:
            w, u0 = on_active_set(active, sides)
        except np.linalg.LinAlgError:  # a dependent guess: start cold
            active, sides, w, u0 = [], [], w_unc, np.zeros(0)
            break
        if (u0 >= 0.0).all():
            break
        drop = int(np.argmin(u0))
        del active[drop], sides[drop]
        iterations += 1
        w, u0 = w_unc, np.zeros(0)
    u: list[float] = u0.tolist()
    while True:
        Cw = C @ w
        excess = np.maximum(Cw - hi, lo - Cw)
        if active:
            excess[active] = -np.inf
        p = int(np.argmax(excess))
        if excess[p] <= _QP_TOL:
            break
        sp = 1.0 if Cw[p] > hi[p] else -1.0
        bound_p = hi[p] if sp > 0 else lo[p]
        u_p = 0.0
        while True:  # add p, dropping the constraints that block it
            if iterations >= max_iter:
                return w, _signed(m, active, sides, u), "iteration_limit", iterations
            iterations += 1
            if active:
                a, s = np.array(active), np.array(sides)
                Maa = M[np.ix_(a, a)] * np.outer(s, s)
                Map = M[a, p] * s * sp
                r = np.linalg.solve(Maa, Map)
                z = QiCt[:, a] @ (s * r) - sp * QiCt[:, p]
                zn = M[p, p] - Map @ r
            else:
                r, z, zn = np.zeros(0), -sp * QiCt[:, p], M[p, p]
            blocking = np.flatnonzero(r > 1e-12)
            t_dual, drop = math.inf, -1
            if blocking.size:
                ratios = np.array(u)[blocking] / r[blocking]
                drop = int(blocking[np.argmin(ratios)])
                t_dual = float(ratios.min())
            full = zn > 1e-12 * M[p, p]
            t_primal = sp * (C[p] @ w - bound_p) / zn if full else math.inf
            if math.isinf(t_primal) and math.isinf(t_dual):
                return w, _signed(m, active, sides, u), "infeasible", iterations
            t = min(t_primal, t_dual)
            if full:
                w = w + t * z
            u = [ui - t * ri for ui, ri in zip(u, r, strict=True)]
            u_p += t
            if t_primal <= t_dual:
                active.append(p)
                sides.append(sp)
                u.append(u_p)
                break
            del active[drop], sides[drop], u[drop]
    if active:  # the KKT system of the final active set, in index order
        order = np.argsort(active)
        active = [active[i] for i in order]
        sides = [sides[i] for i in order]
        w, u_arr = on_active_set(active, sides)
        u = np.maximum(u_arr, 0.0).tolist()
    return w, _signed(m, active, sides, u), "solved", iterations


def _signed(m: int, active: list[int], sides: list[float], u: list[float]) -> np.ndarray:
    """Multipliers of all ``m`` constraints in CasADi's signs (0 when inactive)."""
    lam = np.zeros(m)
    if active:
        lam[np.array(active)] = np.array(sides) * np.array(u, dtype=float)
    return lam


@functools.lru_cache(maxsize=64)
def _gaze_qp(
    params: RobotParams, horizon: int, weights: tuple[float, float, float, float],
    body_rotation: bool,
) -> _GazeQP:
    return _GazeQP.build(params, horizon, weights, body_rotation)


# --------------------------------------------------------- the CasADi reference
@dataclass(frozen=True)
class _Key:
    """Everything a CasADi solver depends on (hashable, for the module cache)."""

    params: RobotParams
    target_xy: tuple[float, float]
    landmark_height: float
    horizon: int
    method: str
    qp_solver: str
    max_iter: int | None
    options: str  # solver_options as canonical JSON


class _CasadiSolver:
    """CasADi objects for one configuration (never modified after construction).

    The problem is built from the robot's own CasADi functions without
    saturation (:meth:`RobotModel.casadi_functions
    <mentaltrack.dynamics.RobotModel.casadi_functions>`, ``saturate=False``):
    the rates and joint angles are limited by constraints instead. For
    ``method="qp"`` one CasADi function maps the packed vector ``z = (x0, u_m,
    sqrt_weights, w0, lam_x0, lam_a0, rate_bounds)`` to the QP's data (its
    Gauss--Newton model at the warm start ``w0``, exact here) and the target
    bearings along ``w0``, so that NumPy arrays are converted to CasADi once
    per step; the QP data go to the ``conic`` function as CasADi matrices.
    """

    def __init__(self, key: _Key) -> None:
        import casadi as ca

        p = key.params
        H = key.horizon
        inner = RobotModel(p, np.array([key.target_xy]), key.landmark_height)
        f, g = inner.casadi_functions(name="gaze_mpc", saturate=False)
        n = 2 * H
        w = ca.SX.sym("w", n)
        x0 = ca.SX.sym("x0", 6)
        u_m = ca.SX.sym("u_m", 2)  # within its limits (clipped by the caller)
        sw = ca.SX.sym("sqrt_weights", 4)  # bearing, centering, turret rate, pan rate
        P = ca.vertcat(x0, u_m, sw)
        lim = p.joint_limits
        rows = _limited_joints(p)
        x = x0
        res, bear, con = [], [], []
        for k in range(H):
            x = f(x, ca.vertcat(u_m, w[2 * k], w[2 * k + 1], 0.0))
            b = g(x)[0]
            bear.append(b)
            res += [sw[0] * b, sw[1] * x[PAN], sw[2] * w[2 * k], sw[3] * w[2 * k + 1]]
            con += [x[j] for j, _ in rows]
        r = ca.vertcat(*res)
        bearings = ca.vertcat(*bear)
        c = ca.vertcat(*con) if con else ca.SX(0, 1)
        self.n = n
        self.n_con = int(c.shape[0])
        self.dt = p.dt
        self.method = key.method
        self.plugin = key.qp_solver if key.method == "qp" else key.method
        self.lbg = np.array([lim[k, 0] for _, k in rows] * H, dtype=float)
        self.ubg = np.array([lim[k, 1] for _, k in rows] * H, dtype=float)
        user = json.loads(key.options)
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
            g0 = 2.0 * ca.mtimes(J.T, r0) - ca.mtimes(Hm, w0)
            offset = c0 - ca.mtimes(A, w0)
            outs = {
                "h": Hm, "g": g0, "a": A, "lba": ca.DM(self.lbg) - offset,
                "uba": ca.DM(self.ubg) - offset, "lbx": -ubx, "ubx": ubx, "x0": w0,
                "lam_x0": lam_x0, "lam_a0": lam_a0,
            }
            self.qp_names = tuple(outs)
            self.prep = ca.Function(
                "mpc_qp_data", [z], [*outs.values(), b0], ["z"], [*outs, "bearings"]
            )
            opts = _merge(_conic_defaults(key.qp_solver, key.max_iter, n, self.n_con), user)
            self.solver = ca.conic(
                "mpc_qp", key.qp_solver, {"h": Hm.sparsity(), "a": A.sparsity()}, opts
            )
        else:
            self.prep = ca.Function("mpc_bearings", [P, w], [bearings], ["p", "w"], ["bearings"])
            nlp = {"x": w, "p": P, "f": ca.sumsqr(r), "g": c}
            opts = _merge(_nlp_defaults(key.method, key.max_iter, user, n, self.n_con), user)
            self.solver = ca.nlpsol("mpc_nlp", key.method, nlp, opts)

    def solve(
        self, pvec: np.ndarray, w0: np.ndarray, lam_x: np.ndarray, lam_a: np.ndarray,
        ubx: np.ndarray,
    ) -> _Answer:
        """Solve once from the warm start ``(w0, lam_x, lam_a)``."""
        if self.method == "qp":
            d = self.prep(np.concatenate([pvec, w0, lam_x, lam_a, ubx]))
            sol = self.solver.call(dict(zip(self.qp_names, d[:-1], strict=True)))
            w = np.array(sol["x"].nonzeros())
            dw = (w - w0).reshape(-1, 2).sum(axis=1)
            # the bearing is affine in the rates: b(w) = b(w0) + dt * cumsum(gaze rate change)
            b = np.array(d[-1].nonzeros()) + self.dt * np.cumsum(dw)
            lam = np.array(sol["lam_x"].nonzeros()), np.array(sol["lam_a"].nonzeros())
        else:
            sol = self.solver(
                x0=w0, p=pvec, lbx=-ubx, ubx=ubx, lbg=self.lbg, ubg=self.ubg,
                lam_x0=lam_x, lam_g0=lam_a,
            )
            w = np.array(sol["x"].nonzeros())
            b = np.array(self.prep(pvec, w).nonzeros())
            lam = np.array(sol["lam_x"].nonzeros()), np.array(sol["lam_g"].nonzeros())
        stats = self.solver.stats()
        raw = str(stats.get("return_status", ""))
        return _Answer(w, lam[0], lam[1], b, _status(self.plugin, stats), raw,
                       int(stats.get("iter_count", -1)))


def _status(plugin: str, stats: Mapping[str, Any]) -> str:
    """A CasADi solver's statistics in the vocabulary of :data:`MPC_STATUSES`."""
    if stats.get("success", False):
        return "solved"
    raw = str(stats.get("return_status", ""))
    unified = _UNIFIED.get(str(stats.get("unified_return_status", "")))
    if unified is not None:
        return unified
    if (plugin, raw) in _CODES:
        return _CODES[plugin, raw]
    text = raw.lower()
    if "iteration" in text and ("max" in text or "limit" in text):  # "maximum iterations reached"
        return "iteration_limit"
    # "primal infeasible", "Infeasible", "PROXQP_PRIMAL_INFEASIBLE", "..._Infeasible_..."
    return "infeasible" if "infeasib" in text else "failed"


def _conic_defaults(name: str, max_iter: int | None, n: int, n_con: int) -> dict:
    """The library's options of a CasADi ``conic`` plugin (silent, tight, warm-started)."""
    quiet = {"print_iter": False, "print_header": False, "print_info": False}
    tight = 1e-12
    defaults: dict[str, dict] = {
        "daqp": {},
        "qrqp": quiet,
        # (OSQP's polishing would sharpen the answer but prints even when not verbose)
        "osqp": {"warm_start_primal": True, "warm_start_dual": True,
                 "osqp": {"verbose": False, "eps_abs": tight, "eps_rel": tight,
                          "polish": False, "max_iter": 100000}},
        "qpoases": {"printLevel": "none"},
        # HPIPM wants a multistage structure: one stage whose controls are all the rates
        "hpipm": {"N": 1, "nx": [0, 0], "nu": [n, 0], "ng": [n_con, 0],
                  "hpipm": {"mode": "robust", "iter_max": 200, "res_g_max": tight,
                            "res_b_max": tight, "res_d_max": tight, "res_m_max": tight}},
        "proxqp": {"proxqp": {"eps_abs": tight, "eps_rel": 0.0, "verbose": False}},
        "highs": {"highs": {"output_flag": False, "qp_regularization_value": 0.0,
                            "primal_feasibility_tolerance": 1e-10,
                            "dual_feasibility_tolerance": 1e-10}},
    }
    limit: dict[str, dict[str, Any]] = {
        "daqp": {"daqp": {"iter_limit": max_iter}},
        "qrqp": {"max_iter": max_iter},
        "osqp": {"osqp": {"max_iter": max_iter}},
        "qpoases": {"nWSR": max_iter},
        "hpipm": {"hpipm": {"iter_max": max_iter}},
        "proxqp": {"proxqp": {"max_iter": max_iter}},
        "highs": {"highs": {"qp_iteration_limit": max_iter}},
    }
    opts = _merge({"error_on_fail": False}, defaults.get(name, {}))
    return opts if max_iter is None else _merge(opts, limit[name])


def _nlp_defaults(
    method: str, max_iter: int | None, user: Mapping[str, Any], n: int, n_con: int
) -> dict:
    """The library's options of a CasADi ``nlpsol`` plugin.

    An SQP method's subproblem solver (its ``"qpsol"`` option, ``"qrqp"``
    unless ``user`` names another) gets the library's options of that plugin.
    """
    if method == "sqpmethod":
        qpsol = str(user.get("qpsol", "qrqp"))
        opts: dict = {
            "error_on_fail": False, "qpsol": qpsol,
            "qpsol_options": _conic_defaults(qpsol, None, n, n_con),
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "tol_pr": 1e-10, "tol_du": 1e-10,
        }
        if max_iter is not None:
            opts["max_iter"] = max_iter
        return opts
    if method == "ipopt":
        ipopt: dict = {"print_level": 0, "sb": "yes", "tol": 1e-12,
                       "warm_start_init_point": "yes", "mu_strategy": "adaptive"}
        if max_iter is not None:
            ipopt["max_iter"] = max_iter
        return {"error_on_fail": False, "print_time": False, "ipopt": ipopt}
    return {"error_on_fail": False, "print_time": False}


#: Plugins whose iteration limit :class:`GazeMPC` knows how to set from ``max_iter``.
_MAX_ITER_QP = frozenset(CASADI_QP_SOLVERS) | {OWN_QP_SOLVER}
_MAX_ITER_NLP = frozenset({"sqpmethod", "ipopt"})


def _merge(base: dict, extra: Mapping[str, Any]) -> dict:
    """``base`` updated by ``extra``, nested dictionaries key by key (copies)."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@functools.lru_cache(maxsize=64)
def _casadi_solver(key: _Key) -> _CasadiSolver:
    return _CasadiSolver(key)


def _shift(a: np.ndarray, per_step: int) -> np.ndarray:
    """``a`` moved ``per_step`` entries earlier along its first axis, the last step repeated."""
    if per_step == 0 or a.shape[0] == 0:
        return a
    return np.concatenate([a[per_step:], a[-per_step:]])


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
    method : str
        ``"qp"`` (default): the exact QP, solved by ``qp_solver``; or the name
        of a CasADi ``nlpsol`` plugin of this build (``"sqpmethod"``,
        ``"ipopt"``, ...) for the same problem as a nonlinear programme (see
        the module docstring).
    qp_solver : str
        With ``method="qp"``: ``"goldfarb_idnani"`` (default,
        :data:`OWN_QP_SOLVER`: the library's dense dual active-set method on the
        condensed QP, NumPy) or the name of a CasADi ``conic`` plugin of this
        build (``"daqp"``, ``"qrqp"``, ``"osqp"``, ``"qpoases"``, ``"hpipm"``,
        ``"proxqp"``, ``"highs"``, ...). Must stay the default with another
        ``method`` (an SQP method's subproblem solver is its ``"qpsol"`` option).
    solver_options : mapping or None
        Options of the CasADi plugin (``qp_solver``, or ``method`` when it is an
        ``nlpsol``), merged over the library's defaults, nested dictionaries key
        by key (e.g. ``{"osqp": {"eps_abs": 1e-9}}``); JSON-like values only
        (numbers, strings, booleans, lists, dictionaries). Read at construction.
        Not accepted by ``"goldfarb_idnani"``, which has no option but
        ``max_iter``.
    max_iter : int or None
        Iteration limit (>= 0) given to the solver (for ``"goldfarb_idnani"``,
        the largest number of active-set changes; 0 with any limit in force
        forces a failure, which tests the fallback); ``None`` keeps the solver's
        default (``10 (n + m)`` active-set changes for ``"goldfarb_idnani"``, with
        ``n`` rates and ``m`` constraint rows). Set through ``solver_options``
        for plugins other than those of :data:`CASADI_QP_SOLVERS`,
        ``"sqpmethod"`` and ``"ipopt"``.
    fallback_gain : float
        Gain of the proportional servo used as the fallback command, in (0, 1].

    Notes
    -----
    With decision variables :math:`w = (\\dot\\phi_k, \\dot\\psi_k)_{k=0}^{H-1}`
    (turret and pan rates; tilt rate 0), the locomotion :math:`u_m` held
    constant (clipped to its limits) and :math:`x_{k+1} = f(x_k, (u_m,
    \\dot\\phi_k, \\dot\\psi_k, 0))` from :math:`x_0 = x`, the controller solves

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
    every residual is affine in :math:`w`: the problem is a QP with a constant
    Hessian, and its Gauss--Newton model at the warm start is exact (the
    bearing's wrap to :math:`[-\\pi, \\pi)` is taken at the warm start's plan,
    by every solver alike).

    **Fallback.** When the solver fails (status not ``"solved"``, or a CasADi
    solver's answer not finite or outside the limits by more than 1e-6) the command is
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
    qp_solver: str = OWN_QP_SOLVER
    solver_options: Mapping[str, Any] | None = None
    max_iter: int | None = None
    fallback_gain: float = 0.5
    _options_json: str = field(init=False, repr=False, compare=False)
    _locomotion_max: np.ndarray = field(init=False, repr=False, compare=False)
    _qps: tuple[_GazeQP, _GazeQP] = field(init=False, repr=False, compare=False)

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
        for name in ("method", "qp_solver"):
            if not isinstance(getattr(self, name), str):
                raise TypeError(f"{name} must be a str, got {getattr(self, name)!r}")
        self._check_solver_names()
        if self.max_iter is not None:
            object.__setattr__(self, "max_iter", check_int("max_iter", self.max_iter, minimum=0))
            plugin = self.qp_solver if self.method == "qp" else self.method
            known = _MAX_ITER_QP if self.method == "qp" else _MAX_ITER_NLP
            if plugin not in known:
                raise ValueError(
                    f"max_iter is not known for {plugin!r} (only for {sorted(known)});"
                    f" set the plugin's own iteration option in solver_options, got"
                    f" max_iter={self.max_iter!r}"
                )
            if plugin == "osqp" and self.max_iter < 1:
                raise ValueError(f"max_iter must be >= 1 for osqp, got {self.max_iter}")
        options = {} if self.solver_options is None else self.solver_options
        if not isinstance(options, Mapping):
            raise TypeError(
                f"solver_options must be a mapping or None, got {type(options).__name__}"
            )
        if options and self._own_solver:
            raise ValueError(
                f"solver_options apply to CasADi solvers; {OWN_QP_SOLVER!r} takes none,"
                f" got {dict(options)!r}"
            )
        try:
            canonical = json.dumps(options, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"solver_options must hold JSON-like values (numbers, strings, booleans,"
                f" lists, dictionaries), got {options!r}"
            ) from exc
        object.__setattr__(self, "solver_options", copy.deepcopy(dict(options)))
        object.__setattr__(self, "_options_json", canonical)
        object.__setattr__(
            self, "fallback_gain",
            check_interval("fallback_gain", self.fallback_gain, 0.0, 1.0, closed=(False, True)),
        )
        p = self.model.params
        object.__setattr__(self, "_locomotion_max", frozen_array([p.v_max, p.omega_max]))
        qb, qc, rt, rp = self._weights
        object.__setattr__(self, "_qps", (
            _gaze_qp(p, self.horizon, (qb, 0.0, rt, rp), False),  # stage 1: no centering
            _gaze_qp(p, self.horizon, (qb, qc, rt, rp), True),
        ))

    def _check_solver_names(self) -> None:
        """Raise unless ``method`` and ``qp_solver`` name solvers this build has."""
        if self.method == "qp":
            if self.qp_solver == OWN_QP_SOLVER:
                return
            import casadi as ca

            if not ca.has_conic(self.qp_solver):
                raise ValueError(
                    f"qp_solver must be {OWN_QP_SOLVER!r} or a CasADi conic plugin of this"
                    f" build (e.g. {', '.join(CASADI_QP_SOLVERS)}), got {self.qp_solver!r}"
                )
            return
        import casadi as ca

        if not ca.has_nlpsol(self.method):
            raise ValueError(
                f"method must be 'qp' or a CasADi nlpsol plugin of this build (e.g."
                f" 'sqpmethod', 'ipopt'), got {self.method!r}"
            )
        if self.qp_solver != OWN_QP_SOLVER:
            raise ValueError(
                f"qp_solver applies to method='qp' only (an SQP method's subproblem solver"
                f" is its 'qpsol' option in solver_options), got qp_solver={self.qp_solver!r}"
                f" with method={self.method!r}"
            )

    @property
    def _own_solver(self) -> bool:
        return self.method == "qp" and self.qp_solver == OWN_QP_SOLVER

    @property
    def dt(self) -> float:
        """Control period, s."""
        return self.model.params.dt

    @property
    def _weights(self) -> tuple[float, float, float, float]:
        return (self.bearing_weight, self.pan_centering_weight, self.turret_rate_weight,
                self.pan_rate_weight)

    def _qp(self, body_rotation: bool) -> _GazeQP:
        """The problem's layout and condensed QP for one stage's abilities."""
        return self._qps[body_rotation]

    def _casadi(self, target: int) -> _CasadiSolver:
        xy = self.model.landmarks[target]
        return _casadi_solver(_Key(
            self.model.params, (float(xy[0]), float(xy[1])), float(self.model.landmark_height),
            self.horizon, self.method, self.qp_solver if self.method == "qp" else "",
            self.max_iter, self._options_json,
        ))

    def build(self, target: int = 0) -> None:
        """Build (and cache) the solver for one target now rather than at the first command.

        Parameters
        ----------
        target : int
            Index of the landmark to track.
        """
        t = self._check_target(target)
        if not self._own_solver:  # the condensed QPs are built with the controller
            self._casadi(t)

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
        efference_copy: Any = None,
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
        efference_copy : array_like of shape (2,), or None
            The locomotion ``(v, omega)`` about to be executed (m/s, rad/s),
            held constant over the horizon (clipped to its limits); ``None``
            means none known (zero).
        body_rotation : bool
            Whether the turret serves the gaze (stages 2-3); when ``False`` its
            rate is fixed to 0 (stage 1).
        warm : MPCWarmStart or None
            Warm start, usually the previous solution's ``warm``; ``None``
            starts from rest. It changes the work, not the answer.

        Returns
        -------
        MPCSolution
            Never raises on a solver failure: ``ok`` is ``False`` and the
            command is the fallback (see Notes of :class:`GazeMPC`).
        """
        x = check_array("x", x, last=(6,), ndim=1)
        t = self._check_target(target)
        u_m = np.zeros(2) if efference_copy is None else check_array(
            "efference_copy", efference_copy, last=(2,), ndim=1
        )
        if not isinstance(body_rotation, (bool, np.bool_)):
            raise TypeError(f"body_rotation must be a bool, got {body_rotation!r}")
        body = bool(body_rotation)
        H = self.horizon
        if warm is not None:
            if not isinstance(warm, MPCWarmStart):
                raise TypeError(f"warm must be an MPCWarmStart or None, got {type(warm).__name__}")
            if warm.horizon != H:
                raise ValueError(
                    f"warm must have horizon {H}, got a plan of shape {warm.plan.shape}"
                )
        qp = self._qp(body)
        u_m = np.minimum(np.maximum(u_m, -self._locomotion_max), self._locomotion_max)
        w0 = np.zeros(2 * H)  # the plan the bearings are unwrapped along
        if warm is not None:
            w0 = np.minimum(np.maximum(warm.plan.ravel(), -qp.ubx), qp.ubx)
        lo, hi = qp.bounds(x)
        try:
            answer = self._solve(qp, x, t, u_m, body, w0, lo, hi, warm)
        except (RuntimeError, np.linalg.LinAlgError) as exc:  # report it, never raise mid-run
            lines = str(exc).strip().splitlines() or [""]
            nan = np.full(1, np.nan)
            answer = _Answer(nan, nan, nan, nan, "error", lines[-1], -1)
        status = answer.status
        # a CasADi solver's claim is checked; ours stops only once no limit is broken
        # by more than 1e-10 (the same rows, a tighter tolerance)
        if status == "solved" and not self._own_solver and not _within_limits(qp, answer, lo, hi):
            status = "rejected"
        if status == "solved":
            plan = answer.w.reshape(H, 2)
            rates = self._clip_rates(x, plan[0], body)
            predicted = wrap_angle(answer.bearing)
            lam_x, lam_a = answer.lam_x, answer.lam_a
            warm_next = MPCWarmStart(
                _shift(plan, 1), _shift(lam_x, 2), _shift(lam_a, lam_a.shape[0] // H)
            )
        else:
            rates = self._fallback(x, t, u_m, body)
            prev = warm.shifted().plan if warm is not None else np.zeros((H, 2))
            plan = np.concatenate([rates[None, :], prev[1:]])
            predicted = self._simulate_bearing(x, u_m, plan, t)
            lam_x, lam_a = np.zeros(2 * H), np.zeros(qp.joints.shape[0])
            warm_next = MPCWarmStart(_shift(plan, 1), lam_x, lam_a)
        return MPCSolution(
            joint_rates=frozen_array(rates),
            gaze_rate=float(rates[0] + rates[1]),
            plan=frozen_array(plan),
            predicted_bearing=frozen_array(predicted),
            cost=self._cost(x, plan, predicted, body),
            ok=status == "solved",
            status=status,
            solver_status=answer.solver_status,
            iterations=answer.iterations,
            lam_x=frozen_array(lam_x),
            lam_a=frozen_array(lam_a),
            warm=warm_next,
        )

    # ------------------------------------------------------------ helpers
    def _solve(
        self, qp: _GazeQP, x: np.ndarray, target: int, u_m: np.ndarray, body: bool,
        w0: np.ndarray, lo: np.ndarray, hi: np.ndarray, warm: MPCWarmStart | None,
    ) -> _Answer:
        """One solve by the configured solver."""
        if self._own_solver:
            b0 = _head_still_bearing(
                self.model.params, self.model.landmarks[target], x, u_m, qp.steps
            )
            # linearised at the warm start's plan, as CasADi's Gauss-Newton model is
            along = self.dt * np.cumsum(w0[0::2] + w0[1::2])
            c = wrap_angle(b0 + along) - along
            limit = 10 * (qp.cols.size + qp.rows.size) if self.max_iter is None else self.max_iter
            return qp.solve(c, lo, hi, x, warm, limit)
        solver = self._casadi(target)
        sw = np.sqrt([self.bearing_weight, self.pan_centering_weight if body else 0.0,
                      self.turret_rate_weight, self.pan_rate_weight])
        pvec = np.concatenate([x, u_m, sw])
        if warm is not None and warm.lam_a.shape == (solver.n_con,):
            lam_x, lam_a = warm.lam_x, warm.lam_a
        else:
            lam_x, lam_a = np.zeros(solver.n), np.zeros(solver.n_con)
        return solver.solve(pvec, w0, lam_x, lam_a, qp.ubx)

    def _clip_rates(self, x: np.ndarray, rates: np.ndarray, body_rotation: bool) -> np.ndarray:
        """Clip rates to what keeps each joint within its angle limits, then to their limits."""
        p = self.model.params
        dt = p.dt
        limits = ((TURRET, p.turret_limits, p.turret_rate_max if body_rotation else 0.0),
                  (PAN, p.pan_limits, p.pan_rate_max))
        out = np.empty(2)
        for k, (joint, (lo, hi), rmax) in enumerate(limits):
            q = float(x[joint])
            inside = min(max(float(rates[k]), (lo - q) / dt), (hi - q) / dt)
            out[k] = min(max(inside, -rmax), rmax)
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
        p = self.model.params
        rt_max, rp_max = float(p.turret_rate_max), float(p.pan_rate_max)
        servo = GazeServo(dt=p.dt, gain=self.fallback_gain, max_rate=rt_max + rp_max)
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

    def _cost(self, x: np.ndarray, plan: np.ndarray, b: np.ndarray, body: bool) -> float:
        """The cost of a plan whose target bearings are ``b`` (see Notes of the class)."""
        qp = self._qp(body)
        w = plan.ravel()
        pan = x[PAN] + qp.pan_change @ w
        qc = self.pan_centering_weight if body else 0.0
        return float(self.bearing_weight * (b @ b) + qc * (pan @ pan) + w @ (qp.rate_weight * w))


def _within_limits(qp: _GazeQP, answer: _Answer, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether a solver's answer is finite and within every limit (to 1e-6)."""
    parts = (answer.w, answer.lam_x, answer.lam_a, answer.bearing)
    if not np.isfinite(np.concatenate(parts)).all() or answer.w.shape != qp.ubx.shape:
        return False
    Cw = qp.C @ answer.w
    return bool(((Cw >= lo - _FEAS_TOL) & (Cw <= hi + _FEAS_TOL)).all())
