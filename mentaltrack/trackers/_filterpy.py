"""The filterpy filters of :class:`mentaltrack.trackers.EKFTracker` (imports filterpy).

Imported only when a tracker steps, so that ``import mentaltrack.trackers``
stays free of filterpy. Each function makes a *fresh* filter holding the
given mean and covariance, so no filter outlives the step that uses it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from mentaltrack.dynamics import base_frame

__all__ = ["DeadReckoningEKF", "extended", "unscented"]


class DeadReckoningEKF(ExtendedKalmanFilter):
    """filterpy's ExtendedKalmanFilter whose mean is predicted by the exact motion ``fx``.

    filterpy's ``predict`` computes ``x = F x + B u`` in :meth:`predict_x`,
    which its documentation says to override for a nonlinear motion; here it is
    :func:`mentaltrack.dynamics.base_frame.fx` (exact under zero-order hold),
    while ``P = F P F^T + Q`` takes ``F`` = :func:`~mentaltrack.dynamics.base_frame.Fx`.

    Parameters
    ----------
    dim_x : int
        State dimension ``2 m``.
    dim_z : int
        Measurement dimension of the coming update.
    dt : float
        Step length, s.
    """

    x: np.ndarray  # filterpy's state column, shape (dim_x, 1) (filterpy has no types)

    def __init__(self, dim_x: int, dim_z: int, dt: float) -> None:
        super().__init__(dim_x, dim_z)
        self.dt = dt

    def predict_x(self, u: Any = 0) -> None:
        """Move the mean through :func:`~mentaltrack.dynamics.base_frame.fx`.

        Parameters
        ----------
        u : numpy.ndarray, shape (2,)
            The efference copy ``(v, omega)``, m/s and rad/s.
        """
        self.x = base_frame.fx(self.x, self.dt, u)


def extended(mean: np.ndarray, covariance: np.ndarray, dim_z: int, dt: float) -> DeadReckoningEKF:
    """A fresh :class:`DeadReckoningEKF` holding ``mean`` (as filterpy's column) and ``covariance``.

    Parameters
    ----------
    mean : numpy.ndarray, shape (n,)
        State mean.
    covariance : numpy.ndarray, shape (n, n)
        State covariance.
    dim_z : int
        Measurement dimension.
    dt : float
        Step length, s.

    Returns
    -------
    DeadReckoningEKF
    """
    n = mean.shape[0]
    ekf = DeadReckoningEKF(n, dim_z, dt)
    ekf.x = mean.reshape(n, 1).copy()
    ekf.P = covariance.copy()
    return ekf


def unscented(
    mean: np.ndarray,
    covariance: np.ndarray,
    dim_z: int,
    dt: float,
    sigma_points: tuple[float, float, float],
) -> UnscentedKalmanFilter:
    """A fresh UnscentedKalmanFilter on :mod:`~mentaltrack.dynamics.base_frame`, Merwe sigma points.

    Its sigma points are those of ``mean`` and ``covariance`` (filterpy's
    ``compute_process_sigmas`` with no motion), so that an ``update`` may come
    before the first ``predict``.

    Parameters
    ----------
    mean : numpy.ndarray, shape (n,)
        State mean.
    covariance : numpy.ndarray, shape (n, n)
        State covariance.
    dim_z : int
        Measurement dimension.
    dt : float
        Step length, s.
    sigma_points : tuple of float
        ``(alpha, beta, kappa)`` of :class:`filterpy.kalman.MerweScaledSigmaPoints`.

    Returns
    -------
    filterpy.kalman.UnscentedKalmanFilter
    """
    n = mean.shape[0]
    alpha, beta, kappa = sigma_points
    ukf = UnscentedKalmanFilter(
        dim_x=n,
        dim_z=dim_z,
        dt=dt,
        fx=base_frame.fx,
        hx=base_frame.hx,
        points=MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa),
        z_mean_fn=base_frame.z_mean,
        residual_z=base_frame.residual_z,
    )
    ukf.x = mean.copy()
    ukf.P = covariance.copy()
    ukf.compute_process_sigmas(dt, fx=_unmoved)
    return ukf


def _unmoved(x: np.ndarray, dt: float) -> np.ndarray:
    """No motion: the sigma points of the state as it stands."""
    return x
