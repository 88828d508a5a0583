"""EKF dead reckoning: the cups' positions in the robot's base frame, tracked with filterpy.

The classical reference for what the efference copy buys. The state is the
positions of the ``m`` cups in the base frame (x forward, y to the left),
``s = (q_0x, q_0y, ..., q_{m-1}x, q_{m-1}y)``, shape (2 m,). Each step

1. **update** (:meth:`filterpy.kalman.ExtendedKalmanFilter.update`): the cups
   visible in the current frame correct the estimate with their bearings and
   ranges, at the head angles the tracker knows (the integral of its own joint
   commands);
2. **predict**: with an efference copy ``u_m = (v, omega)`` every cup is moved
   through the exact relative motion of the base
   (:func:`mentaltrack.dynamics.point_in_next_frame`); the actuation noise of
   :class:`mentaltrack.sensors.Odometry` enters as process noise. The motion is
   affine in the state, so the prediction is the linear Kalman one, ``F s + o``
   and ``F P F^T + Q``: it is computed here directly (what
   :meth:`~filterpy.kalman.ExtendedKalmanFilter.predict` would compute, without
   its array copies and without building ``F``, ``B`` and ``Q`` separately;
   see the Notes of :class:`EKFTracker`). Without one (the robot is carried,
   stages 1-2) the filter has no idea that the robot moves: the mean stays put
   and only the covariance grows, so the gaze stays still relative to the
   body: egocentric search;
3. **gaze**: the head is turned to point at the predicted target, within the
   rate and angle limits, and the belief is the predicted bearing of every cup
   from the new gaze.

Implementation note: a filterpy filter object is mutable. The tracker keeps one
private :class:`~filterpy.kalman.ExtendedKalmanFilter` as a *workspace*: before
every update its ``x`` and ``P`` are set from the (immutable) :class:`EKFState`
passed in and ``R`` is passed with the call, so the result depends on the inputs
only, never on earlier calls. Two scratch matrices of the prediction belong to
the workspace too (every variable entry is written before use). The workspace
makes a tracker unsafe to share between threads (use one per thread, or
processes); it is excluded from the tracker's equality, hash and repr.

Speed: :meth:`EKFTracker.step` is the inner loop of every experiment, and
``python benchmarks/bench_ekf.py`` holds it to at most 1.5 times filterpy's bare
``predict()`` + ``update()`` on the same problem. Hence the public arguments are
checked by fast paths for the common case (float64 arrays of the right shape,
finite, else the full checks with their errors), the state and the result are
built without re-validating what the tracker computed itself
(:meth:`EKFState.validate` re-checks a state), and small-array work is done on
Python floats (the per-cup loops written out, generated once per number of
cups) or with few NumPy calls.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from itertools import compress
from typing import Any, NamedTuple

import numpy as np

from mentaltrack.dynamics import Abilities, RobotParams
from mentaltrack.dynamics._validation import (
    check_array,
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
    frozen_array,
)
from mentaltrack.dynamics.backends import SINC_SERIES_BELOW
from mentaltrack.sensors import Camera, LabelledObservation, Odometry
from mentaltrack.trackers.base import TrackerStep
from mentaltrack.trackers.servo import (
    _check_efference_copy,
    _check_observation,
    _observation_lists,
    max_gaze_rate,
)

__all__ = ["EKFTracker", "EKFState"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------- the model
def _relative_motion(
    q: list[float], v: float, omega: float, dt: float, scale: tuple[float, float] = (1.0, 1.0)
) -> tuple[float, float, float, float, list[float], list[float]]:
    """Exact one-step motion of fixed points in the base frame, in affine form.

    The unchecked kernel of the EKF's prediction, on Python floats (``m`` is
    small, so scalar arithmetic beats array calls); a test checks it against
    :func:`mentaltrack.dynamics.point_in_next_frame` and
    :func:`mentaltrack.dynamics.point_jacobians`.

    Parameters
    ----------
    q : list of float, length 2 m
        Points in the current base frame, ``(q_0x, q_0y, q_1x, ...)``, m.
    v : float
        Forward speed of the base during the step, m/s.
    omega : float
        Turning rate of the base during the step, rad/s.
    dt : float
        Step length, s.
    scale : tuple of float
        Factors applied to the two columns of ``G`` (the noise standard
        deviations of ``v`` and ``omega``, to get :math:`G\\,\\Sigma_u^{1/2}`).

    Returns
    -------
    c, s : float
        ``cos(omega dt)``, ``sin(omega dt)`` (by the double-angle formulas):
        :math:`F_q = R(-\\omega dt) = [[c, s], [-s, c]]`, the same for every point.
    ox, oy : float
        The offset :math:`-R(-\\omega dt)\\,d`: :math:`q^+ = F_q q + o`.
    G : list of float, length 4 m
        :math:`\\partial q^+ / \\partial (v, \\omega)`, row-major of shape
        (2 m, 2).
    moved : list of float, length 2 m
        The points in the next frame, :math:`q^+ = R(-\\omega dt)(q - d)`, m.

    Notes
    -----
    With :math:`a = \\omega dt / 2`, chord length :math:`L = v\\,dt\\,
    \\operatorname{sinc}(a)` and chord :math:`d = L(\\cos a, \\sin a)`,
    :math:`q^+ = R(-\\omega dt)(q - d)`: affine in :math:`q` for a known command,
    so the filter's linear prediction :math:`F s + B` is exact. The noise
    Jacobian is :math:`\\partial q^+/\\partial v = -R\\,\\partial d/\\partial v` and
    :math:`\\partial q^+/\\partial\\omega = -R\\,\\partial d/\\partial\\omega +
    dt\\,R'(q - d)` with :math:`R' = \\partial R(-\\theta)/\\partial\\theta = J R`,
    :math:`J = [[0, 1], [-1, 0]]`, so that :math:`R'(q - d) = J q^+ =
    (q^+_y, -q^+_x)`. As :math:`\\omega dt = 2 a`, :math:`R (\\cos a, \\sin a) =
    (\\cos a, -\\sin a)` and :math:`R (-\\sin a, \\cos a) = (\\sin a, \\cos a)`,
    which gives :math:`R d` and :math:`R\\,\\partial d/\\partial u` without a
    matrix product.
    """
    a = 0.5 * dt * omega
    ca = math.cos(a)
    sa = math.sin(a)
    if -SINC_SERIES_BELOW < a < SINC_SERIES_BELOW:
        a2 = a * a
        s = 1.0 - a2 / 6.0 + a2 * a2 / 120.0
        ds = -a / 3.0 + a2 * a / 30.0
    else:
        s = sa / a
        ds = (a * ca - sa) / (a * a)
    length = v * dt * s
    dx = length * ca  # the chord d
    dy = length * sa
    c = 1.0 - 2.0 * sa * sa  # cos(omega dt), omega dt = 2 a
    sn = 2.0 * sa * ca  # sin(omega dt)
    # R (cos a, sin a) = (cos a, -sin a) and R (-sin a, cos a) = (sin a, cos a)
    kv, kw = scale
    gv = dt * s * kv  # d(chord)/dv = dt sinc(a) (cos a, sin a)
    gv_x = -gv * ca
    gv_y = gv * sa
    lw = 0.5 * dt * v * dt * ds  # d(chord)/domega = lw (cos a, sin a) + h (-sin a, cos a)
    h = 0.5 * dt * length
    gw_x = -(lw * ca + h * sa) * kw
    gw_y = (lw * sa - h * ca) * kw
    dtk = dt * kw
    moved, G = _cup_kernels(len(q) // 2).move(q, c, sn, dx, dy, gv_x, gv_y, gw_x, gw_y, dtk)
    return c, sn, -length * ca, length * sa, G, moved


class _CupKernels(NamedTuple):
    """The per-cup arithmetic of a step for ``m`` cups (see :func:`_cup_kernels`)."""

    move: Callable[..., tuple[list[float], list[float]]]
    belief: Callable[[list[float], float], list[float]]


@functools.cache
def _cup_kernels(m: int) -> _CupKernels:
    """The step's per-cup arithmetic, written out cup by cup for ``m`` cups (compiled once).

    In the tracker's inner loop a Python ``for`` over three cups costs more than
    the arithmetic it runs (about a microsecond per loop, measured in the step by
    ``benchmarks/bench_ekf.py``), so these two functions are generated without
    loops, for each ``m`` on first use:

    ``move(q, c, s, dx, dy, gv_x, gv_y, gw_x, gw_y, dtk) -> (moved, G)``
        for every cup ``j``, with :math:`r_j = q_j - d`: ``moved_j = (c r_x + s r_y,
        c r_y - s r_x)`` (:math:`R(-\\omega dt)(q_j - d)`) and the rows ``2 j, 2 j + 1``
        of ``G``, ``[gv_x, gw_x + dtk moved_jy, gv_y, gw_y - dtk moved_jx]`` (see
        :func:`_relative_motion`), both flat lists;
    ``belief(q, gaze) -> list``
        for every cup ``j``, ``wrap(gaze - atan2(q_jy, q_jx))``.

    Parameters
    ----------
    m : int
        Number of cups, >= 1.

    Returns
    -------
    _CupKernels
        ``(move, belief)``.
    """
    m = check_int("m", m, minimum=1)
    xy = ", ".join(f"x{j}, y{j}" for j in range(m))
    move = ["def move(q, c, s, dx, dy, gv_x, gv_y, gw_x, gw_y, dtk):", f"    {xy} = q"]
    for j in range(m):
        move += [
            f"    x{j} -= dx",
            f"    y{j} -= dy",
            f"    x{j}, y{j} = c * x{j} + s * y{j}, c * y{j} - s * x{j}",
        ]
    rows = ", ".join(f"gv_x, gw_x + dtk * y{j}, gv_y, gw_y - dtk * x{j}" for j in range(m))
    move.append(f"    return [{xy}], [{rows}]")
    wrapped = ", ".join(f"(gaze - atan2(y{j}, x{j}) + PI) % TWO_PI - PI" for j in range(m))
    belief = ["def belief(q, gaze):", f"    {xy} = q", f"    return [{wrapped}]"]
    namespace = {"atan2": math.atan2, "PI": _PI, "TWO_PI": _TWO_PI}
    source = "\n".join(move + belief) + "\n"
    exec(compile(source, f"<mentaltrack.trackers.ekf cup kernels, m={m}>", "exec"), namespace)
    for name in ("move", "belief"):
        namespace[name].__module__ = __name__
        namespace[name].__qualname__ = f"_cup_kernels({m}).{name}"
    return _CupKernels(namespace["move"], namespace["belief"])


def _hx(s: np.ndarray, gaze_in_body: float, idx: tuple[int, ...]) -> np.ndarray:
    """Measurement ``(bearings, ranges)`` of the cups ``idx``, shape (2 k, 1)."""
    v = s.ravel().tolist()
    b, r = [], []
    for j in idx:
        qx, qy = v[2 * j], v[2 * j + 1]
        b.append((gaze_in_body - math.atan2(qy, qx) + _PI) % _TWO_PI - _PI)
        r.append(math.hypot(qx, qy))
    return np.array(b + r).reshape(-1, 1)


def _h_jacobian(s: np.ndarray, idx: tuple[int, ...]) -> np.ndarray:
    """Jacobian of :func:`_hx` with respect to the state, shape (2 k, 2 m)."""
    v = s.ravel().tolist()
    n, k = len(v), len(idx)
    H = [0.0] * (2 * k * n)
    for a, j in enumerate(idx):
        qx, qy = v[2 * j], v[2 * j + 1]
        r2 = qx * qx + qy * qy
        r = math.sqrt(r2)
        row_b, row_r = a * n + 2 * j, (a + k) * n + 2 * j
        H[row_b], H[row_b + 1] = qy / r2, -qx / r2
        H[row_r], H[row_r + 1] = qx / r, qy / r
    return np.array(H).reshape(2 * k, n)


def _wrapped_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    """Innovation ``z - h(x)`` with the bearing half wrapped to [-pi, pi)."""
    if z.shape != hx.shape:
        raise ValueError(f"z must have the shape of h(x) {hx.shape}, got {z.shape}")
    y = z - hx
    k = y.shape[0] // 2
    y[:k] = (y[:k] + _PI) % _TWO_PI - _PI
    return y




_new = object.__new__
_set = object.__setattr__
_SQRT_HALF = math.sqrt(0.5)
_frombuffer = np.frombuffer
_F64 = np.dtype(np.float64)
_BOOL = np.dtype(np.bool_)
_ndarray = np.ndarray
_PAIR = (2,)


def _efference_list(efference_copy: Any) -> list[float] | None:
    """``None``, or the efference copy ``[v, omega]`` after the public check.

    Fast path for a finite float64 array of shape (2,); anything else goes
    through :func:`mentaltrack.trackers.servo._check_efference_copy`, which
    raises ValueError/TypeError on bad input.
    """
    if efference_copy is None:
        return None
    if (
        type(efference_copy) is _ndarray
        and efference_copy.dtype is _F64
        and efference_copy.shape == _PAIR
    ):
        u = efference_copy.tolist()
        if math.isfinite(u[0] + u[1]):
            return u
    return _check_efference_copy(efference_copy).tolist()


def _all_seen(observation: Any, shape: tuple[int]) -> list[float] | None:
    """Fast path: ``bearing + range`` as a list if ``observation`` needs no further checks.

    That is a :class:`LabelledObservation` of float64 bearings and ranges and
    bool visibilities, all of ``shape``, every cup visible, the values finite
    and every range > 0. Anything else returns None, for the full check of
    :func:`mentaltrack.trackers.servo._observation_lists` (which raises on bad
    input).
    """
    if type(observation) is not LabelledObservation:
        return None
    b, r, vis = observation.bearing, observation.range, observation.visible
    if (
        type(b) is _ndarray and type(r) is _ndarray and type(vis) is _ndarray
        and b.dtype is _F64 and r.dtype is _F64 and vis.dtype is _BOOL
        and b.shape == shape and r.shape == shape and vis.shape == shape
        and False not in vis.tolist()
    ):
        ranges = r.tolist()
        z = b.tolist() + ranges
        if math.isfinite(sum(z)) and min(ranges) > 0.0:
            return z
    return None


class _Constants:
    """What :meth:`EKFTracker.step` needs, computed once from the tracker's parameters.

    Plain attributes on ``__slots__`` (cheaper to read in the inner loop than
    the frozen dataclass's fields or a dictionary). The arrays are read-only
    (``R`` is handed to filterpy, which must never write it in place), except
    the scratch matrices ``A`` and ``M`` of the prediction, part of the tracker's
    private workspace: every step with an efference copy fills their variable
    entries before use (see :meth:`EKFTracker._step`).
    """

    __slots__ = (
        "m", "n", "shape", "mean_shape", "all_cups", "R", "passive_Q", "floor", "sigma_u",
        "max_rate", "share", "gain", "dt", "joint_limits", "ones", "sigma_u_half", "floor_half",
        "out_slices",
        "A", "A_index", "M",
        # derived in _derive (views and packers: rebuilt, not pickled)
        "A_T", "M_P", "pack_z", "pack_out", "kernels",
    )
    _DERIVED = ("A_T", "M_P", "pack_z", "pack_out", "kernels")

    def __init__(self, tracker: EKFTracker) -> None:
        m = tracker.n_cups
        n = 2 * m
        self.m, self.n, self.shape, self.mean_shape = m, n, (m,), (n,)
        self.all_cups = tuple(range(m))
        var_b, var_r = tracker.bearing_noise**2, tracker.range_noise**2
        self.R = [np.diag(np.r_[np.full(k, var_b), np.full(k, var_r)]) for k in range(m + 1)]
        eye = np.eye(n)
        self.passive_Q = (tracker.passive_process_std**2 + tracker.process_floor) * eye
        self.floor = tracker.process_floor * eye if tracker.process_floor > 0.0 else None
        self.ones = np.ones(n * n)
        for a in [*self.R, self.passive_Q, self.floor, self.ones]:
            if a is not None:
                a.setflags(write=False)
        self.sigma_u = tuple(np.sqrt(np.diag(tracker.odometry.covariance)).tolist())
        self.sigma_u_half = tuple(x * _SQRT_HALF for x in self.sigma_u)
        self.floor_half = None if self.floor is None else 0.5 * self.floor
        ab, p = tracker.abilities, tracker.params
        self.max_rate = max_gaze_rate(ab, p)
        self.share = ab.body_share if ab.body_rotation else 0.0
        self.gain = float(tracker.gain)
        self.dt = p.dt
        self.joint_limits = (p.dt, p.turret_rate_max, p.pan_rate_max, *p.turret_limits,
                             *p.pan_limits)
        # F P F^T + G G^T = A M A^T with A = [F, G] (n, n + 2) and M = blockdiag(P,
        # I_2) (the step scales A by 1/sqrt 2): A_index are the flat positions in A
        # of G, row by row, then of the 2 x 2 blocks [[c, s], [-s, c]] of
        # F = I_m (x) R(-omega dt)
        w = n + 2
        self.A = np.zeros((n, w))
        self.A_index = np.array(
            [i * w + n + b for i in range(n) for b in (0, 1)]
            + [(2 * j + a) * w + 2 * j + b for j in range(m) for a in (0, 1) for b in (0, 1)]
        )
        self.M = np.eye(w)
        # the step's outputs in one array: mean, joints, joint rates, belief
        self.out_slices = (slice(0, n), slice(n, n + 2), slice(n + 2, n + 4), slice(n + 4, None))
        self._derive()

    def _derive(self) -> None:
        n, m = self.n, self.m
        self.A_T = self.A.T  # views: they follow every write into A and M
        self.M_P = self.M[:n, :n]
        # a list of floats -> a read-only float64 array in one C call (bytes are immutable)
        self.pack_z = [struct.Struct(f"{2 * k}d").pack for k in range(m + 1)]
        self.pack_out = struct.Struct(f"{n + 4 + m}d").pack
        self.kernels = _cup_kernels(m)  # generated functions do not pickle

    def __getstate__(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__ if k not in self._DERIVED}

    def __setstate__(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v)
        self._derive()  # a pickled view would come back as a copy, a packer not at all


# ----------------------------------------------------------------- the state
@dataclass(frozen=True, eq=False)
class EKFState:
    """Memory of an :class:`EKFTracker` between steps (immutable).

    Parameters
    ----------
    mean : numpy.ndarray, shape (2 m,)
        Estimated cup positions in the base frame for the coming frame,
        ``(q_0x, q_0y, q_1x, ...)``, m (x forward, y to the left).
    covariance : numpy.ndarray, shape (2 m, 2 m)
        Their covariance, m^2 (symmetric positive definite).
    joints : numpy.ndarray, shape (2,)
        Turret and pan angles the tracker knows it has (the integral of its own
        joint-rate commands from the angles given at reset), rad.
    target : int
        Slot of the target cup.
    """

    mean: np.ndarray
    covariance: np.ndarray
    joints: np.ndarray
    target: int

    def __post_init__(self) -> None:
        mean = check_array("mean", self.mean, ndim=1)
        n = mean.shape[0]
        if n == 0 or n % 2:
            raise ValueError(f"mean must have shape (2 m,) with m >= 1, got shape {mean.shape}")
        cov = check_array("covariance", self.covariance, ndim=2)
        if cov.shape != (n, n):
            raise ValueError(f"covariance must have shape ({n}, {n}), got shape {cov.shape}")
        if not np.allclose(cov, cov.T, rtol=1e-12, atol=0.0):
            raise ValueError(f"covariance must be symmetric, got {cov!r}")
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ValueError(f"covariance must be positive definite, got {cov!r}") from None
        joints = check_array("joints", self.joints, last=(2,), ndim=1)
        t = check_int("target", self.target, minimum=0)
        if t >= n // 2:
            raise ValueError(f"target must be < the number of cups {n // 2}, got {t}")
        object.__setattr__(self, "mean", frozen_array(mean))
        object.__setattr__(self, "covariance", frozen_array(cov))
        object.__setattr__(self, "joints", frozen_array(joints))
        object.__setattr__(self, "target", t)

    def validate(self) -> EKFState:
        """Check the state's invariants again; the debug path of the tracker's results.

        :meth:`EKFTracker.step` builds its states without the constructor's
        checks (their values come from checked inputs; the Cholesky test alone
        would cost a tenth of a step). This runs those checks on the state as it
        is, and also that its arrays are read-only.

        Returns
        -------
        EKFState
            ``self``, unchanged.

        Raises
        ------
        ValueError
            If a shape is wrong, a value not finite, the covariance not
            symmetric positive definite, the target out of range or an array
            writeable.
        """
        EKFState(self.mean, self.covariance, self.joints, self.target)
        for name in ("mean", "covariance", "joints"):
            if getattr(self, name).flags.writeable:
                raise ValueError(f"{name} must be read-only")
        return self

    @property
    def positions(self) -> np.ndarray:
        """Estimated cup positions in the base frame, shape (m, 2), m."""
        return self.mean.reshape(-1, 2)

    @property
    def gaze_in_body(self) -> float:
        """Known gaze direction relative to the base, turret + pan, rad."""
        return float(self.joints[0] + self.joints[1])

    def bearings(self) -> np.ndarray:
        """Bearings of the estimated cup positions from the known gaze, shape (m,), rad.

        Returns
        -------
        numpy.ndarray, shape (m,)
            ``wrap(gaze_in_body - atan2(q_y, q_x))``, positive to the right.
        """
        q = self.positions
        return (self.gaze_in_body - np.arctan2(q[:, 1], q[:, 0]) + _PI) % _TWO_PI - _PI


# --------------------------------------------------------------- the tracker
@dataclass(frozen=True)
class EKFTracker:
    """Dead-reckoning mental tracker: an EKF on the cups' base-frame positions (filterpy).

    Parameters
    ----------
    abilities : Abilities
        The developmental stage (:func:`mentaltrack.dynamics.stage`): which
        joints serve the gaze (stage 1 the pan only).
    params : RobotParams
        The robot: step ``dt``, joint rate and angle limits.
    odometry : Odometry
        The actuation noise of the locomotion about its command; its
        covariance (mapped through the motion Jacobian) is the process noise
        when an efference copy is given.
    bearing_noise : float
        Standard deviation of the camera's bearing measurements, rad (the
        filter's ``R``); must equal the camera's for a consistent filter.
    range_noise : float
        Standard deviation of the camera's range measurements, m.
    passive_process_std : float
        Standard deviation per step of each cup coordinate's unmodelled motion
        when there is no efference copy (the robot is carried), m. It only
        inflates the covariance; the mean does not move.
    process_floor : float
        Variance added to every state coordinate each step, m^2. The default 0
        adds none: the prediction (a rotation plus a positive semi-definite
        noise term) and the Joseph-form update keep a positive definite
        covariance positive definite; a small floor guards long runs without
        motion noise against round-off.
    gain : float
        Fraction of the gaze error towards the predicted target removed per
        step, in (0, 1]; 1 points straight at it when the rate limit allows.
    unseen_range : float
        Range assumed at :meth:`reset` for a cup not seen in the first frame
        whose carried range is not > 0, m.
    unseen_std : float
        Standard deviation of each coordinate of a cup not seen at reset, m.
    n_cups : int
        Number of cups ``m``; the state has dimension ``2 m``.
    name : str
        Short name used in results.

    Notes
    -----
    **Prediction.** With an efference copy :math:`u_m = (v, \\omega)` the state
    (cups :math:`q_j`) moves exactly as :math:`q_j^+ = R(-\\omega dt)(q_j - d)`
    (:func:`_relative_motion`), so :math:`F = I_m \\otimes R(-\\omega dt)` and

    .. math::

        P^+ = F P F^T + G\\,\\Sigma_u G^T + \\epsilon I,\\qquad
        G = \\partial s^+ / \\partial u_m,

    with :math:`\\Sigma_u` = :attr:`Odometry.covariance` and :math:`\\epsilon` =
    ``process_floor``. Without one, :math:`s^+ = s` and :math:`P^+ = P +
    (\\sigma_p^2 + \\epsilon) I` (:math:`\\sigma_p` = ``passive_process_std``).
    The covariance is then symmetrised, :math:`(P^+ + P^{+T})/2`. As computed,
    with :math:`A = [F, G\\,\\Sigma_u^{1/2}]/\\sqrt 2` and :math:`M =
    \\operatorname{blockdiag}(P, I_2)`, :math:`P^+/2 = A M A^T + \\epsilon I/2`
    (two matrix products for both terms), and the symmetrised covariance is
    that plus its transpose, exactly symmetric.

    **Measurement** of a visible cup :math:`j`, with the known gaze in body
    :math:`\\gamma_b` = turret + pan: bearing :math:`\\operatorname{wrap}
    (\\gamma_b - \\operatorname{atan2}(q_{jy}, q_{jx}))` (positive to the right)
    and range :math:`\\|q_j\\|`. Only the :math:`k` visible cups enter: ``z`` is
    the column :math:`(b, r)` of shape (2 k, 1), ``R`` =
    diag(:math:`\\sigma_b^2 I_k, \\sigma_r^2 I_k`); the innovation's bearings are
    wrapped and the covariance update is filterpy's Joseph form
    :math:`P = (I - KH) P (I - KH)^T + K R K^T`, symmetrised.

    **Gaze.** From the predicted target :math:`q_t^+`: :math:`u_v =
    \\operatorname{clip}(g\\,\\operatorname{wrap}(\\operatorname{atan2}(q^+_{ty},
    q^+_{tx}) - \\gamma_b)/dt, \\pm u_{max})`, split into joint rates by the
    stage's synergy; the new joint angles are integrated as the robot does
    (rate and angle limits). The belief is :math:`\\operatorname{wrap}
    (\\gamma_b^+ - \\operatorname{atan2}(q^+_{jy}, q^+_{jx}))` for every cup.

    **Initialisation** from the labelled first frame: :math:`q_j = r_j(\\cos
    \\beta_j, \\sin\\beta_j)`, :math:`\\beta_j = \\gamma_b - b_j`, with covariance
    :math:`J\\,\\mathrm{diag}(\\sigma_b^2, \\sigma_r^2) J^T`,
    :math:`J = \\partial q_j / \\partial (b_j, r_j)`.
    """

    abilities: Abilities
    params: RobotParams = field(default_factory=RobotParams)
    odometry: Odometry = field(default_factory=Odometry)
    bearing_noise: float = math.radians(0.2)
    range_noise: float = 0.01
    passive_process_std: float = 0.03
    process_floor: float = 0.0
    gain: float = 1.0
    unseen_range: float = 1.5
    unseen_std: float = 1.0
    n_cups: int = 3
    name: str = "ekf"
    _workspace: Any = field(init=False, repr=False, compare=False)
    _const: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got {type(self.abilities).__name__}")
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        if not isinstance(self.odometry, Odometry):
            raise TypeError(f"odometry must be an Odometry, got {type(self.odometry).__name__}")
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("bearing_noise", check_positive("bearing_noise", self.bearing_noise))
        set_("range_noise", check_positive("range_noise", self.range_noise))
        set_(
            "passive_process_std",
            check_nonnegative("passive_process_std", self.passive_process_std),
        )
        set_("process_floor", check_nonnegative("process_floor", self.process_floor))
        set_("gain", check_interval("gain", self.gain, 0.0, 1.0, closed=(False, True)))
        set_("unseen_range", check_positive("unseen_range", self.unseen_range))
        set_("unseen_std", check_positive("unseen_std", self.unseen_std))
        set_("n_cups", check_int("n_cups", self.n_cups, minimum=1))
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {self.name!r}")

        from filterpy.kalman import ExtendedKalmanFilter

        n = 2 * self.n_cups
        set_("_workspace", ExtendedKalmanFilter(dim_x=n, dim_z=n))
        set_("_const", _Constants(self))

    @classmethod
    def from_camera(
        cls,
        abilities: Abilities,
        camera: Camera,
        odometry: Odometry | None = None,
        **kwargs: Any,
    ) -> EKFTracker:
        """A tracker whose measurement noise and robot are those of ``camera``.

        Parameters
        ----------
        abilities : Abilities
            The developmental stage.
        camera : Camera
            Supplies ``bearing_noise``, ``range_noise``, the robot parameters
            and the number of cups.
        odometry : Odometry, optional
            Actuation noise (default ``Odometry()``).
        **kwargs
            Further :class:`EKFTracker` parameters.

        Returns
        -------
        EKFTracker
        """
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a Camera, got {type(camera).__name__}")
        return cls(
            abilities,
            params=camera.model.params,
            odometry=odometry if odometry is not None else Odometry(),
            bearing_noise=camera.bearing_noise,
            range_noise=camera.range_noise,
            n_cups=camera.n_cups,
            **kwargs,
        )

    # ------------------------------------------------------------ protocol
    def reset(self, observation: LabelledObservation, joints: Any, target: int) -> EKFState:
        """Initialise the filter from the labelled first frame.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), cups labelled.
        joints : array_like, shape (2,)
            Turret and pan angles at the start, rad.
        target : int
            Slot of the target cup.

        Returns
        -------
        EKFState
            Mean from the frame's bearings and ranges, covariance from the
            camera noise (see Notes of :class:`EKFTracker`).
        """
        m = self.n_cups
        obs = _check_observation("observation", observation, m)
        j = check_array("joints", joints, last=(2,), ndim=1)
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        seen = obs.visible
        r = np.where(obs.range > 0.0, obs.range, self.unseen_range)
        beta = (j[0] + j[1]) - obs.bearing
        cb, sb = np.cos(beta), np.sin(beta)
        mean = np.stack([r * cb, r * sb], axis=-1).reshape(-1)
        cov = np.zeros((2 * m, 2 * m))
        var_b, var_r = self.bearing_noise**2, self.range_noise**2
        for i in range(m):
            if seen[i]:
                J = np.array([[r[i] * sb[i], cb[i]], [-r[i] * cb[i], sb[i]]])
                block = (J * np.array([var_b, var_r])) @ J.T
            else:
                block = self.unseen_std**2 * np.eye(2)
            cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = block
        cov = 0.5 * (cov + cov.T)
        return EKFState(mean, cov, j, t)

    def step(
        self,
        state: EKFState,
        efference_copy: np.ndarray | None,
        observation: LabelledObservation | None,
    ) -> TrackerStep:
        """Correct with the visible cups, predict with the efference copy, point the gaze.

        Parameters
        ----------
        state : EKFState
            From :meth:`reset` or the previous step.
        efference_copy : numpy.ndarray of shape (2,), or None
            Locomotion ``(v, omega)`` about to be executed, m/s and rad/s;
            ``None`` when moved passively (no prediction of motion).
        observation : LabelledObservation or None
            The current labelled frame, shape (m,), or ``None`` without vision.

        Returns
        -------
        TrackerStep
            ``state`` the predicted :class:`EKFState`; ``belief`` the predicted
            bearings, shape (m,), rad; ``ok`` False when the update failed (a
            singular innovation covariance or a non-finite result: the update is
            then skipped); ``info`` holds ``"covariance"`` (shape (2 m, 2 m))
            and ``"n_visible"``.
        """
        if type(state) is not EKFState and not isinstance(state, EKFState):
            raise TypeError(f"state must be an EKFState, got {type(state).__name__}")
        const = self._const
        if state.mean.shape != const.mean_shape:
            raise ValueError(
                f"state must hold {const.m} cups, got mean of shape {state.mean.shape}"
            )
        u = _efference_list(efference_copy)
        z = None
        seen: tuple[int, ...] = ()
        if observation is not None:
            z = _all_seen(observation, const.shape)  # the common case, checked cheaply
            if z is not None:
                seen = const.all_cups
            else:  # the general check (raises on bad input) and selection
                _, b, r, vis = _observation_lists("observation", observation, const.m)
                seen = tuple(compress(range(const.m), vis))
                z = [b[i] for i in seen] + [r[i] for i in seen]
        out = self._step(state, u, z, seen)
        if out is None:  # the update failed: predict from the prior alone
            out = replace(self._step(state, u, None, ()), ok=False)
        return out

    def _step(
        self,
        state: EKFState,
        u: list[float] | None,
        z: list[float] | None,
        seen: tuple[int, ...],
    ) -> TrackerStep | None:
        """Update with the cups ``seen``, predict, point the gaze; None if the update failed.

        ``u`` is None or the checked efference copy ``[v, omega]``; ``z`` the
        checked measurement ``(bearings of seen, ranges of seen)``, a list of
        ``2 len(seen)`` floats (unused when nothing is seen). Everything here is
        computed from checked inputs, so the results are built without
        re-validation (see :meth:`EKFState.validate`).
        """
        const = self._const
        n = const.n
        turret, pan = state.joints.tolist()
        gb = turret + pan
        k = len(seen)
        if k:  # ---- update (filterpy)
            ws = self._workspace
            ws.x = state.mean.reshape(n, 1)
            ws.P = state.covariance
            # the filterpy boundary: z a column (2 k, 1) (the packer takes exactly 2 k
            # floats), R (2 k, 2 k) by construction
            z = _frombuffer(const.pack_z[k](*z)).reshape(-1, 1)  # read-only
            try:
                ws.update(
                    z, _h_jacobian, _hx, R=const.R[k], args=(seen,), hx_args=(gb, seen),
                    residual=_wrapped_residual,
                )
            except (np.linalg.LinAlgError, ZeroDivisionError):  # singular S, a cup at q = 0
                return None
            x, P = ws.x, ws.P
            if x.shape != (n, 1) or P.shape != (n, n):  # the filterpy boundary
                raise RuntimeError(
                    f"filterpy returned x {x.shape} and P {P.shape}, expected ({n}, 1) and"
                    f" ({n}, {n})"
                )
            q = x.ravel().tolist()
        else:
            P = state.covariance
            q = state.mean.tolist()
        # ---- predict: s+ = F s + o, P+ = F P F^T + Q (exact: the motion is affine),
        # then cov = (P+ + P+^T) / 2
        if u is None:
            P = P + const.passive_Q
            cov = P.T.copy()
            cov += P
            cov *= 0.5
        else:
            c, sn, _, _, G, q = _relative_motion(q, u[0], u[1], const.dt, const.sigma_u_half)
            # P+ / 2 = A M A^T with A = [F, G Sigma_u^(1/2)] / sqrt(2) (G from the
            # kernel already scaled) and M = blockdiag(P, I): the scratch A and M
            # filled before use; ndarray.dot is cheaper than the matmul ufunc here
            A = const.A
            h = _SQRT_HALF
            ch, sh = c * h, sn * h
            G += (ch, sh, -sh, ch) * const.m  # the entries of A, in the order of A_index
            A.put(const.A_index, G)
            const.M_P[...] = P
            P = A.dot(const.M).dot(const.A_T)
            if const.floor is not None:
                P += const.floor_half
            cov = P.T.copy()
            cov += P
        # a non-finite result can only come from the update (the prediction of a
        # finite state with a finite command is finite)
        if not math.isfinite(sum(q) + cov.ravel().dot(const.ones) if k else sum(q)):
            if k:
                return None
            raise FloatingPointError(
                f"the EKF prediction is not finite (mean {q!r}); state or inputs out of range"
            )
        cov.setflags(write=False)
        # ---- gaze at the predicted target, within the stage's rate limit
        t = state.target
        err = (math.atan2(q[2 * t + 1], q[2 * t]) - gb + _PI) % _TWO_PI - _PI
        lim = const.max_rate
        u_v = const.gain * err / const.dt
        u_v = -lim if u_v < -lim else (lim if u_v > lim else u_v)
        turret_rate = const.share * u_v
        pan_rate = u_v - turret_rate
        # the joints integrated as the robot does (servo._integrate_joints, inlined)
        dt, rt_max, rp_max, lo_t, hi_t, lo_p, hi_p = const.joint_limits
        rt = -rt_max if turret_rate < -rt_max else (rt_max if turret_rate > rt_max else turret_rate)
        rp = -rp_max if pan_rate < -rp_max else (rp_max if pan_rate > rp_max else pan_rate)
        jt = turret + rt * dt
        jp = pan + rp * dt
        jt = lo_t if jt < lo_t else (hi_t if jt > hi_t else jt)
        jp = lo_p if jp < lo_p else (hi_p if jp > hi_p else jp)
        gb_new = jt + jp
        belief = const.kernels.belief(q, gb_new)  # bearings from the new gaze
        q += (jt, jp, turret_rate, pan_rate)
        q += belief
        # one read-only array, handed out as views: (mean, joints, joint rates, belief)
        out = _frombuffer(const.pack_out(*q))
        # the frozen results filled directly (no __init__, no re-validation: see
        # EKFState.validate); the same objects as their constructors would give
        s_mean, s_joints, s_rates, s_belief = const.out_slices
        new_state = _new(EKFState)
        _set(new_state, "__dict__", {
            "mean": out[s_mean], "covariance": cov, "joints": out[s_joints], "target": t,
        })
        result = _new(TrackerStep)
        _set(result, "__dict__", {
            "state": new_state, "gaze_rate": u_v, "joint_rates": out[s_rates],
            "belief": out[s_belief], "ok": True, "info": {"covariance": cov, "n_visible": k},
        })
        return result
