"""Dead reckoning with filterpy: the cups' positions in the robot's base frame, EKF or UKF.

The classical reference for what the efference copy buys. The state is the
positions of the ``m`` cups in the base frame (x forward, y to the left),
``x = (q_0x, q_0y, ..., q_{m-1}x, q_{m-1}y)``, shape (2 m,), and the model is
:mod:`mentaltrack.dynamics.base_frame` (``fx``, ``hx``, ``HJacobian`` in
filterpy's form). Each step, on a fresh filterpy filter holding the state:

1. **update**: the cups visible in the current frame correct the estimate with
   their bearings and ranges, at the head angles the tracker knows (the
   integral of its own joint commands): ``ExtendedKalmanFilter.update(z,
   HJacobian, hx, R, residual=residual_z)``, or ``UnscentedKalmanFilter.update``
   with the same ``hx``, a circular mean of the bearings and the same residual;
2. **predict**: with an efference copy ``u_m = (v, omega)`` every cup is moved
   through the exact relative motion of the base (``fx``); the actuation noise
   of :class:`mentaltrack.sensors.Odometry` enters as process noise
   ``Q = Fu Sigma_u Fu^T``. Without one (the robot is carried, stages 1-2) the
   filter has no idea that the robot moves: the mean stays put and only the
   covariance grows, so the gaze stays still relative to the body: egocentric
   search;
3. **gaze**: the head is turned to point at the predicted target, within the
   rate and angle limits, and the belief is the predicted bearing of every cup
   from the new gaze (``hx``).

The filter objects are made inside :meth:`EKFTracker.step` and dropped at its
end: the tracker is frozen parameters, the state goes in and comes out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities, RobotParams, base_frame, wrap_angle
from mentaltrack.dynamics._validation import (
    check_array,
    check_finite_scalar,
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
    frozen_array,
)
from mentaltrack.sensors import Camera, LabelledObservation, Odometry, check_observation
from mentaltrack.trackers.base import TrackerStep
from mentaltrack.trackers.servo import integrate_joints, max_gaze_rate

__all__ = ["EKFTracker", "EKFState", "FILTERS"]

#: The filterpy filters an :class:`EKFTracker` can run, by name.
FILTERS: tuple[str, ...] = ("ekf", "ukf")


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
        if not (np.abs(cov - cov.T) <= 1e-12 * np.abs(cov.T)).all():  # allclose(atol=0)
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
        """Check the state's invariants again, as they are now.

        The constructor checks them; this re-checks a state whose arrays might
        have been replaced since, and that they are read-only.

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
            ``wrap(gaze_in_body - atan2(q_y, q_x))``, positive to the right
            (the bearing half of :func:`mentaltrack.dynamics.base_frame.hx`).
        """
        return base_frame.hx(self.mean, self.gaze_in_body)[: self.mean.shape[0] // 2]

    def bearing_std(self) -> np.ndarray:
        """Standard deviation of each cup's bearing under the state's covariance, rad.

        Returns
        -------
        numpy.ndarray, shape (m,)
            :math:`\\sqrt{J_j P_{jj} J_j^T}` with :math:`J_j = (q_{jy}, -q_{jx})
            / \\|q_j\\|^2` the gradient of the bearing
            :math:`\\gamma_b - \\operatorname{atan2}(q_{jy}, q_{jx})` in the cup's
            position (the gaze is known), :math:`P_{jj}` the cup's 2 x 2 block:
            the filter's linearised uncertainty of where the cup is in view
            (``inf`` for a cup estimated at the camera).
        """
        q = self.positions
        r2 = (q * q).sum(axis=-1)
        m = q.shape[0]
        blocks = self.covariance.reshape(m, 2, m, 2)[np.arange(m), :, np.arange(m), :]
        with np.errstate(divide="ignore", invalid="ignore"):
            jac = np.stack([q[:, 1], -q[:, 0]], axis=-1) / r2[:, None]
            var = np.einsum("ji,jik,jk->j", jac, blocks, jac)
        return np.where(r2 > 0.0, np.sqrt(np.maximum(var, 0.0)), np.inf)


# --------------------------------------------------------------- the tracker
@dataclass(frozen=True)
class EKFTracker:
    """Dead-reckoning mental tracker: filterpy's EKF (or UKF) on the cups' base-frame positions.

    Parameters
    ----------
    abilities : Abilities
        The developmental stage (:func:`mentaltrack.dynamics.stage`): which
        joints serve the gaze (stage 1 the pan only).
    params : RobotParams
        The robot: step ``dt``, rate limits (an efference copy beyond them is
        refused) and joint limits.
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
        noise term) and the update keep a positive definite covariance
        positive definite; a small floor guards long runs without motion noise
        against round-off.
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
    filter : {"ekf", "ukf"}
        The filterpy filter: ``"ekf"`` :class:`filterpy.kalman.ExtendedKalmanFilter`
        (Joseph-form update), ``"ukf"`` :class:`filterpy.kalman.UnscentedKalmanFilter`
        with :class:`filterpy.kalman.MerweScaledSigmaPoints`.
    sigma_points : tuple of float
        ``(alpha, beta, kappa)`` of the Merwe scaled sigma points (``"ukf"``
        only): spread, prior knowledge of the distribution (2 for a Gaussian)
        and secondary scaling.
    name : str, optional
        Short name used in results (default: ``filter``).

    Notes
    -----
    **Prediction.** With an efference copy :math:`u_m = (v, \\omega)` the state
    (cups :math:`q_j`) moves exactly as :math:`q_j^+ = R(-\\omega dt)(q_j - d)`
    (:func:`mentaltrack.dynamics.base_frame.fx`), so :math:`F = I_m \\otimes
    R(-\\omega dt)` (:func:`~mentaltrack.dynamics.base_frame.Fx`) and

    .. math::

        P^+ = F P F^T + Q,\\qquad Q = F_u\\,\\Sigma_u F_u^T + \\epsilon I,

    with :math:`F_u = \\partial x^+ / \\partial u_m`
    (:func:`~mentaltrack.dynamics.base_frame.Fu`, at the posterior mean),
    :math:`\\Sigma_u` = :attr:`Odometry.covariance` and :math:`\\epsilon` =
    ``process_floor``. The motion is affine in the state, so the EKF's
    prediction is exact and the UKF's equals it up to round-off. Without an
    efference copy, :math:`x^+ = x` and :math:`P^+ = P + (\\sigma_p^2 +
    \\epsilon) I` (:math:`\\sigma_p` = ``passive_process_std``). The covariance
    is then symmetrised, :math:`(P^+ + P^{+T})/2`.

    **Measurement** of a visible cup :math:`j`, with the known gaze in body
    :math:`\\gamma_b` = turret + pan: bearing :math:`\\operatorname{wrap}
    (\\gamma_b - \\operatorname{atan2}(q_{jy}, q_{jx}))` (positive to the right)
    and range :math:`\\|q_j\\|` (:func:`~mentaltrack.dynamics.base_frame.hx`).
    Only the :math:`k` visible cups enter, ``R`` = diag(:math:`\\sigma_b^2 I_k,
    \\sigma_r^2 I_k`); the innovation's bearings are wrapped
    (:func:`~mentaltrack.dynamics.base_frame.residual_z`). The EKF's update is
    filterpy's Joseph form :math:`P = (I - KH) P (I - KH)^T + K R K^T`; the
    UKF's is :math:`P - K S K^T` with the bearings of its sigma points
    averaged on the circle (:func:`~mentaltrack.dynamics.base_frame.z_mean`).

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

    **Failures.** An update that cannot be made (a visible cup estimated at
    the camera, a singular innovation covariance, a covariance the sigma
    points cannot factor, a non-finite result) is skipped: the step predicts
    from the prior alone and returns ``ok=False``. Bad inputs raise before any
    work (see :meth:`step`).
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
    filter: str = "ekf"
    sigma_points: tuple[float, float, float] = (0.1, 2.0, 0.0)
    # None (the default): the filter's name, set by __post_init__
    name: str = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not isinstance(self.abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got {type(self.abilities).__name__}")
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        if not isinstance(self.odometry, Odometry):
            raise TypeError(f"odometry must be an Odometry, got {type(self.odometry).__name__}")

        def set_(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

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
        if self.filter not in FILTERS:
            raise ValueError(f"filter must be one of {FILTERS}, got {self.filter!r}")
        set_("sigma_points", _check_sigma_points(self.sigma_points, 2 * self.n_cups))
        if self.name is None:
            set_("name", self.filter)
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")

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
        obs = self._observation(observation)
        j = check_array("joints", joints, last=(2,), ndim=1)
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        r = np.where(obs.range > 0.0, obs.range, self.unseen_range)
        beta = (j[0] + j[1]) - obs.bearing
        cb, sb = np.cos(beta), np.sin(beta)
        mean = np.stack([r * cb, r * sb], axis=-1).reshape(-1)
        cov = np.zeros((2 * m, 2 * m))
        var_b, var_r = self.bearing_noise**2, self.range_noise**2
        for i in range(m):
            if obs.visible[i]:
                J = np.array([[r[i] * sb[i], cb[i]], [-r[i] * cb[i], sb[i]]])
                block = (J * np.array([var_b, var_r])) @ J.T
            else:
                block = self.unseen_std**2 * np.eye(2)
            cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = block
        return EKFState(mean, 0.5 * (cov + cov.T), j, t)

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
            Locomotion ``(v, omega)`` about to be executed, m/s and rad/s,
            within the rate limits of ``params``; ``None`` when moved passively
            (no prediction of motion).
        observation : LabelledObservation or None
            The current labelled frame, shape (m,), or ``None`` without vision.

        Returns
        -------
        TrackerStep
            ``state`` the predicted :class:`EKFState`; ``belief`` the predicted
            bearings, shape (m,), rad; ``ok`` False when the update could not
            be made and was skipped (see Notes of :class:`EKFTracker`);
            ``info`` holds ``"covariance"`` (shape (2 m, 2 m)),
            ``"bearing_std"`` (shape (m,), rad: :meth:`EKFState.bearing_std`
            of the new state) and ``"n_visible"``.

        Raises
        ------
        TypeError, ValueError
            A state of another tracker or number of cups; an efference copy
            that is not a finite pair or lies beyond the rate limits
            ``v_max``, ``omega_max`` (a command the robot cannot execute); an
            observation that is not a labelled frame of ``m`` cups with finite
            values and ranges > 0 where visible; a state so far out of range
            that its prediction is not finite.
        """
        if not isinstance(state, EKFState):
            raise TypeError(f"state must be an EKFState, got {type(state).__name__}")
        n = 2 * self.n_cups
        if state.mean.shape != (n,):
            raise ValueError(f"state must hold {self.n_cups} cups, got mean of shape "
                             f"{state.mean.shape}")
        u_m = None if efference_copy is None else self._efference_copy(efference_copy)
        seen: tuple[int, ...] = ()
        if observation is not None:
            obs = self._observation(observation)
            seen = tuple(np.flatnonzero(obs.visible).tolist())
        z = np.concatenate([obs.bearing[list(seen)], obs.range[list(seen)]]) if seen else None

        mean, cov, ok = self._update(state, z, seen)
        mean, cov = self._predict(mean, cov, u_m)
        cov = 0.5 * (cov + cov.T)
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise ValueError(
                f"state: its prediction is not finite (mean {state.mean.tolist()!r:.200}); "
                "the state or the efference copy is out of range"
            )

        # gaze at the predicted target, within the stage's rate limit
        t = state.target
        gb = state.gaze_in_body
        err = wrap_angle(math.atan2(mean[2 * t + 1], mean[2 * t]) - gb)
        u_max = max_gaze_rate(self.abilities, self.params)
        u_v = min(max(self.gain * err / self.params.dt, -u_max), u_max)
        rates = frozen_array(self.abilities.joint_rates(u_v))
        joints = integrate_joints(state.joints, rates, self.params)
        belief = frozen_array(base_frame.hx(mean, float(joints[0] + joints[1]))[: self.n_cups])
        new = EKFState(mean, cov, joints, t)
        return TrackerStep(
            state=new,
            gaze_rate=u_v,
            joint_rates=rates,
            belief=belief,
            ok=ok,
            info={"covariance": new.covariance, "bearing_std": new.bearing_std(),
                  "n_visible": len(seen)},
        )

    # ------------------------------------------------------------ the filter
    def _update(
        self, state: EKFState, z: np.ndarray | None, seen: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The posterior mean and covariance after the frame ``z`` of the cups ``seen``.

        Returns the prior and ``ok=False`` when the update cannot be made.
        """
        prior = (np.array(state.mean), np.array(state.covariance))
        if z is None:
            return (*prior, True)
        if (np.hypot(state.positions[seen, 0], state.positions[seen, 1]) == 0.0).any():
            return (*prior, False)  # a visible cup estimated at the camera: no bearing there
        from mentaltrack.trackers import _filterpy

        k = len(seen)
        R = np.diag(np.r_[np.full(k, self.bearing_noise**2), np.full(k, self.range_noise**2)])
        gb = state.gaze_in_body
        try:
            if self.filter == "ekf":
                f = _filterpy.extended(*prior, 2 * k, self.params.dt)
                f.update(z.reshape(-1, 1), base_frame.HJacobian, base_frame.hx, R=R,
                         args=(seen,), hx_args=(gb, seen), residual=base_frame.residual_z)
            else:
                f = _filterpy.unscented(*prior, 2 * k, self.params.dt, self.sigma_points)
                f.update(z, R=R, gaze_in_body=gb, visible=seen)
        except np.linalg.LinAlgError:  # a singular S, or a P the sigma points cannot factor
            return (*prior, False)
        mean, cov = np.ravel(f.x), f.P
        if mean.shape != (2 * self.n_cups,) or cov.shape != (mean.size, mean.size):
            raise RuntimeError(f"filterpy returned x {f.x.shape} and P {cov.shape}")
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            return (*prior, False)
        return mean, cov, True

    def _predict(
        self, mean: np.ndarray, cov: np.ndarray, u_m: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The prior for the next frame: through the motion with ``u_m``, or the mean kept."""
        n = mean.size
        floor = self.process_floor * np.eye(n)
        if u_m is None:
            return mean, cov + self.passive_process_std**2 * np.eye(n) + floor
        from mentaltrack.trackers import _filterpy

        dt = self.params.dt
        G = base_frame.Fu(mean, dt, u_m)
        Q = G @ self.odometry.covariance @ G.T + floor
        if self.filter == "ekf":
            f = _filterpy.extended(mean, cov, n, dt)
            f.F = base_frame.Fx(mean, dt, u_m)
            f.Q = Q
            f.predict(u=u_m)
        else:
            f = _filterpy.unscented(mean, cov, n, dt, self.sigma_points)
            f.Q = Q
            f.predict(efference_copy=u_m)
        return np.ravel(f.x), f.P

    # ---------------------------------------------------------- arguments
    def _efference_copy(self, efference_copy: Any) -> np.ndarray:
        """The efference copy as a finite (2,) array within the robot's rate limits."""
        u = check_array("efference_copy", efference_copy, last=(2,), ndim=1)
        p = self.params
        if abs(u[0]) > p.v_max or abs(u[1]) > p.omega_max:
            raise ValueError(
                f"efference_copy must lie within the rate limits |v| <= v_max = {p.v_max:g} m/s"
                f" and |omega| <= omega_max = {p.omega_max:g} rad/s of params (a command the"
                f" robot can execute), got {u.tolist()!r}"
            )
        return u

    def _observation(self, observation: Any) -> LabelledObservation:
        """A labelled frame of ``n_cups`` cups with ranges > 0 where visible."""
        obs = check_observation("observation", observation, self.n_cups)
        if (obs.range[obs.visible] <= 0.0).any():
            raise ValueError(
                f"observation.range must be > 0 for visible cups, got {obs.range.tolist()!r}"
            )
        return obs


def _check_sigma_points(value: Any, n: int) -> tuple[float, float, float]:
    """``(alpha, beta, kappa)`` for Merwe sigma points of an ``n``-dimensional state."""
    try:
        alpha, beta, kappa = value
    except (TypeError, ValueError):
        raise TypeError(
            f"sigma_points must be a triple (alpha, beta, kappa), got {value!r}"
        ) from None
    alpha = check_interval("sigma_points[0] (alpha)", alpha, 0.0, 1.0, closed=(False, True))
    beta = check_nonnegative("sigma_points[1] (beta)", beta)
    kappa = check_finite_scalar("sigma_points[2] (kappa)", kappa)
    if alpha**2 * (n + kappa) <= 0.0:
        raise ValueError(
            f"sigma_points must give alpha**2 (n + kappa) > 0 for the state dimension n = {n},"
            f" got {value!r}"
        )
    return (alpha, beta, kappa)
