"""The robot's explicit state-space model: ``x[n] = f(x[n-1], u[n-1])``, ``y[n] = g(x[n])``.

State ``x = (px, py, theta, turret, pan, tilt)``:

==========  ============================================================  =====
index       meaning                                                       unit
==========  ============================================================  =====
``PX``      base position, world x                                        m
``PY``      base position, world y                                        m
``THETA``   base heading, counter-clockwise from world x                  rad
``TURRET``  turret (trunk) angle relative to the base, counter-clockwise  rad
``PAN``     camera pan relative to the turret, counter-clockwise          rad
``TILT``    camera tilt, up positive                                      rad
==========  ============================================================  =====

Input ``u = (v, omega, turret_rate, pan_rate, tilt_rate)`` in m/s and rad/s.

The equations are written once, against the component operations of
:mod:`mentaltrack.dynamics.backends`, and evaluate with NumPy (any leading batch
axes), CasADi (``SX``/``MX``) and PyTorch (differentiable).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import (
    check_angle,
    check_array,
    check_batch,
    check_finite_scalar,
    check_positive,
)
from mentaltrack.dynamics.backends import NumpyOps, ops_for

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "PX",
    "PY",
    "THETA",
    "TURRET",
    "PAN",
    "TILT",
    "V",
    "OMEGA",
    "TURRET_RATE",
    "PAN_RATE",
    "TILT_RATE",
    "RobotParams",
    "RobotModel",
    "wrap_angle",
]

STATE_NAMES: tuple[str, ...] = ("px", "py", "theta", "turret", "pan", "tilt")
INPUT_NAMES: tuple[str, ...] = ("v", "omega", "turret_rate", "pan_rate", "tilt_rate")
PX, PY, THETA, TURRET, PAN, TILT = range(6)
V, OMEGA, TURRET_RATE, PAN_RATE, TILT_RATE = range(5)
N_STATES = len(STATE_NAMES)
N_INPUTS = len(INPUT_NAMES)


def wrap_angle(a: Any) -> Any:
    """Wrap angles to ``[-pi, pi)``.

    Parameters
    ----------
    a : float, array_like or torch.Tensor
        Angles in radians, any shape. Lists and tuples are converted to NumPy.

    Returns
    -------
    float, numpy.ndarray or torch.Tensor
        ``(a + pi) mod 2 pi - pi``, of the type and shape of ``a`` (floats stay
        floats, so the function serves scalar hot paths as well as arrays).
    """
    if isinstance(a, (list, tuple)):
        a = check_array("a", a, allow_nan=True)
    elif a is None or isinstance(a, (str, bytes, bool, np.bool_)):
        raise TypeError(f"a must be angles (a float or an array), got {a!r:.80}")
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _limits(name: str, value: Any) -> tuple[float, float]:
    try:
        if isinstance(value, (str, bytes)) or any(
            isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                                    np.floating))
            for v in value
        ):
            raise TypeError
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a pair (low, high) of floats, got {value!r}") from exc
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise ValueError(f"{name} must satisfy low < high (inf allowed), got {value!r}")
    for end, v in (("low", lo), ("high", hi)):
        if math.isfinite(v):  # an angle limit beyond one turn is degrees given by mistake
            check_angle(f"{name} ({end})", v)
    return lo, hi


@dataclass(frozen=True)
class RobotParams:
    """Frozen physical parameters of the robot (Nomad 200 base, turret, pan-tilt camera).

    Parameters
    ----------
    dt : float
        Sampling period of the discrete-time model, s. Must be > 0.
    v_max : float
        Forward speed limit, m/s: ``|v| <= v_max``.
    omega_max : float
        Base turning-rate limit, rad/s.
    turret_rate_max, pan_rate_max, tilt_rate_max : float
        Joint rate limits, rad/s.
    turret_limits, pan_limits, tilt_limits : tuple of float
        Joint angle limits ``(low, high)``, rad; ``inf`` means unlimited, a
        finite limit beyond one turn (``2 pi``) is refused as degrees given by
        mistake. The Nomad 200 turret turns without limit; the Sony EVI-D30
        pans +/-100 deg and tilts +/-25 deg.
    camera_height : float
        Height of the optical centre above the floor, m. The camera sits on the
        turret axis, above the base centre.

    Notes
    -----
    Rates outside their limits are clipped (the actuator saturates); joint
    angles that would leave their limits stop at the limit. Both make ``f``
    piecewise smooth: the Jacobians are those of the branch in force.
    """

    dt: float = 0.1
    v_max: float = 0.5
    omega_max: float = 1.0
    turret_rate_max: float = 1.0
    pan_rate_max: float = 1.4
    tilt_rate_max: float = 0.87
    turret_limits: tuple[float, float] = (-math.inf, math.inf)
    pan_limits: tuple[float, float] = (-math.radians(100.0), math.radians(100.0))
    tilt_limits: tuple[float, float] = (-math.radians(25.0), math.radians(25.0))
    camera_height: float = 0.9

    def __post_init__(self) -> None:
        for name in (
            "dt", "v_max", "omega_max", "turret_rate_max", "pan_rate_max", "tilt_rate_max"
        ):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("turret_limits", "pan_limits", "tilt_limits"):
            object.__setattr__(self, name, _limits(name, getattr(self, name)))
        object.__setattr__(
            self, "camera_height", check_finite_scalar("camera_height", self.camera_height)
        )

    @property
    def rate_limits(self) -> np.ndarray:
        """Input magnitude limits, shape (5,), in the order of :data:`INPUT_NAMES`."""
        return np.array(
            [self.v_max, self.omega_max, self.turret_rate_max, self.pan_rate_max,
             self.tilt_rate_max]
        )

    @property
    def joint_limits(self) -> np.ndarray:
        """Joint angle limits, shape (3, 2): rows turret, pan, tilt; columns low, high."""
        return np.array([self.turret_limits, self.pan_limits, self.tilt_limits])

    def replace(self, **changes: Any) -> RobotParams:
        """Return a copy with some fields changed (validated again)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(values)
        if unknown:
            raise TypeError(f"RobotParams has no parameter(s) {sorted(unknown)}")
        values.update(changes)
        return RobotParams(**values)


@dataclass(frozen=True, eq=False)
class RobotModel:
    """The robot among point landmarks (the cups): pure ``f``, ``g`` and their Jacobians.

    Parameters
    ----------
    params : RobotParams
        Physical parameters.
    landmarks : array_like, shape (m, 2)
        World positions of the landmarks (cup centres), m.
    landmark_height : float
        Height of the point on each landmark the camera fixates (the cup's
        rim), m.

    Notes
    -----
    **Next state.** Under zero-order hold the base moves on a circular arc. With
    clipped inputs :math:`v, \\omega` and :math:`a = \\omega\\,dt/2`,

    .. math::

        p_x^+ = p_x + v\\,dt\\,\\operatorname{sinc}(a)\\cos(\\theta + a),\\quad
        p_y^+ = p_y + v\\,dt\\,\\operatorname{sinc}(a)\\sin(\\theta + a),\\quad
        \\theta^+ = \\theta + \\omega\\,dt,

    with :math:`\\operatorname{sinc}(a) = \\sin a / a`, which is exact for every
    :math:`\\omega` and smooth through :math:`\\omega = 0` (the chord of the arc
    has length :math:`2 (v/\\omega) \\sin a`, in direction :math:`\\theta + a`).
    Each joint integrates its clipped rate and stops at its angle limits.

    **Sensation.** For landmark :math:`j` at :math:`(l_x, l_y)`, with
    :math:`d = l - p`, range :math:`r = \\|d\\|` and gaze direction
    :math:`\\gamma = \\theta + \\phi_{turret} + \\psi_{pan}`:

    .. math::

        b_j = \\operatorname{wrap}(\\gamma - \\operatorname{atan2}(d_y, d_x)),\\quad
        r_j = \\|d\\|,\\quad
        e_j = \\operatorname{atan2}(h_l - h_c, r_j) - \\tau .

    The bearing :math:`b_j` is the angle from the optical axis, **positive to the
    right** (clockwise), as in the paper's figures 6 and 7. ``g`` returns
    ``(b_0..b_{m-1}, r_0..r_{m-1}, e_0..e_{m-1})``.
    """

    params: RobotParams = field(default_factory=RobotParams)
    landmarks: Any = field(default_factory=lambda: np.zeros((0, 2)))
    landmark_height: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        lm = check_array("landmarks", self.landmarks, last=(2,), ndim=2).copy()
        lm.setflags(write=False)
        object.__setattr__(self, "landmarks", lm)
        object.__setattr__(
            self, "landmark_height", check_finite_scalar("landmark_height", self.landmark_height)
        )

    # ------------------------------------------------------------------ sizes
    @property
    def n_landmarks(self) -> int:
        """Number of landmarks ``m``."""
        return int(self.landmarks.shape[0])

    @property
    def dt(self) -> float:
        """Sampling period, s."""
        return self.params.dt

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the ``3 m`` outputs of :meth:`g`, in order."""
        m = range(self.n_landmarks)
        return (
            tuple(f"bearing_{j}" for j in m)
            + tuple(f"range_{j}" for j in m)
            + tuple(f"elevation_{j}" for j in m)
        )

    # ---------------------------------------------------- shared equations
    def _clipped_inputs(self, ops: Any, u: Sequence[Any]) -> list[Any]:
        lim = self.params.rate_limits
        return [ops.clip(u[i], -float(lim[i]), float(lim[i])) for i in range(N_INPUTS)]

    def _next_components(
        self, ops: Any, x: Sequence[Any], u: Sequence[Any], saturate: bool = True
    ) -> list[Any]:
        p = self.params
        dt = p.dt
        v, w, rt, rp, rl = self._clipped_inputs(ops, u) if saturate else u
        a = 0.5 * dt * w
        chord = v * dt * ops.sinc(a)
        heading = x[THETA] + a
        joints = [x[TURRET] + rt * dt, x[PAN] + rp * dt, x[TILT] + rl * dt]
        if saturate:  # each joint stops at its angle limits
            jl = p.joint_limits
            joints = [ops.clip(q, float(jl[k, 0]), float(jl[k, 1])) for k, q in enumerate(joints)]
        return [
            x[PX] + chord * ops.cos(heading),
            x[PY] + chord * ops.sin(heading),
            x[THETA] + w * dt,
            *joints,
        ]

    def _output_components(
        self, ops: Any, x: Sequence[Any], bearings_only: bool = False
    ) -> tuple[list, list, list]:
        gaze = x[THETA] + x[TURRET] + x[PAN]
        hz = self.landmark_height - self.params.camera_height
        bearings, ranges, elevations = [], [], []
        for lx, ly in self.landmarks.tolist():
            dx = lx - x[PX]
            dy = ly - x[PY]
            err = gaze - ops.atan2(dy, dx)
            bearings.append(ops.atan2(ops.sin(err), ops.cos(err)))
            if not bearings_only:
                r = ops.sqrt(dx * dx + dy * dy)
                ranges.append(r)
                elevations.append(ops.atan2(hz + 0.0 * r, r) - x[TILT])
        return bearings, ranges, elevations

    # ------------------------------------------------------------ f and g
    def f(self, x: Any, u: Any) -> Any:
        """Next state ``x[n] = f(x[n-1], u[n-1])`` (exact zero-order hold).

        Parameters
        ----------
        x : array, shape (..., 6)
            State (see :data:`STATE_NAMES`); NumPy, PyTorch, or a CasADi column
            of length 6.
        u : array, shape (..., 5)
            Input (see :data:`INPUT_NAMES`), broadcast against ``x``.

        Returns
        -------
        array, shape (..., 6)
            Next state, in the library of ``x``.
        """
        ops = ops_for(x)
        if isinstance(ops, NumpyOps):
            x = check_array("x", x, last=(N_STATES,))
            u = check_array("u", u, last=(N_INPUTS,))
            return self._next_numpy(x, u, check_batch({}, x=x, u=u))
        xs, us = _split(x, N_STATES, "x"), _split(u, N_INPUTS, "u")
        return _join(self._next_components(ops, xs, us), x)

    def _next_numpy(self, x: np.ndarray, u: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
        """:meth:`f` on checked float64 NumPy arrays of batch shape ``batch``.

        The equations of :meth:`_next_components`, with the clips and the
        joints' integration done on the stacked components at once: every
        element goes through the same floating-point operations, so the result
        is the same bit for bit (the sines and cosines see the same arrays).
        """
        p = self.params
        dt = p.dt
        lim = p.rate_limits
        uc = np.clip(u, -lim, lim)
        v, w = uc[..., V], uc[..., OMEGA]
        a = 0.5 * dt * w
        chord = v * dt * NumpyOps.sinc(a)
        heading = x[..., THETA] + a
        out = np.empty(batch + (N_STATES,))
        out[..., PX] = x[..., PX] + chord * np.cos(heading)
        out[..., PY] = x[..., PY] + chord * np.sin(heading)
        out[..., THETA] = x[..., THETA] + w * dt
        jl = p.joint_limits  # rows turret, pan, tilt: the states and rates in that order
        out[..., TURRET:] = np.clip(x[..., TURRET:] + uc[..., TURRET_RATE:] * dt,
                                    jl[:, 0], jl[:, 1])
        return out

    def g(self, x: Any) -> Any:
        """Sensation ``y[n] = g(x[n])``: bearing, range and elevation of every landmark.

        Parameters
        ----------
        x : array, shape (..., 6)
            State.

        Returns
        -------
        array, shape (..., 3 m)
            ``(bearing_0..bearing_{m-1}, range_0.., elevation_0..)``: bearings
            from the optical axis in ``[-pi, pi)`` rad, positive to the right;
            planar ranges from the camera axis in m; elevations above the
            optical axis in rad.
        """
        ops = ops_for(x)
        if isinstance(ops, NumpyOps):
            x = check_array("x", x, last=(N_STATES,))
        b, r, e = self._output_components(ops, _split(x, N_STATES, "x"))
        return _join(b + r + e, x)

    def bearing(self, x: Any) -> Any:
        """Bearings of the landmarks, shape (..., m), rad (positive to the right).

        Parameters
        ----------
        x : array, shape (..., 6)
            State.
        """
        ops = ops_for(x)
        if isinstance(ops, NumpyOps):
            x = check_array("x", x, last=(N_STATES,))
        b, _, _ = self._output_components(ops, _split(x, N_STATES, "x"), bearings_only=True)
        return _join(b, x)

    def range(self, x: Any) -> Any:
        """Planar ranges of the landmarks from the camera axis, shape (..., m), m.

        Parameters
        ----------
        x : array, shape (..., 6)
            State.
        """
        m = self.n_landmarks
        return self.g(x)[..., m : 2 * m]

    def elevation(self, x: Any) -> Any:
        """Elevations of the landmarks above the optical axis, shape (..., m), rad.

        Parameters
        ----------
        x : array, shape (..., 6)
            State.
        """
        m = self.n_landmarks
        return self.g(x)[..., 2 * m :]

    def gaze_direction(self, x: Any) -> Any:
        """World direction of the optical axis ``theta + turret + pan``, shape (...), rad.

        Parameters
        ----------
        x : array, shape (..., 6)
            State.
        """
        x = check_array("x", x, last=(N_STATES,))
        return x[..., THETA] + x[..., TURRET] + x[..., PAN]

    def continuous(self, x: Any, u: Any) -> np.ndarray:
        """Continuous-time vector field ``dx/dt`` for the clipped input (NumPy).

        Joint angle limits are not applied (they are a discrete-time stop).
        Used to check the exact discretisation against numerical integration.

        Parameters
        ----------
        x : array_like, shape (..., 6)
        u : array_like, shape (..., 5)

        Returns
        -------
        numpy.ndarray, shape (..., 6)
        """
        x = check_array("x", x, last=(N_STATES,))
        u = check_array("u", u, last=(N_INPUTS,))
        check_batch({}, x=x, u=u)
        v, w, rt, rp, rl = self._clipped_inputs(NumpyOps, _split(u, N_INPUTS, "u"))
        th = x[..., THETA]
        out = [v * np.cos(th), v * np.sin(th), w, rt, rp, rl]
        return np.stack(np.broadcast_arrays(*out), axis=-1)

    # ---------------------------------------------------------- Jacobians
    def Fx(self, x: Any, u: Any) -> np.ndarray:
        """Jacobian of :meth:`f` with respect to the state, shape (..., 6, 6).

        Parameters
        ----------
        x : array_like, shape (..., 6)
            State.
        u : array_like, shape (..., 5)
            Input, broadcast against ``x``.

        Returns
        -------
        numpy.ndarray, shape (..., 6, 6)

        Notes
        -----
        :math:`\\partial p_x^+/\\partial\\theta = -v\\,dt\\,\\operatorname{sinc}(a)
        \\sin(\\theta+a)`, :math:`\\partial p_y^+/\\partial\\theta = v\\,dt\\,
        \\operatorname{sinc}(a)\\cos(\\theta+a)`; a joint's row is 1 on its own
        column unless the joint stops at a limit this step (then 0).
        """
        x, u, cols = self._jac_prep(x, u)
        v, w, heading, chord, free, _ = cols
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        J = np.zeros(shape + (N_STATES, N_STATES))
        J[..., PX, PX] = 1.0
        J[..., PY, PY] = 1.0
        J[..., THETA, THETA] = 1.0
        J[..., PX, THETA] = -chord * np.sin(heading)
        J[..., PY, THETA] = chord * np.cos(heading)
        for k, i in enumerate((TURRET, PAN, TILT)):
            J[..., i, i] = free[k]
        return J

    def Fu(self, x: Any, u: Any) -> np.ndarray:
        """Jacobian of :meth:`f` with respect to the input, shape (..., 6, 5).

        Parameters
        ----------
        x : array_like, shape (..., 6)
            State.
        u : array_like, shape (..., 5)
            Input, broadcast against ``x``.

        Returns
        -------
        numpy.ndarray, shape (..., 6, 5)

        Notes
        -----
        With :math:`a = \\omega dt/2` and :math:`s = \\operatorname{sinc}`,
        :math:`\\partial p_x^+/\\partial v = dt\\,s(a)\\cos(\\theta+a)` and
        :math:`\\partial p_x^+/\\partial\\omega = \\tfrac{dt}{2}\\left(v\\,dt\\,s'(a)
        \\cos(\\theta+a) - v\\,dt\\,s(a)\\sin(\\theta+a)\\right)` (likewise for
        :math:`p_y` with :math:`\\cos\\to\\sin`, :math:`-\\sin\\to\\cos`). An input
        beyond its rate limit, or driving a joint into its stop, has zero effect.
        """
        x, u, cols = self._jac_prep(x, u)
        v, w, heading, chord, free, unclipped = cols
        dt = self.params.dt
        a = 0.5 * dt * w
        s, ds = NumpyOps.sinc(a), NumpyOps.dsinc(a)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        J = np.zeros(shape + (N_STATES, N_INPUTS))
        c, sn = np.cos(heading), np.sin(heading)
        J[..., PX, V] = dt * s * c * unclipped[V]
        J[..., PY, V] = dt * s * sn * unclipped[V]
        J[..., PX, OMEGA] = 0.5 * dt * (v * dt * ds * c - chord * sn) * unclipped[OMEGA]
        J[..., PY, OMEGA] = 0.5 * dt * (v * dt * ds * sn + chord * c) * unclipped[OMEGA]
        J[..., THETA, OMEGA] = dt * unclipped[OMEGA]
        for k, (i, j) in enumerate(((TURRET, TURRET_RATE), (PAN, PAN_RATE), (TILT, TILT_RATE))):
            J[..., i, j] = dt * free[k] * unclipped[j]
        return J

    def _jac_prep(self, x: Any, u: Any) -> tuple[np.ndarray, np.ndarray, tuple]:
        x = check_array("x", x, last=(N_STATES,))
        u = check_array("u", u, last=(N_INPUTS,))
        check_batch({}, x=x, u=u)
        p = self.params
        lim = p.rate_limits
        uc = self._clipped_inputs(NumpyOps, _split(u, N_INPUTS, "u"))
        unclipped = [(np.abs(u[..., i]) < lim[i]).astype(float) for i in range(N_INPUTS)]
        v, w = uc[V], uc[OMEGA]
        a = 0.5 * p.dt * w
        chord = v * p.dt * NumpyOps.sinc(a)
        heading = x[..., THETA] + a
        jl = p.joint_limits
        free = []
        for k, (i, j) in enumerate(((TURRET, TURRET_RATE), (PAN, PAN_RATE), (TILT, TILT_RATE))):
            raw = x[..., i] + uc[j] * p.dt
            free.append(((raw > jl[k, 0]) & (raw < jl[k, 1])).astype(float))
        return x, u, (v, w, heading, chord, free, unclipped)

    def Hx(self, x: Any) -> np.ndarray:
        """Jacobian of :meth:`g` with respect to the state, shape (..., 3 m, 6).

        Parameters
        ----------
        x : array_like, shape (..., 6)
            State.

        Returns
        -------
        numpy.ndarray, shape (..., 3 m, 6)

        Notes
        -----
        With :math:`d = l - p` and :math:`r = \\|d\\|`:
        :math:`\\partial b/\\partial p = (-d_y, d_x)/r^2`, :math:`\\partial b/
        \\partial(\\theta, \\phi, \\psi) = 1`; :math:`\\partial r/\\partial p = -d/r`;
        :math:`\\partial e/\\partial p = -\\frac{h}{r^2 + h^2}\\,\\partial r/\\partial p`
        with :math:`h = h_l - h_c`, and :math:`\\partial e/\\partial\\tau = -1`.
        At a landmark's own position (:math:`r = 0`) the bearing and range
        have no derivative: such an ``x`` raises ``ValueError``.
        """
        x = check_array("x", x, last=(N_STATES,))
        m = self.n_landmarks
        d = self.landmarks - x[..., None, :2]  # (..., m, 2)
        dx, dy = d[..., 0], d[..., 1]
        r2 = dx * dx + dy * dy
        if (r2 == 0).any():
            at = tuple(int(i) for i in np.argwhere(r2 == 0)[0])
            raise ValueError(
                f"x must not put the robot at a landmark's position, where the bearing and "
                f"range have no derivative: landmark {at[-1]} at batch index {at[:-1]}"
            )
        r = np.sqrt(r2)
        hz = self.landmark_height - self.params.camera_height
        J = np.zeros(x.shape[:-1] + (3 * m, N_STATES))
        J[..., :m, PX] = -dy / r2
        J[..., :m, PY] = dx / r2
        J[..., :m, THETA] = 1.0
        J[..., :m, TURRET] = 1.0
        J[..., :m, PAN] = 1.0
        J[..., m : 2 * m, PX] = -dx / r
        J[..., m : 2 * m, PY] = -dy / r
        de_dr = -hz / (r2 + hz * hz)
        J[..., 2 * m :, PX] = de_dr * (-dx / r)
        J[..., 2 * m :, PY] = de_dr * (-dy / r)
        J[..., 2 * m :, TILT] = -1.0
        return J

    # ---------------------------------------------------------- exports
    def casadi_functions(
        self, symbolic: str = "SX", *, name: str = "robot", saturate: bool = True
    ) -> tuple[Any, Any]:
        """Build ``casadi.Function`` objects ``f(x, u) -> x_next`` and ``g(x) -> y``.

        Parameters
        ----------
        symbolic : {"SX", "MX"}
            CasADi symbol type used to trace the equations.
        name : str
            Prefix of the functions' names: they are called ``{name}_f`` and
            ``{name}_g``, so that the functions of several models generated into
            one C file (``casadi.CodeGenerator``) do not collide. A letter, then
            letters, digits and single underscores (a C identifier that CasADi
            accepts as a function name).
        saturate : bool
            Whether ``f`` applies the actuators' saturations, as :meth:`f` does
            (rates clipped to :attr:`RobotParams.rate_limits`, joints stopped at
            :attr:`RobotParams.joint_limits`). ``False`` gives the smooth model
            without either, for an optimiser that imposes the limits as
            constraints (the MPC).

        Returns
        -------
        tuple of casadi.Function
            ``(f, g)`` with inputs/outputs named ``x`` (shape (6, 1)), ``u``
            (shape (5, 1)), ``x_next`` (shape (6, 1)) and ``y`` (shape (3 m, 1)).
        """
        import casadi as ca

        if symbolic not in ("SX", "MX"):
            raise ValueError(f"symbolic must be 'SX' or 'MX', got {symbolic!r}")
        if not isinstance(name, str) or re.fullmatch(r"[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)*",
                                                     name) is None:
            raise ValueError(
                f"name must be a C identifier that CasADi accepts (a letter, then letters, digits"
                f" and single underscores, not ending with one), got {name!r}"
            )
        if not isinstance(saturate, (bool, np.bool_)):
            raise TypeError(f"saturate must be a bool, got {saturate!r}")
        sym = getattr(ca, symbolic)
        x = sym.sym("x", N_STATES)
        u = sym.sym("u", N_INPUTS)
        ops = ops_for(x)
        xs, us = _split(x, N_STATES, "x"), _split(u, N_INPUTS, "u")
        x_next = _join(self._next_components(ops, xs, us, saturate=bool(saturate)), x)
        f = ca.Function(f"{name}_f", [x, u], [x_next], ["x", "u"], ["x_next"])
        g = ca.Function(f"{name}_g", [x], [self.g(x)], ["x"], ["y"])
        return f, g

    def to_iosystem(self, name: str = "robot") -> Any:
        """Export the model as a discrete-time python-control ``NonlinearIOSystem``.

        Parameters
        ----------
        name : str
            System name.

        Returns
        -------
        control.NonlinearIOSystem
            Update ``f``, output ``g``, sampling time :attr:`dt`, with named
            states (:data:`STATE_NAMES`), inputs (:data:`INPUT_NAMES`) and outputs
            (:attr:`output_names`). Its ``params`` are the fields of
            the model's ``params`` but ``dt``, with their values.

        Notes
        -----
        ``params`` given to python-control (``input_output_response(sys, ...,
        params={"v_max": 0.2})``, ``interconnect(..., params=...)``) are
        honoured: the model evaluated is this one with those :class:`RobotParams`
        fields replaced. Anything else raises ``ValueError`` instead of being
        ignored: a changed ``dt`` (a discrete-time system's step is fixed:
        export a model built with that ``dt``) and a name that is not a field.
        python-control hands every system of an interconnection the
        parameters of all of them, so the library's other systems
        (:meth:`mentaltrack.controllers.GazeServo.to_iosystem`,
        :meth:`mentaltrack.trackers.LearnedTracker.to_iosystem`) take the same
        names, and a system of another library that declares parameters of its
        own cannot share an interconnection with these.
        """
        import control

        base = self.params
        models: dict[RobotParams, RobotModel] = {base: self}

        def model_for(params: dict) -> RobotModel:
            p = _robot_params_for(params, base, name)
            if p not in models:
                models[p] = RobotModel(p, self.landmarks, self.landmark_height)
            return models[p]

        def updfcn(t: float, x: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
            return model_for(params).f(np.asarray(x, float), np.asarray(u, float))

        def outfcn(t: float, x: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
            return model_for(params).g(np.asarray(x, float))

        return control.NonlinearIOSystem(
            updfcn,
            outfcn,
            inputs=list(INPUT_NAMES),
            outputs=list(self.output_names),
            states=list(STATE_NAMES),
            dt=self.params.dt,
            name=name,
            params=_iosystem_params(base),
        )

    def simulate(self, x0: Any, inputs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Simulate ``x[n+1] = f(x[n], u[n])`` from ``x0`` (NumPy).

        Parameters
        ----------
        x0 : array_like, shape (..., 6)
            Initial state.
        inputs : array_like, shape (N, ..., 5)
            Input sequence, time first.

        Returns
        -------
        states : numpy.ndarray, shape (N + 1, ..., 6)
            ``x[0] .. x[N]``.
        outputs : numpy.ndarray, shape (N + 1, ..., 3 m)
            ``g(x[0]) .. g(x[N])``.
        """
        x = check_array("x0", x0, last=(N_STATES,))
        us = check_array("inputs", inputs, last=(N_INPUTS,))
        if us.ndim < 2:
            raise ValueError(f"inputs must have shape (N, ..., 5), got shape {us.shape}")
        check_batch({"inputs": 2}, x0=x, inputs=us)
        states = [x]
        for u in us:
            x = self.f(x, u)
            states.append(x)
        xs = np.stack(states)
        return xs, self.g(xs)


def _iosystem_params(base: RobotParams) -> dict[str, Any]:
    """The parameters a python-control system of the library declares: ``base``'s fields but dt."""
    return {f.name: getattr(base, f.name) for f in fields(base) if f.name != "dt"}


def _robot_params_for(params: Any, base: RobotParams, system: str) -> RobotParams:
    """The robot a python-control call asks for: ``base`` with the ``params`` given replaced.

    Parameters
    ----------
    params : dict or None
        What python-control passes to a system's update and output functions.
    base : RobotParams
        The robot the system was built from.
    system : str
        The system's name, for the error message.

    Returns
    -------
    RobotParams
        ``base`` itself when nothing changes.

    Raises
    ------
    ValueError
        For a changed ``dt`` or a name that is not a field of :class:`RobotParams`.
    """
    if not params:
        return base
    declared = _iosystem_params(base)
    if params == declared:
        return base
    unknown = sorted(str(k) for k in params if k not in declared and k != "dt")
    if unknown:
        raise ValueError(
            f"params of system {system!r} must be RobotParams fields {sorted(declared)}, got"
            f" {unknown} (python-control hands every system of an interconnection the"
            " parameters of all of them: mentaltrack's systems take only these)"
        )
    if "dt" in params and params["dt"] != base.dt:
        raise ValueError(
            f"params['dt'] of system {system!r} cannot change the step {base.dt:g} s of a"
            f" discrete-time system, got {params['dt']!r}: export a model built with that dt"
        )
    changes = {k: v for k, v in params.items() if k in declared and v != declared[k]}
    return base.replace(**changes) if changes else base


def _split(a: Any, n: int, name: str) -> list[Any]:
    """Components of the last axis (NumPy/PyTorch) or rows of a CasADi column."""
    if type(a).__module__.startswith("casadi"):
        if a.shape != (n, 1):
            raise ValueError(f"{name} must be a CasADi column of length {n}, got shape {a.shape}")
        return [a[i] for i in range(n)]
    if a.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got shape {tuple(a.shape)}")
    return [a[..., i] for i in range(n)]


def _join(parts: list[Any], like: Any) -> Any:
    module = type(like).__module__
    if module.startswith("casadi"):
        import casadi

        return casadi.vertcat(*parts)
    if module.startswith("torch"):
        import torch

        if not parts:  # no landmarks: an empty last axis
            return like.new_zeros(tuple(like.shape[:-1]) + (0,))
        return torch.stack(torch.broadcast_tensors(*parts), dim=-1)
    if not parts:
        return np.zeros(np.shape(like)[:-1] + (0,))
    if len({np.shape(p) for p in parts}) == 1:  # the common case: nothing to broadcast
        return np.stack(parts, axis=-1)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)
