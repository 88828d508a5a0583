"""Motion of fixed world points in the moving base frame (what dead reckoning propagates).

A world-fixed point (a cup) has coordinates ``q = (q_x, q_y)`` in the robot's base
frame (x forward, y to the left). When the base executes a locomotion command
``u_m = (v, omega)`` for one zero-order-hold step of length ``dt``, the base
frame moves by the chord ``d = v dt sinc(a) (cos a, sin a)`` and turns by
``omega dt`` (``a = omega dt / 2``), so the point's new coordinates are

.. math::

    q^+ = R(-\\omega\\,dt)\\,(q - d).

This is the exact relative form of :meth:`mentaltrack.dynamics.RobotModel.f`;
a test checks the two against each other. Written once against
:mod:`mentaltrack.dynamics.backends`, it evaluates in NumPy, CasADi and PyTorch.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_positive
from mentaltrack.dynamics.backends import NumpyOps, ops_for

__all__ = ["base_displacement", "point_in_next_frame", "point_jacobians"]


def base_displacement(v: Any, omega: Any, dt: float) -> tuple[Any, Any, Any]:
    """Displacement of the base over one step, in the frame it started from.

    Parameters
    ----------
    v, omega : array or CasADi/PyTorch scalar, shape (...)
        Forward speed (m/s) and turning rate (rad/s), already within limits.
    dt : float
        Step length, s.

    Returns
    -------
    dx, dy, dtheta : same type as ``v``, shape (...)
        Chord of the arc (m) and heading change (rad).
    """
    ops = ops_for(v)
    dt = check_positive("dt", dt)
    if isinstance(ops, NumpyOps):
        v = check_array("v", v)
        omega = check_array("omega", omega)
    a = 0.5 * dt * omega
    chord = v * dt * ops.sinc(a)
    return chord * ops.cos(a), chord * ops.sin(a), omega * dt


def point_in_next_frame(q: Any, u_m: Any, dt: float) -> Any:
    """Coordinates of world-fixed points in the base frame after one step.

    Parameters
    ----------
    q : numpy.ndarray, shape (..., k, 2)
        Points in the current base frame, m.
    u_m : numpy.ndarray, shape (..., 2)
        Locomotion command ``(v, omega)`` executed during the step (m/s, rad/s).
    dt : float
        Step length, s.

    Returns
    -------
    numpy.ndarray, shape (..., k, 2)
        The same points in the next base frame.

    Notes
    -----
    :math:`q^+ = R(-\\omega dt)(q - d)` with the chord :math:`d` of
    :func:`base_displacement`.
    """
    dt = check_positive("dt", dt)
    q = check_array("q", q, last=(2,))
    if q.ndim < 2:
        raise ValueError(f"q must have shape (..., k, 2), got shape {q.shape}")
    u_m = check_array("u_m", u_m, last=(2,))
    dx, dy, dth = base_displacement(u_m[..., 0], u_m[..., 1], dt)
    c, s = np.cos(dth)[..., None], np.sin(dth)[..., None]
    rx = q[..., 0] - dx[..., None]
    ry = q[..., 1] - dy[..., None]
    return np.stack([c * rx + s * ry, -s * rx + c * ry], axis=-1)


def point_jacobians(q: Any, u_m: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of :func:`point_in_next_frame` for one point.

    Parameters
    ----------
    q : numpy.ndarray, shape (..., 2)
        One point in the current base frame, m.
    u_m : numpy.ndarray, shape (..., 2)
        Locomotion command ``(v, omega)``.
    dt : float
        Step length, s.

    Returns
    -------
    Fq : numpy.ndarray, shape (..., 2, 2)
        :math:`\\partial q^+/\\partial q = R(-\\omega dt)`.
    Fm : numpy.ndarray, shape (..., 2, 2)
        :math:`\\partial q^+/\\partial(v, \\omega)`.
    """
    dt = check_positive("dt", dt)
    q = check_array("q", q, last=(2,))
    u_m = check_array("u_m", u_m, last=(2,))
    v, w = u_m[..., 0], u_m[..., 1]
    a = 0.5 * dt * w
    s, ds = NumpyOps.sinc(a), NumpyOps.dsinc(a)
    dth = w * dt
    c, sn = np.cos(dth), np.sin(dth)
    shape = np.broadcast_shapes(q.shape[:-1], u_m.shape[:-1])
    Fq = np.zeros(shape + (2, 2))
    Fq[..., 0, 0], Fq[..., 0, 1] = c, sn
    Fq[..., 1, 0], Fq[..., 1, 1] = -sn, c
    # chord d = v dt s(a) (cos a, sin a)
    dd_dv = np.stack([dt * s * np.cos(a), dt * s * np.sin(a)], axis=-1)
    chord_w = 0.5 * dt * v * dt * ds  # d(chord length)/d omega
    length = v * dt * s
    dd_dw = np.stack(
        [chord_w * np.cos(a) - length * np.sin(a) * 0.5 * dt,
         chord_w * np.sin(a) + length * np.cos(a) * 0.5 * dt],
        axis=-1,
    )
    rx = q[..., 0] - length * np.cos(a)
    ry = q[..., 1] - length * np.sin(a)
    Fm = np.zeros(shape + (2, 2))
    # q+ = R(-dth) (q - d):  d/dv = -R dd_dv ; d/dw = -R dd_dw + dR/dw (q - d)
    Fm[..., 0, 0] = -(c * dd_dv[..., 0] + sn * dd_dv[..., 1])
    Fm[..., 1, 0] = -(-sn * dd_dv[..., 0] + c * dd_dv[..., 1])
    Fm[..., 0, 1] = -(c * dd_dw[..., 0] + sn * dd_dw[..., 1]) + dt * (-sn * rx + c * ry)
    Fm[..., 1, 1] = -(-sn * dd_dw[..., 0] + c * dd_dw[..., 1]) + dt * (-c * rx - sn * ry)
    return Fq, Fm
