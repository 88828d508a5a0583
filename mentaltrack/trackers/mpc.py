"""The MPC mental tracker: the analytic model as forward model, optimal control as inverse model.

:class:`MPCTracker` is the classical, optimal counterpart of the learned
Jordan--Rumelhart pair. Its belief is an estimate :math:`\\hat x` of the robot's
full state in the cups' frame (the cup layout is the model's landmarks):

1. **reset** -- the base pose is found by *resection* from the labelled first
   frame (:func:`resect_state`: the cups' measured bearings and ranges against
   their known layout), the head joints are the ``joints`` given
   (proprioception);
2. **step** -- the optimal gaze command comes from
   :class:`mentaltrack.controllers.GazeMPC` on :math:`\\hat x` (by default its
   own dense active-set QP solver, warm-started from the previous step's
   active set), with the efference copy as the locomotion over the horizon,
   and :math:`\\hat x` is propagated with the model's ``f`` using the
   efference copy when there is one and *zero locomotion* when there is none
   (stages 1-2: a robot carried by someone else cannot know it moved, so it
   keeps looking where the target was in its own frame -- the egocentric
   error);
3. **observation** (optional, when vision is on) -- before planning, the cups
   seen are matched again to the slots, this time on bearing *and* range as the
   current estimate predicts them (:func:`match_cups`): where two cups line up
   in view, bearings alone swap their identities, ranges do not. A cup is
   matched only within ``gate_bearing`` and ``gate_range`` of its prediction.
   With two or more cups matched, the base pose is re-resected from them; with
   one, only the heading is corrected so that its predicted bearing matches the
   observed one; with none, the estimate is kept. The joints are never
   corrected: the tracker integrates its own commands, which the plan keeps
   inside every limit, so it knows them exactly.

The belief returned each step is ``g`` of the propagated estimate: the cups'
bearings in view after the step's motion.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.controllers.mpc import GazeMPC, MPCWarmStart
from mentaltrack.dynamics import (
    PAN,
    PX,
    PY,
    THETA,
    TILT,
    TURRET,
    Abilities,
    RobotModel,
    wrap_angle,
)
from mentaltrack.dynamics._validation import check_array, check_int, check_positive, frozen_array
from mentaltrack.sensors import LabelledObservation, check_observation
from mentaltrack.trackers.base import TrackerStep

__all__ = ["MPCTracker", "MPCTrackerState", "resect_state", "match_cups"]








def resect_state(model: RobotModel, observation: LabelledObservation, joints: Any) -> np.ndarray:
    """The robot's state from one labelled frame of cups whose layout is known.

    Parameters
    ----------
    model : RobotModel
        The robot; its landmarks are the cups' world positions, m.
    observation : LabelledObservation
        A labelled frame, shape (m,): bearings (rad, positive to the right),
        ranges (m) and elevations (rad) of the cups in slot order.
    joints : array_like, shape (2,)
        Turret and pan angles, rad.

    Returns
    -------
    numpy.ndarray, shape (6,)
        ``(px, py, theta, turret, pan, tilt)``: the base pose that best explains
        the frame, the given joints, and the tilt that explains the elevations
        of the cups seen with a range.

    Raises
    ------
    ValueError
        When no cup is visible with a range > 0, or only one is and no other
        slot carries a bearing to fix the heading with (``m = 1``).

    Notes
    -----
    A cup seen at bearing :math:`b_j` and range :math:`r_j` lies at
    :math:`q_j = r_j(\\cos b_j, -\\sin b_j)` in the camera's frame (x along the
    optical axis, y to the left), and at :math:`l_j = p + R(\\gamma)\\,q_j` in
    the world, :math:`\\gamma = \\theta + \\phi + \\psi` being the gaze direction.

    *Two or more cups seen with a range*: the least-squares rigid fit (2-D
    Procrustes) is, with centred points :math:`q'_j = q_j - \\bar q`,
    :math:`l'_j = l_j - \\bar l`,

    .. math::

        \\gamma = \\operatorname{atan2}\\Big(\\sum_j q'_j \\times l'_j,
        \\sum_j q'_j \\cdot l'_j\\Big), \\quad p = \\bar l - R(\\gamma)\\,\\bar q.

    *One cup* :math:`j`: :math:`p(\\gamma) = l_j - R(\\gamma)\\,q_j`, and
    :math:`\\gamma` minimises the squared (wrapped) errors of the bearings the
    other slots carry (:func:`mentaltrack.sensors.label_initial` carries the
    experimenter's bearing of a cup it did not see): a scan of 3600 headings,
    then Gauss--Newton steps.

    Then :math:`\\theta = \\gamma - \\phi - \\psi`; the tilt is the mean of
    :math:`\\operatorname{atan2}(h_l - h_c, r_j) - e_j` over the cups with a range.
    Both are exact for noise-free frames.
    """
    if not isinstance(model, RobotModel):
        raise TypeError(f"model must be a RobotModel, got {type(model).__name__}")
    m = model.n_landmarks
    obs = check_observation("observation", observation, m)
    j = check_array("joints", joints, last=(2,), ndim=1)
    use = obs.visible & (obs.range > 0.0)
    n_use = int(use.sum())
    if n_use == 0 or (n_use == 1 and m < 2):
        raise ValueError(
            "observation must show at least 1 cup with a range > 0 (and a bearing of another)"
            f" to locate the robot, got {n_use} (visible={obs.visible.tolist()},"
            f" range={obs.range.tolist()})"
        )
    x = np.zeros(6)
    if n_use >= 2:
        x[[PX, PY]], gaze = _procrustes(model.landmarks[use], obs.bearing[use], obs.range[use])
    else:
        k = int(np.flatnonzero(use)[0])
        others = np.arange(m) != k
        x[[PX, PY]], gaze = _resect_one(
            model.landmarks, k, float(obs.bearing[k]), float(obs.range[k]), others,
            obs.bearing[others],
        )
    x[THETA] = wrap_angle(gaze - j[0] - j[1])
    x[TURRET], x[PAN] = j
    hz = model.landmark_height - model.params.camera_height
    x[TILT] = float(np.mean(np.arctan2(hz, obs.range[use]) - obs.elevation[use]))
    return x


def _resect_one(
    landmarks: np.ndarray, k: int, b_k: float, r_k: float, others: np.ndarray,
    b_others: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Camera position and gaze from one ranged cup and the bearings of the others."""
    qx, qy = r_k * math.cos(b_k), -r_k * math.sin(b_k)
    lk, lo = landmarks[k], landmarks[others]

    def position(gam: np.ndarray) -> np.ndarray:
        c, s = np.cos(gam), np.sin(gam)
        return lk - np.stack([c * qx - s * qy, s * qx + c * qy], axis=-1)

    def residual(gam: np.ndarray) -> np.ndarray:
        d = lo - position(gam)[:, None, :]
        return wrap_angle(wrap_angle(gam[:, None] - np.arctan2(d[..., 1], d[..., 0])) - b_others)

    grid = np.linspace(-math.pi, math.pi, 3600, endpoint=False)
    g = float(grid[np.argmin(np.sum(residual(grid) ** 2, axis=1))])
    h = 1e-7
    for _ in range(20):
        r = residual(np.array([g]))[0]
        J = (residual(np.array([g + h]))[0] - residual(np.array([g - h]))[0]) / (2.0 * h)
        jj = float(J @ J)
        if jj == 0.0:
            break
        step = float(J @ r) / jj
        g -= step
        if abs(step) < 1e-13:
            break
    return position(np.array([g]))[0], wrap_angle(g)


def match_cups(
    bearing: Any,
    range_: Any,
    predicted_bearing: Any,
    predicted_range: Any,
    gate_bearing: float,
    gate_range: float,
) -> np.ndarray:
    """Assign detections to cup slots on predicted bearing and range, with gates.

    Parameters
    ----------
    bearing : array_like, shape (k,)
        Bearings of the detections, rad.
    range_ : array_like, shape (k,)
        Ranges of the detections, m.
    predicted_bearing : array_like, shape (m,)
        Predicted bearing of every slot, rad.
    predicted_range : array_like, shape (m,)
        Predicted range of every slot, m.
    gate_bearing : float
        Largest bearing error of a match, rad (> 0).
    gate_range : float
        Largest range error of a match, m (> 0).

    Returns
    -------
    numpy.ndarray of int, shape (k,)
        The slot of each detection, or -1 for a detection left unmatched.

    Notes
    -----
    Among the one-to-one partial assignments whose every pair is within both
    gates, the one with the most pairs wins, ties broken by the least
    :math:`\\sum (\\Delta b / g_b)^2 + (\\Delta r / g_r)^2` (all assignments are
    enumerated; ``k, m <= 3`` in the three-cups task).
    """
    b = check_array("bearing", bearing, ndim=1)
    k = b.shape[0]
    r = check_array("range_", range_, last=(k,), ndim=1)
    pb = check_array("predicted_bearing", predicted_bearing, ndim=1)
    m = pb.shape[0]
    pr = check_array("predicted_range", predicted_range, last=(m,), ndim=1)
    gb = check_positive("gate_bearing", gate_bearing)
    gr = check_positive("gate_range", gate_range)
    db = wrap_angle(b[:, None] - pb[None, :])
    dr = r[:, None] - pr[None, :]
    cost = (db / gb) ** 2 + (dr / gr) ** 2
    ok = (np.abs(db) < gb) & (np.abs(dr) < gr)
    best, best_score = np.full(k, -1), (0, 0.0)
    for choice in itertools.product(range(-1, m), repeat=k):
        slots = [c for c in choice if c >= 0]
        if len(set(slots)) != len(slots):
            continue
        if any(c >= 0 and not ok[i, c] for i, c in enumerate(choice)):
            continue
        score = (len(slots), -sum(cost[i, c] for i, c in enumerate(choice) if c >= 0))
        if score > best_score:
            best, best_score = np.array(choice), score
    return best


def _procrustes(
    landmarks: np.ndarray, bearing: np.ndarray, rng: np.ndarray
) -> tuple[np.ndarray, float]:
    """Camera position and gaze direction from >= 2 cups (see :func:`resect_state`)."""
    q = np.stack([rng * np.cos(bearing), -rng * np.sin(bearing)], axis=-1)
    qc, lc = q.mean(axis=0), landmarks.mean(axis=0)
    dq, dl = q - qc, landmarks - lc
    s_cos = float(np.sum(dq * dl))
    s_sin = float(np.sum(dq[:, 0] * dl[:, 1] - dq[:, 1] * dl[:, 0]))
    gaze = math.atan2(s_sin, s_cos)
    c, s = math.cos(gaze), math.sin(gaze)
    p = lc - np.array([c * qc[0] - s * qc[1], s * qc[0] + c * qc[1]])
    return p, gaze


@dataclass(frozen=True, eq=False)
class MPCTrackerState:
    """Memory of an :class:`MPCTracker` between steps (immutable).

    Parameters
    ----------
    x_hat : array_like, shape (6,)
        Estimated robot state in the cups' frame (see
        :data:`mentaltrack.dynamics.STATE_NAMES`).
    target : int
        Slot of the target cup.
    warm : MPCWarmStart or None
        Warm start for the controller's next solve (the previous plan, shifted).
    """

    x_hat: Any
    target: int
    warm: MPCWarmStart | None = None

    def __post_init__(self) -> None:
        x_hat = check_array("x_hat", self.x_hat, last=(6,), ndim=1)
        object.__setattr__(self, "x_hat", frozen_array(x_hat))
        object.__setattr__(self, "target", check_int("target", self.target, minimum=0))
        if self.warm is not None and not isinstance(self.warm, MPCWarmStart):
            raise TypeError(f"warm must be an MPCWarmStart or None, got {type(self.warm).__name__}")


@dataclass(frozen=True, eq=False)
class MPCTracker:
    """Mental tracker whose forward model is ``f``/``g`` and whose inverse model is an MPC.

    Parameters
    ----------
    controller : GazeMPC
        The optimal gaze controller; its ``model`` is the tracker's internal
        model (robot parameters and cup layout).
    abilities : Abilities
        The developmental stage (:func:`mentaltrack.dynamics.stage`): whether the
        turret serves the gaze. Whether an efference copy exists is decided by
        the caller passing one or ``None``.
    use_observations : bool
        Whether observations passed to :meth:`step` correct the estimate (see
        the module docstring); ``False`` tracks on the model alone.
    gate_bearing : float
        Largest difference between a cup's observed and predicted bearing at
        which the cup corrects the estimate, rad (> 0).
    gate_range : float
        Largest difference between a cup's observed and predicted range at
        which the cup corrects the estimate, m (> 0).
    name : str
        Short name used in results.

    Notes
    -----
    With estimate :math:`\\hat x`, efference copy :math:`u_m` (0 when absent)
    and the controller's first command :math:`(\\dot\\phi, \\dot\\psi)`,

    .. math::

        \\hat x^+ = f\\big(\\hat x, (u_m, \\dot\\phi, \\dot\\psi, 0)\\big), \\qquad
        y^+ = b(\\hat x^+),

    where :math:`b` is the bearing block of ``g``; the gaze command is
    :math:`u_v = \\dot\\phi + \\dot\\psi`.
    """

    controller: GazeMPC
    abilities: Abilities
    use_observations: bool = True
    gate_bearing: float = math.radians(5.0)
    gate_range: float = 0.15
    name: str = "mpc"

    def __post_init__(self) -> None:
        if not isinstance(self.controller, GazeMPC):
            raise TypeError(f"controller must be a GazeMPC, got {type(self.controller).__name__}")
        if not isinstance(self.abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got {type(self.abilities).__name__}")
        if not isinstance(self.use_observations, (bool, np.bool_)):
            raise TypeError(f"use_observations must be a bool, got {self.use_observations!r}")
        for name in ("gate_bearing", "gate_range"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {self.name!r}")

    @property
    def model(self) -> RobotModel:
        """The internal model (the controller's)."""
        return self.controller.model

    def reset(self, observation: LabelledObservation, joints: Any, target: int) -> MPCTrackerState:
        """Locate the robot from the labelled first frame.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), cups labelled; at least one cup must
            be visible with a range (see :func:`resect_state`).
        joints : array_like, shape (2,)
            Turret and pan angles at the start, rad.
        target : int
            Slot of the target cup.

        Returns
        -------
        MPCTrackerState
            ``x_hat`` from :func:`resect_state`, no warm start.
        """
        m = self.model.n_landmarks
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        x = resect_state(self.model, observation, joints)
        self.controller.build(t)
        return MPCTrackerState(x, t, None)

    def step(
        self,
        state: MPCTrackerState,
        efference_copy: np.ndarray | None,
        observation: LabelledObservation | None,
    ) -> TrackerStep:
        """Plan the gaze on the estimate, then carry the estimate one step.

        Parameters
        ----------
        state : MPCTrackerState
            From :meth:`reset` or the previous step.
        efference_copy : numpy.ndarray of shape (2,), or None
            Locomotion ``(v, omega)`` about to be executed, m/s and rad/s;
            ``None`` when moved passively (then zero locomotion is assumed).
        observation : LabelledObservation or None
            The current labelled frame, shape (m,), or ``None`` without vision.

        Returns
        -------
        TrackerStep
            ``joint_rates`` the controller's first command (turret, pan),
            ``gaze_rate`` their sum, ``belief`` the bearings of ``g`` of the
            propagated estimate, shape (m,); ``ok`` is ``False`` when the solver
            failed and the controller's fallback was used. ``info`` holds
            ``"status"`` (str, one of
            :data:`mentaltrack.controllers.MPC_STATUSES`), ``"solver_status"``
            (str, the solver's own words), ``"iterations"`` (int), ``"cost"`` (float),
            ``"predicted_bearing"`` (shape (H,), rad), ``"x_hat"`` (shape (6,)),
            ``"n_visible"`` (cups seen, int) and ``"n_used"`` (cups that passed
            the gates and corrected the estimate, int).
        """
        if not isinstance(state, MPCTrackerState):
            raise TypeError(f"state must be an MPCTrackerState, got {type(state).__name__}")
        model = self.model
        m = model.n_landmarks
        if state.target >= m:
            raise ValueError(f"state.target must be < the number of cups {m}, got {state.target}")
        u_m = (
            np.zeros(2)
            if efference_copy is None
            else check_array("efference_copy", efference_copy, last=(2,), ndim=1)
        )
        x = state.x_hat
        n_visible = n_used = 0
        if observation is not None:
            obs = check_observation("observation", observation, m)
            n_visible = int(obs.visible.sum())
            if self.use_observations:
                x, n_used = self._correct(x, obs)
        sol = self.controller.command(
            x,
            state.target,
            u_m,
            body_rotation=bool(self.abilities.body_rotation),
            warm=state.warm,
        )
        u = np.concatenate([u_m, sol.joint_rates, [0.0]])
        x_next = model.f(x, u)
        belief = frozen_array(model.bearing(x_next))
        new_state = MPCTrackerState(x_next, state.target, sol.warm)
        return TrackerStep(
            state=new_state,
            gaze_rate=sol.gaze_rate,
            joint_rates=sol.joint_rates,
            belief=belief,
            ok=sol.ok,
            info={
                "status": sol.status,
                "solver_status": sol.solver_status,
                "iterations": sol.iterations,
                "cost": sol.cost,
                "predicted_bearing": sol.predicted_bearing,
                "x_hat": new_state.x_hat,
                "n_visible": n_visible,
                "n_used": n_used,
            },
        )

    def _correct(self, x: np.ndarray, obs: LabelledObservation) -> tuple[np.ndarray, int]:
        """The estimate corrected by a frame (see the module docstring)."""
        model = self.model
        m = model.n_landmarks
        y = model.g(x)
        seen = obs.visible & (obs.range > 0.0)
        slots = match_cups(
            obs.bearing[seen], obs.range[seen], y[:m], y[m : 2 * m],
            self.gate_bearing, self.gate_range,
        )
        keep = slots >= 0
        slots, det_b, det_r = slots[keep], obs.bearing[seen][keep], obs.range[seen][keep]
        out = np.array(x, dtype=float)
        if slots.size >= 2:
            out[[PX, PY]], gaze = _procrustes(model.landmarks[slots], det_b, det_r)
            out[THETA] = x[THETA] + wrap_angle(gaze - x[TURRET] - x[PAN] - x[THETA])
        elif slots.size == 1:
            out[THETA] = x[THETA] + wrap_angle(float(det_b[0]) - float(y[slots[0]]))
        return out, int(slots.size)
