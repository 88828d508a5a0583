"""The cups in the robot's base frame: the state-space model of dead reckoning, in filterpy's form.

A dead-reckoning filter estimates where the ``m`` cups are relative to the
robot's base, ``x = (q_0x, q_0y, ..., q_{m-1}x, q_{m-1}y)`` (x forward, y to the
left, m): the relative form of :class:`mentaltrack.dynamics.RobotModel`, whose
motion is :func:`mentaltrack.dynamics.point_in_next_frame` and whose sensation
is the bearing and range of each cup from the camera. The functions below have
the signatures filterpy's filters call, so that they plug in unchanged::

    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
    from mentaltrack.dynamics import base_frame

    ukf = UnscentedKalmanFilter(dim_x=6, dim_z=6, dt=0.1, fx=base_frame.fx,
                                hx=base_frame.hx, points=MerweScaledSigmaPoints(6, 0.1, 2.0, 0.0),
                                z_mean_fn=base_frame.z_mean, residual_z=base_frame.residual_z)
    ukf.predict(efference_copy=u_m)                    # fx(x, dt, efference_copy)
    ukf.update(z, gaze_in_body=gb, visible=(0, 2))     # hx(x, gaze_in_body, visible)

and for :class:`filterpy.kalman.ExtendedKalmanFilter`,
``ekf.update(z, base_frame.HJacobian, base_frame.hx, R, args=(visible,),
hx_args=(gb, visible), residual=base_frame.residual_z)`` with ``F =``
:func:`Fx` and the process noise through :func:`Fu`.

- ``fx(x, dt, efference_copy)``: the cups after one step of the base's motion;
- ``Fx(x, dt, efference_copy)``: its Jacobian in the state,
  :math:`I_m \\otimes R(-\\omega\\,dt)`;
- ``Fu(x, dt, efference_copy)``: its Jacobian in the efference copy ``(v, omega)``;
- ``hx(x, gaze_in_body, visible)``: bearings then ranges of the visible cups;
- ``HJacobian(x, visible)``: the Jacobian of ``hx``;
- ``residual_z(a, b)``: ``a - b`` with the bearings wrapped to ``[-pi, pi)``;
- ``z_mean(sigmas, Wm)``: the weighted mean of measurements, bearings on the circle.

Every function takes leading batch axes, ``x`` of shape ``(..., 2 m)``, and
also the column ``(2 m, 1)`` in which filterpy's ExtendedKalmanFilter holds its
state (the result then has the column layout too).
:func:`cups_in_base_frame` gives the true state from a robot state, which ties
this model to :class:`~mentaltrack.dynamics.RobotModel` (a test checks ``fx``
and ``hx`` against ``RobotModel.f`` and ``RobotModel.g``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_positive
from mentaltrack.dynamics.model import PX, PY, THETA, wrap_angle
from mentaltrack.dynamics.relative import point_in_next_frame, point_jacobians

__all__ = [
    "fx",
    "Fx",
    "Fu",
    "hx",
    "HJacobian",
    "residual_z",
    "z_mean",
    "cups_in_base_frame",
]


def _state(x: Any) -> tuple[np.ndarray, bool]:
    """``x`` as points of shape (..., m, 2), and whether it came as a filterpy column."""
    arr = check_array("x", x)
    column = arr.ndim == 2 and arr.shape[1] == 1
    flat = arr[:, 0] if column else arr
    if flat.ndim == 0 or flat.shape[-1] == 0 or flat.shape[-1] % 2:
        raise ValueError(
            f"x must have shape (..., 2 m) or (2 m, 1) with m >= 1 cups, got shape {arr.shape}"
        )
    return flat.reshape(flat.shape[:-1] + (-1, 2)), column


def _command(efference_copy: Any) -> np.ndarray:
    """The efference copy checked, shape (..., 2)."""
    return check_array("efference_copy", efference_copy, last=(2,))


def _visible(visible: Any, m: int) -> np.ndarray:
    """Indices of the visible cups from indices or a bool mask of shape (m,)."""
    if visible is None:
        return np.arange(m)
    v = np.asarray(visible)
    if v.dtype == np.bool_:
        if v.shape != (m,):
            raise ValueError(f"visible must be a bool mask of shape ({m},), got shape {v.shape}")
        return np.flatnonzero(v)
    if v.ndim != 1 or not (v.size == 0 or np.issubdtype(v.dtype, np.integer)):
        raise TypeError(f"visible must be cup indices or a bool mask, got {visible!r}")
    if v.size and (v.min() < 0 or v.max() >= m or len(set(v.tolist())) != v.size):
        raise ValueError(f"visible must hold distinct cup indices in [0, {m}), got {visible!r}")
    return v.astype(np.intp)


def fx(x: Any, dt: float, efference_copy: Any) -> np.ndarray:
    """The cups after one step of the base's motion (filterpy's ``fx(x, dt, **fx_args)``).

    Parameters
    ----------
    x : array_like, shape (..., 2 m) or (2 m, 1)
        Cup positions in the base frame, ``(q_0x, q_0y, q_1x, ...)``, m.
    dt : float
        Step length, s.
    efference_copy : array_like, shape (..., 2)
        Locomotion ``(v, omega)`` executed during the step, m/s and rad/s.

    Returns
    -------
    numpy.ndarray, shape of ``x``
        The cups in the next base frame, m.

    Notes
    -----
    :math:`q_j^+ = R(-\\omega\\,dt)(q_j - d)` for every cup, with the chord
    :math:`d` of :func:`mentaltrack.dynamics.base_displacement`
    (:func:`mentaltrack.dynamics.point_in_next_frame`): exact under zero-order
    hold, and affine in :math:`x` for a known command.
    """
    q, column = _state(x)
    moved = point_in_next_frame(q, _command(efference_copy), dt)  # broadcast over the cups
    out = moved.reshape(moved.shape[:-2] + (-1,))
    return out[:, None] if column else out


def Fx(x: Any, dt: float, efference_copy: Any) -> np.ndarray:
    """Jacobian of :func:`fx` in the state, shape (..., 2 m, 2 m).

    Parameters
    ----------
    x : array_like, shape (..., 2 m) or (2 m, 1)
        Cup positions in the base frame, m.
    dt : float
        Step length, s.
    efference_copy : array_like, shape (..., 2)
        Locomotion ``(v, omega)``, m/s and rad/s.

    Returns
    -------
    numpy.ndarray, shape (..., 2 m, 2 m)
        :math:`I_m \\otimes R(-\\omega\\,dt)`, :math:`R(-\\theta) = [[\\cos\\theta,
        \\sin\\theta], [-\\sin\\theta, \\cos\\theta]]`: the same rotation for every
        cup (the motion is rigid), independent of ``x`` (the ``Fq`` of
        :func:`mentaltrack.dynamics.point_jacobians`).
    """
    q, _ = _state(x)
    dt = check_positive("dt", dt)
    turn = _command(efference_copy)[..., 1] * dt
    c, s = np.cos(turn), np.sin(turn)
    m = q.shape[-2]
    F = np.zeros(np.broadcast_shapes(q.shape[:-2], turn.shape) + (2 * m, 2 * m))
    for j in range(m):
        a, b = 2 * j, 2 * j + 1
        F[..., a, a], F[..., a, b], F[..., b, a], F[..., b, b] = c, s, -s, c
    return F


def Fu(x: Any, dt: float, efference_copy: Any) -> np.ndarray:
    """Jacobian of :func:`fx` in the efference copy ``(v, omega)``, shape (..., 2 m, 2).

    Parameters
    ----------
    x : array_like, shape (..., 2 m) or (2 m, 1)
        Cup positions in the base frame, m.
    dt : float
        Step length, s.
    efference_copy : array_like, shape (..., 2)
        Locomotion ``(v, omega)``, m/s and rad/s.

    Returns
    -------
    numpy.ndarray, shape (..., 2 m, 2)
        Rows ``2 j, 2 j + 1`` are :math:`\\partial q_j^+/\\partial(v, \\omega)`
        (the ``Fm`` of :func:`mentaltrack.dynamics.point_jacobians`): how an
        error of the executed command moves each cup. With the command's noise
        covariance :math:`\\Sigma_u`, :math:`F_u \\Sigma_u F_u^T` is the
        process noise of a dead-reckoning filter.
    """
    q, _ = _state(x)
    _, Fm = point_jacobians(q, _command(efference_copy)[..., None, :], dt)  # one per cup
    return Fm.reshape(Fm.shape[:-3] + (-1, 2))


def hx(x: Any, gaze_in_body: Any, visible: Any = None) -> np.ndarray:
    """Bearings then ranges of the visible cups (filterpy's ``hx(x, **hx_args)``).

    Parameters
    ----------
    x : array_like, shape (..., 2 m) or (2 m, 1)
        Cup positions in the base frame, m.
    gaze_in_body : float or array_like, shape (...)
        Gaze direction relative to the base, turret + pan, rad.
    visible : sequence of int or bool array of shape (m,), optional
        The cups measured (default: all), in the order of the measurement.

    Returns
    -------
    numpy.ndarray, shape (..., 2 k), or (2 k, 1) for a column ``x``
        ``(b_0, ..., b_{k-1}, r_0, ..., r_{k-1})`` for the ``k`` visible cups:
        bearings from the optical axis in ``[-pi, pi)``, positive to the right,
        rad; ranges, m.

    Notes
    -----
    :math:`b_j = \\operatorname{wrap}(\\gamma_b - \\operatorname{atan2}(q_{jy},
    q_{jx}))` and :math:`r_j = \\|q_j\\|`: the bearing and range rows of
    :meth:`mentaltrack.dynamics.RobotModel.g` written in the base frame.
    """
    q, column = _state(x)
    gb = check_array("gaze_in_body", gaze_in_body)
    idx = _visible(visible, q.shape[-2])
    seen = q[..., idx, :]
    bearing = wrap_angle(gb[..., None] - np.arctan2(seen[..., 1], seen[..., 0]))
    out = np.concatenate([bearing, np.hypot(seen[..., 0], seen[..., 1])], axis=-1)
    return out[:, None] if column else out


def HJacobian(x: Any, visible: Any = None) -> np.ndarray:
    """Jacobian of :func:`hx` in the state, shape (..., 2 k, 2 m).

    Parameters
    ----------
    x : array_like, shape (..., 2 m) or (2 m, 1)
        Cup positions in the base frame, m.
    visible : sequence of int or bool array of shape (m,), optional
        The cups measured (default: all).

    Returns
    -------
    numpy.ndarray, shape (..., 2 k, 2 m)
        Row ``a`` (bearing of the ``a``-th visible cup ``j``) holds
        :math:`(q_{jy}, -q_{jx})/r_j^2` in the columns of cup ``j``, row
        ``k + a`` (its range) :math:`(q_{jx}, q_{jy})/r_j`; every other entry
        is 0. (filterpy's name; :meth:`RobotModel.Hx` is the same derivative in
        the world frame.)

    Raises
    ------
    ValueError
        When a visible cup is at the camera (range 0): its bearing has no
        derivative there.
    """
    q, _ = _state(x)
    m = q.shape[-2]
    idx = _visible(visible, m)
    k = idx.size
    seen = q[..., idx, :]
    qx, qy = seen[..., 0], seen[..., 1]
    r2 = qx * qx + qy * qy
    if (r2 == 0.0).any():
        raise ValueError(f"x puts a visible cup at the camera (range 0): {q.tolist()!r:.200}")
    r = np.sqrt(r2)
    H = np.zeros(q.shape[:-2] + (2 * k, 2 * m))
    rows = np.arange(k)
    H[..., rows, 2 * idx] = qy / r2
    H[..., rows, 2 * idx + 1] = -qx / r2
    H[..., k + rows, 2 * idx] = qx / r
    H[..., k + rows, 2 * idx + 1] = qy / r
    return H


def residual_z(a: Any, b: Any) -> np.ndarray:
    """``a - b`` for measurements of :func:`hx`, the bearing half wrapped to ``[-pi, pi)``.

    Parameters
    ----------
    a, b : array_like, shape (..., 2 k) or (2 k, 1)
        Two measurements ``(bearings, ranges)`` of the same ``k`` cups (the
        residual filterpy's filters call).

    Returns
    -------
    numpy.ndarray, shape of ``a``
        The difference; bearings wrapped, ranges plain.
    """
    a = check_array("a", a)
    b = check_array("b", b)
    if a.shape != b.shape:
        raise ValueError(f"a and b must have the same shape, got {a.shape} and {b.shape}")
    column = a.ndim == 2 and a.shape[1] == 1
    y = (a[:, 0] - b[:, 0]) if column else a - b
    if y.ndim == 0 or y.shape[-1] % 2:
        raise ValueError(f"a must have shape (..., 2 k) (bearings, ranges), got shape {a.shape}")
    k = y.shape[-1] // 2
    y[..., :k] = wrap_angle(y[..., :k])
    return y[:, None] if column else y


def z_mean(sigmas: Any, Wm: Any) -> np.ndarray:
    """Weighted mean of measurements of :func:`hx`, the bearings averaged on the circle.

    Parameters
    ----------
    sigmas : array_like, shape (N, 2 k)
        Measurements of the ``N`` sigma points (filterpy's ``z_mean_fn``).
    Wm : array_like, shape (N,)
        Their mean weights (sum 1; some may be negative).

    Returns
    -------
    numpy.ndarray, shape (2 k,)
        Bearings :math:`\\operatorname{atan2}(\\sum_i w_i \\sin b_i, \\sum_i w_i
        \\cos b_i)`, rad; ranges :math:`\\sum_i w_i r_i`, m.
    """
    s = check_array("sigmas", sigmas, ndim=2)
    w = check_array("Wm", Wm, last=(s.shape[0],), ndim=1)
    if s.shape[1] % 2:
        raise ValueError(f"sigmas must have shape (N, 2 k), got shape {s.shape}")
    k = s.shape[1] // 2
    b = s[:, :k]
    bearing = np.arctan2(w @ np.sin(b), w @ np.cos(b))
    return np.concatenate([bearing, w @ s[:, k:]])


def cups_in_base_frame(state: Any, cups: Any) -> np.ndarray:
    """The true filter state: world points seen from a robot state's base frame.

    Parameters
    ----------
    state : array_like, shape (..., 6)
        Robot state (:data:`mentaltrack.dynamics.STATE_NAMES`).
    cups : array_like, shape (m, 2)
        World positions of the cups, m.

    Returns
    -------
    numpy.ndarray, shape (..., 2 m)
        :math:`q_j = R(-\\theta)(c_j - p)` for every cup, flattened as ``x``.
    """
    s = check_array("state", state, last=(6,))
    c = check_array("cups", cups, last=(2,), ndim=2)
    d = c - s[..., None, [PX, PY]]
    th = s[..., THETA, None]
    cos, sin = np.cos(th), np.sin(th)
    q = np.stack([cos * d[..., 0] + sin * d[..., 1], cos * d[..., 1] - sin * d[..., 0]], axis=-1)
    return q.reshape(q.shape[:-2] + (-1,))
