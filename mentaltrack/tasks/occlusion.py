"""Long occlusions: how each tracker's memory degrades as blindness grows (DESIGN section 8).

The paper's test trip is blind for one loop round the cups. "For more complex
environments, the target will be outside the field-of-view for indefinite
periods" (its future work): this module makes the blind stretches long, for
any :class:`~mentaltrack.trackers.MentalTracker`, on the trip's own closed
loop (:func:`~mentaltrack.tasks.protocol.mental_tracking_trip`):

:func:`blind_loops`
    The test trip driven several times round the circle without vision
    (stage 3: the robot moves itself, so an efference copy exists). At every
    location passed the robot chooses the cup nearest the centre of its real
    view; the choices of loop ``k`` are those after ``(k - 1)`` to ``k``
    loops of blindness. Beside them, the belief error of the target's bearing
    at every step (deg), and for the EKF its predicted 95% band of that
    bearing (1.96 standard deviations from its covariance,
    :meth:`EKFState.bearing_std <mentaltrack.trackers.EKFState.bearing_std>`):
    what dead reckoning with this odometry can know at best.
:func:`random_path` and :func:`random_path_trip`
    A seeded random smooth path round the cups at varying distance and
    speed, with blind segments of random length between short stretches of
    vision (the tracker re-acquires the cups by association); the choice at
    the end of each blind segment and the belief error over time.

:func:`run_occlusion` is the sweep over trackers and runs (trained as for
``reproduce``, their models shared with it in the same output folder), and
:func:`occlusion` the command ``mentaltrack occlusion``: ``occlusion.json``,
``occlusion.csv`` and ``occlusion.png`` written as one commit of the folder's
:class:`~mentaltrack.tasks.store.Store`; finished trips are kept as
checksummed records, so an interrupted call resumes.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import RobotParams, base_displacement, wrap_angle
from mentaltrack.dynamics._validation import check_int, check_nonnegative, check_positive
from mentaltrack.sensors import Camera, Odometry
from mentaltrack.tasks.config import ExperimentConfig, run_seed
from mentaltrack.tasks.protocol import mental_tracking_trip
from mentaltrack.tasks.registry import TrackerSpec
from mentaltrack.tasks.scene import Scene
from mentaltrack.tasks.scoring import Rate, rate_interval
from mentaltrack.tasks.store import Store
from mentaltrack.trackers.base import MentalTracker

__all__ = [
    "DEFAULT_LOOPS",
    "OCCLUSION_TRACKERS",
    "BAND_Z",
    "BlindTrip",
    "RandomPath",
    "blind_loops",
    "random_path",
    "random_path_trip",
    "OcclusionRecord",
    "OcclusionSummary",
    "OcclusionResult",
    "occlusion_key",
    "run_occlusion",
    "write_occlusion",
    "figure_occlusion",
    "occlusion",
]

#: Loop counts reported by default.
DEFAULT_LOOPS: tuple[int, ...] = (1, 2, 3, 5)
#: Trackers of ``mentaltrack occlusion`` by default: the learned tracker and its memories,
#: the classical references and the null tracker.
OCCLUSION_TRACKERS: tuple[str, ...] = ("learned", "learned-rollout", "elman", "elman-full",
                                       "ekf", "mpc", "still")
#: Half-width of a two-sided 95% band of a normal variable, in standard deviations.
BAND_Z = 1.959963984540054
#: The stage of the occlusion tasks: self-locomotion (an efference copy exists).
_STAGE = 3
_RECORD_KIND = "mentaltrack.occlusion-record"
_RECORD_VERSION = 1


# ================================================================== the tasks
@dataclass(frozen=True)
class BlindTrip:
    """What one tracker did on one long blind trip.

    Attributes
    ----------
    choice_steps : numpy.ndarray of int, shape (K,)
        Steps at which a cup was chosen (each location passed, or the end of
        each blind segment).
    chosen : numpy.ndarray of int, shape (K,)
        The cup chosen there: nearest the centre of the real view.
    target_error : numpy.ndarray, shape (N + 1,)
        Belief error of the target's bearing at every step,
        ``wrap(belief - true bearing)``, rad (row 0: the first frame).
    band : numpy.ndarray or None, shape (N,)
        For a tracker that reports ``info["bearing_std"]`` (the EKF), the
        half-width of its predicted 95% band of the target's bearing after
        each step, :data:`BAND_Z` standard deviations, rad; else None.
    blind : numpy.ndarray of bool, shape (N,)
        Whether the camera was off after each step.
    failed_steps : int
        Steps at which the tracker fell back to a safe command.
    """

    choice_steps: np.ndarray
    chosen: np.ndarray
    target_error: np.ndarray
    band: np.ndarray | None
    blind: np.ndarray
    failed_steps: int


def _blind_trip(tracker: MentalTracker, scene: Scene, rng: np.random.Generator, *,
                params: RobotParams | None, camera: Camera | None, odometry: Odometry | None,
                steps_per_location: int, **trip: Any) -> BlindTrip:
    """One trip of :func:`mental_tracking_trip`, with the belief error and the EKF band."""
    out = mental_tracking_trip(tracker, scene, rng, params=params, camera=camera,
                               odometry=odometry, steps_per_location=steps_per_location, **trip)
    model = scene.robot_model(params)
    t = scene.target
    true = model.bearing(out.states)[:, t]
    error = wrap_angle(np.asarray(out.beliefs, dtype=float)[:, t] - true)
    stds = [i.get("bearing_std") if isinstance(i, dict) else None for i in out.info]
    band = None
    if stds and all(s is not None for s in stds):
        band = BAND_Z * np.array([float(np.asarray(s)[t]) for s in stds])
    vision = trip.get("vision", False)
    n = len(out.gaze_rates)
    blind = ~np.broadcast_to(np.asarray(vision, dtype=bool), (n,)).copy()
    return BlindTrip(out.location_steps, out.chosen, error, band, blind, int((~out.ok).sum()))


def blind_loops(
    tracker: MentalTracker,
    scene: Scene,
    rng: np.random.Generator,
    *,
    loops: int = 5,
    params: RobotParams | None = None,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
    steps_per_location: int = 15,
) -> BlindTrip:
    """The test trip driven ``loops`` times round the circle without vision.

    Parameters
    ----------
    tracker : MentalTracker
        Any tracker; its abilities decide whether an efference copy reaches
        it (the occlusion tasks are meant for stage 3).
    scene : Scene
        Cups and test locations.
    rng : numpy.random.Generator
        Camera and actuation noise (with the generator of a test trip, the
        first loop is that trip, choice for choice).
    loops : int
        Times round the circle (>= 1).
    params : RobotParams, optional
        Robot parameters (default ``RobotParams()``).
    camera : Camera, optional
        The camera of the first frame (default: the scene's).
    odometry : Odometry, optional
        Actuation noise (default ``Odometry()``).
    steps_per_location : int
        Control steps between consecutive locations.

    Returns
    -------
    BlindTrip
        ``choice_steps`` every ``steps_per_location`` steps: ``loops *
        n_locations`` choices, loop after loop; ``target_error`` over the
        ``loops * n_locations * steps_per_location`` steps.
    """
    n = check_int("loops", loops, minimum=1)
    return _blind_trip(tracker, scene, rng, params=params, camera=camera, odometry=odometry,
                       steps_per_location=steps_per_location, loops=n)


@dataclass(frozen=True)
class RandomPath:
    """A random smooth path round the cups with blind segments (see :func:`random_path`).

    Attributes
    ----------
    locomotion : numpy.ndarray, shape (N, 2)
        The locomotion commands ``(v, omega)`` of each step from location 0,
        m/s and rad/s.
    vision : numpy.ndarray of bool, shape (N,)
        Whether the frame after each step is seen.
    segments : numpy.ndarray of int, shape (K, 2)
        Each blind segment as ``[first step, end)``: the camera is off after
        steps ``first .. end - 1`` and the cup is chosen at step ``end``
        (before the camera comes back).
    """

    locomotion: np.ndarray
    vision: np.ndarray
    segments: np.ndarray

    @property
    def choice_steps(self) -> np.ndarray:
        """The steps at the end of each blind segment, shape (K,)."""
        return self.segments[:, 1].copy()


def _check_range(name: str, value: Any, low: float = 0.0) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (low, high) of numbers, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or not low < a <= b:
        raise ValueError(f"{name} must be (low, high) with {low:g} < low <= high, got {value!r}")
    return a, b


def random_path(
    scene: Scene,
    rng: np.random.Generator,
    *,
    params: RobotParams | None = None,
    segments: int = 4,
    blind_seconds: tuple[float, float] = (20.0, 60.0),
    seen_seconds: tuple[float, float] = (2.0, 6.0),
    radius_range: tuple[float, float] = (1.1, 1.9),
    speed_range: tuple[float, float] = (0.1, 0.4),
    tau: float = 5.0,
) -> RandomPath:
    """A seeded random smooth path round the cups, blind segments between glimpses.

    Parameters
    ----------
    scene : Scene
        The cups; the path starts at location 0 (:meth:`Scene.start_state`).
    rng : numpy.random.Generator
        Source of the path.
    params : RobotParams, optional
        The robot (``dt``, ``v_max``, ``omega_max``); default ``RobotParams()``.
    segments : int
        Blind segments (>= 1). The first starts at once (the first frame is
        seen at the reset); each later one follows a stretch of vision.
    blind_seconds : tuple of float
        ``(low, high)``: each blind segment lasts a uniform draw, s.
    seen_seconds : tuple of float
        ``(low, high)``: each stretch of vision between them, s.
    radius_range : tuple of float
        ``(low, high)``: distance from the cups' centre the path wanders in,
        m; ``low`` must clear the cups.
    speed_range : tuple of float
        ``(low, high)``: forward speed, m/s, within ``v_max``.
    tau : float
        Time constant of the smooth random speed and target distance
        (Ornstein--Uhlenbeck processes held in their ranges), s (> 0).

    Returns
    -------
    RandomPath

    Notes
    -----
    The base drives counter-clockwise round the cups' centre ``c``. The
    target distance :math:`r^*(t)` and the speed :math:`v(t)` are smooth
    random processes in their ranges; the heading is steered towards the
    tangent of the circle through the robot, turned inwards by 60 deg per m
    of :math:`r - r^*` (at most 60 deg): :math:`\\omega = v / r +
    \\operatorname{wrap}(\\theta^* - \\theta) / 1\\,s`, within 90% of the
    limits. The path is simulated with the base's exact zero-order hold
    (:func:`~mentaltrack.dynamics.base_displacement`); the trip adds the
    actuation noise.
    """
    from mentaltrack.dynamics import PX, PY, THETA

    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    p = RobotParams() if params is None else params
    if not isinstance(p, RobotParams):
        raise TypeError(f"params must be a RobotParams or None, got {type(params).__name__}")
    k = check_int("segments", segments, minimum=1)
    blind = _check_range("blind_seconds", blind_seconds)
    seen = _check_range("seen_seconds", seen_seconds)
    r_lo, r_hi = _check_range("radius_range", radius_range)
    v_lo, v_hi = _check_range("speed_range", speed_range)
    tau = check_positive("tau", tau)
    centre = scene.cups.mean(axis=0)
    clear = float(np.max(np.hypot(*(scene.cups - centre).T))) + scene.cup_radius
    if r_lo <= clear:
        raise ValueError(f"radius_range must keep clear of the cups (low > {clear:.3g} m), got "
                         f"{radius_range!r}")
    if v_hi > 0.9 * p.v_max:
        raise ValueError(f"speed_range must stay within 90% of v_max = {p.v_max:g} m/s, got "
                         f"{speed_range!r}")
    dt = p.dt
    to_steps = lambda s: max(1, int(round(s / dt)))  # noqa: E731
    lengths = []
    for i in range(k):
        if i:
            lengths.append(("seen", to_steps(rng.uniform(*seen))))
        lengths.append(("blind", to_steps(rng.uniform(*blind))))
    n = sum(length for _, length in lengths)
    vision = np.zeros(n, dtype=bool)
    segs, at = [], 0
    for kind, length in lengths:
        if kind == "seen":
            vision[at : at + length] = True
        else:
            segs.append((at, at + length))
        at += length
    # smooth random speed and target distance (OU processes, reflected into their ranges)
    a = math.exp(-dt / tau)
    kick = math.sqrt(1.0 - a * a)
    z = rng.standard_normal((n, 2))
    mid = np.array([(v_lo + v_hi) / 2, (r_lo + r_hi) / 2])
    half = np.array([(v_hi - v_lo) / 2, (r_hi - r_lo) / 2])
    u = np.empty((n, 2))
    u_prev = rng.uniform(-1.0, 1.0, 2)
    for i in range(n):
        u_prev = a * u_prev + kick * z[i]
        u_prev = np.where(u_prev > 1.0, 2.0 - u_prev, np.where(u_prev < -1.0, -2.0 - u_prev,
                                                                 u_prev))
        u[i] = u_prev
    speed, r_star = (mid + half * np.clip(u, -1.0, 1.0)).T
    x0 = scene.start_state()
    px, py, th = float(x0[PX]), float(x0[PY]), float(x0[THETA])
    w_max = 0.9 * p.omega_max
    loco = np.empty((n, 2))
    for i in range(n):
        rx, ry = px - centre[0], py - centre[1]
        r = math.hypot(rx, ry)
        want = math.atan2(ry, rx) + math.pi / 2 + min(max(r - r_star[i], -1.0), 1.0) * (
            math.pi / 3)
        v = float(speed[i])
        w = min(max(v / r + wrap_angle(want - th) / 1.0, -w_max), w_max)
        loco[i] = (v, w)
        dx, dy, dth = (float(q) for q in base_displacement(v, w, dt))
        c, s = math.cos(th), math.sin(th)
        px, py, th = px + c * dx - s * dy, py + s * dx + c * dy, th + dth
    return RandomPath(loco, vision, np.asarray(segs, dtype=np.int64).reshape(-1, 2))


def random_path_trip(
    tracker: MentalTracker,
    scene: Scene,
    path: RandomPath,
    rng: np.random.Generator,
    *,
    params: RobotParams | None = None,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
    range_gate: float | None = 0.25,
) -> BlindTrip:
    """A tracker along a random path: a choice at the end of each blind segment.

    Parameters
    ----------
    tracker : MentalTracker
        Any tracker.
    scene : Scene
        The cups.
    path : RandomPath
        From :func:`random_path` (for the same robot ``params``).
    rng : numpy.random.Generator
        Camera and actuation noise.
    params : RobotParams, optional
        Robot parameters (default ``RobotParams()``).
    camera : Camera, optional
        The camera (default: the scene's).
    odometry : Odometry, optional
        Actuation noise (default ``Odometry()``).
    range_gate : float or None
        The association's range gate while the cups are seen (see
        :func:`~mentaltrack.tasks.protocol.mental_tracking_trip`).

    Returns
    -------
    BlindTrip
        ``choice_steps`` the ends of the blind segments.
    """
    if not isinstance(path, RandomPath):
        raise TypeError(f"path must be a RandomPath, got {type(path).__name__}")
    return _blind_trip(tracker, scene, rng, params=params, camera=camera, odometry=odometry,
                       steps_per_location=1, locomotion=path.locomotion, vision=path.vision,
                       choice_steps=path.choice_steps, range_gate=range_gate)


# ================================================================== the sweep
@dataclass(frozen=True)
class OcclusionRecord:
    """One tracker's blind trip of several loops in one run (what the folder keeps).

    Attributes
    ----------
    tracker : str
        Tracker name.
    run : int
        Run index.
    loops : int
        Loops driven.
    chosen : numpy.ndarray of int, shape (loops * n_locations,)
        Cup chosen at each location passed, loop after loop.
    target_error : numpy.ndarray, shape (N + 1,)
        Belief error of the target's bearing at every step, rad.
    band : numpy.ndarray or None, shape (N,)
        The tracker's predicted 95% band of the target's bearing (the EKF),
        rad, or None.
    failed_steps : int
        Steps with a fallback command.
    seen_chosen : numpy.ndarray of int, shape (n_locations,)
        The cups chosen on one loop *with* vision during the move (visual
        tracking, the same noise stream): what the tracker's gaze control
        achieves when its belief is corrected by the camera at every step --
        the most a memory could give it.
    training : dict or None
        Training facts of a learning tracker's model (as in a run record).
    """

    tracker: str
    run: int
    loops: int
    chosen: np.ndarray
    target_error: np.ndarray
    band: np.ndarray | None
    failed_steps: int
    seen_chosen: np.ndarray
    training: dict | None = None

    def to_dict(self) -> dict:
        """JSON-ready content (arrays as lists).

        Returns
        -------
        dict
        """
        return {"tracker": self.tracker, "run": self.run, "loops": self.loops,
                "chosen": self.chosen.tolist(), "target_error": self.target_error.tolist(),
                "band": None if self.band is None else self.band.tolist(),
                "failed_steps": self.failed_steps, "seen_chosen": self.seen_chosen.tolist(),
                "training": self.training}

    @classmethod
    def from_dict(cls, data: Any, *, n_choices: int, n_steps: int, n_cups: int
                  ) -> OcclusionRecord:
        """Rebuild a record, checking every field against the trip it must be.

        Parameters
        ----------
        data : dict
            As :meth:`to_dict` wrote it.
        n_choices : int
            Choices the trip makes (``loops * n_locations``).
        n_steps : int
            Steps of the trip ``N``.
        n_cups : int
            Number of cups.

        Returns
        -------
        OcclusionRecord

        Raises
        ------
        ValueError
            When a field is missing, of the wrong type or shape, or out of range.
        """
        want = {"tracker", "run", "loops", "chosen", "target_error", "band", "failed_steps",
                "seen_chosen", "training"}
        if not isinstance(data, dict) or set(data) != want:
            raise ValueError(f"record must have the fields {sorted(want)}")
        for k in ("run", "loops", "failed_steps"):
            if isinstance(data[k], bool) or not isinstance(data[k], int) or data[k] < 0:
                raise ValueError(f"record's {k} must be an integer >= 0, got {data[k]!r:.40}")
        if not isinstance(data["tracker"], str) or not data["tracker"]:
            raise ValueError("record's tracker must be a name")
        chosen = np.asarray(data["chosen"])
        if chosen.shape != (n_choices,) or chosen.dtype.kind not in "iu" or (
                chosen.size and (chosen.min() < 0 or chosen.max() >= n_cups)):
            raise ValueError(f"record's chosen must be {n_choices} cup indices")
        seen = np.asarray(data["seen_chosen"])
        n_loc = n_choices // max(1, data["loops"])
        if seen.shape != (n_loc,) or seen.dtype.kind not in "iu" or (
                seen.size and (seen.min() < 0 or seen.max() >= n_cups)):
            raise ValueError(f"record's seen_chosen must be {n_loc} cup indices")
        err = np.asarray(data["target_error"])
        if err.shape != (n_steps + 1,) or err.dtype.kind not in "if" or not np.isfinite(
                err).all():
            raise ValueError(f"record's target_error must be {n_steps + 1} finite numbers")
        band = data["band"]
        if band is not None:
            band = np.asarray(band)
            if band.shape != (n_steps,) or band.dtype.kind not in "if" or (band < 0).any():
                raise ValueError(f"record's band must be null or {n_steps} numbers >= 0")
            band = band.astype(float)
        if data["training"] is not None and not isinstance(data["training"], dict):
            raise ValueError("record's training must be an object or null")
        return cls(data["tracker"], data["run"], data["loops"], chosen.astype(np.int64),
                   err.astype(float), band, data["failed_steps"], seen.astype(np.int64),
                   data["training"])


@dataclass(frozen=True)
class OcclusionSummary:
    """One tracker's long-occlusion figures, per loop count.

    Attributes
    ----------
    loops : tuple of int
        The loop counts.
    correct : tuple of Rate
        Rate of choosing the target at the locations of loop ``k`` (over all
        locations and runs, 95% intervals of
        :func:`~mentaltrack.tasks.scoring.rate_interval`).
    correct_unoccluded : tuple of Rate
        The same at the locations where no cup hides another.
    belief_error_median, belief_error_p90 : tuple of float
        Median and 90th percentile of the absolute belief error of the
        target's bearing at the locations of loop ``k`` over the runs, deg.
    seen_correct, seen_correct_unoccluded : Rate
        The same rates on one loop with vision during the move.
    memory : dict or None
        For a tracker with a trained memory, the median over runs of its
        stage-3 training's loss: ``{"kind", "initial_rms_deg",
        "final_rms_deg"}`` (root mean square bearing error of the windows
        trained on, deg; ``initial`` before rollout training, None for Elman).
    n_runs : int
        Runs.
    """

    loops: tuple[int, ...]
    correct: tuple[Rate, ...]
    correct_unoccluded: tuple[Rate, ...]
    belief_error_median: tuple[float, ...]
    belief_error_p90: tuple[float, ...]
    seen_correct: Rate
    seen_correct_unoccluded: Rate
    memory: dict | None
    n_runs: int

    def to_dict(self) -> dict:
        """The tracker's entry of ``occlusion.json``.

        Returns
        -------
        dict
            ``correct`` and ``correct_unoccluded`` (``{"mean", "lo", "hi"}``,
            lists over the loop counts), ``belief_error_deg`` (``{"median",
            "p90"}``), ``with_vision`` (``{"correct", "correct_unoccluded"}``,
            each ``{"mean", "lo", "hi"}``), ``memory`` and ``runs``.
        """
        def rates(rs: tuple[Rate, ...]) -> dict:
            return {"mean": [r.mean for r in rs], "lo": [r.low for r in rs],
                    "hi": [r.high for r in rs]}

        def rate(r: Rate) -> dict:
            return {"mean": r.mean, "lo": r.low, "hi": r.high}

        return {"correct": rates(self.correct),
                "correct_unoccluded": rates(self.correct_unoccluded),
                "belief_error_deg": {"median": list(self.belief_error_median),
                                     "p90": list(self.belief_error_p90)},
                "with_vision": {"correct": rate(self.seen_correct),
                                "correct_unoccluded": rate(self.seen_correct_unoccluded)},
                "memory": self.memory,
                "runs": self.n_runs}


@dataclass(frozen=True)
class OcclusionResult:
    """The outcome of :func:`run_occlusion`.

    Attributes
    ----------
    config : ExperimentConfig
        The experiment (its trackers, runs, seed, scene, training).
    loops : tuple of int
        The loop counts reported; the trips drive ``max(loops)`` loops.
    records : tuple of OcclusionRecord
        One per (tracker, run), trackers in ``config.trackers`` order, then
        ``ekf`` when it gives the band only.
    summaries : dict of str to OcclusionSummary
        Per tracker of ``config.trackers``.
    ekf_band : tuple of float
        The EKF's predicted 95% band of the target's bearing, median over the
        runs and the locations of each loop count, deg.
    computed : tuple of (str, int)
        The (tracker, run) trips computed by this call (the others were
        read from the folder).
    seconds : float
        Wall time of the call, s.
    """

    config: ExperimentConfig
    loops: tuple[int, ...]
    records: tuple[OcclusionRecord, ...]
    summaries: dict
    ekf_band: tuple[float, ...]
    computed: tuple[tuple[str, int], ...]
    seconds: float

    def record(self, tracker: str, run: int) -> OcclusionRecord:
        """The record of one (tracker, run).

        Parameters
        ----------
        tracker : str
            Tracker name.
        run : int
            Run index.

        Returns
        -------
        OcclusionRecord
        """
        for rec in self.records:
            if rec.tracker == tracker and rec.run == run:
                return rec
        raise KeyError(f"no occlusion record of tracker {tracker!r}, run {run}")

    @property
    def steps_per_loop(self) -> int:
        """Control steps of one loop round the circle."""
        return self.config.scene.n_locations * self.config.steps_per_location

    def to_dict(self) -> dict:
        """The content of ``occlusion.json``.

        Returns
        -------
        dict
            ``loops``, ``blind_seconds`` (the blind time at the end of each
            loop count, s), ``trackers`` (:meth:`OcclusionSummary.to_dict` per
            tracker), ``ekf_band_deg``, ``config`` (the configuration and the
            occlusion key) and ``seconds``.
        """
        dt = self.config.robot.dt
        return {
            "loops": list(self.loops),
            "blind_seconds": [k * self.steps_per_loop * dt for k in self.loops],
            "trackers": {n: s.to_dict() for n, s in self.summaries.items()},
            "ekf_band_deg": list(self.ekf_band),
            "config": {**self.config.to_dict(), "occlusion_loops": max(self.loops),
                       "occlusion_key": occlusion_key(self.config, max(self.loops))},
            "seconds": self.seconds,
        }

    def to_csv(self) -> str:
        """The content of ``occlusion.csv``: one row per (tracker, run, location passed).

        Returns
        -------
        str
            Columns ``tracker, run, vision, loop, location, step,
            blind_seconds, chosen, correct, occluded, target_error_deg,
            ekf_band_deg`` (the same run's EKF band at that step, empty
            without one): the blind trip's rows (``vision`` 0), then the loop
            with vision (``vision`` 1; no belief error or band).
        """
        cfg = self.config
        scene, n_loc, spl = cfg.scene, cfg.scene.n_locations, cfg.steps_per_location
        occ = scene.occluded()
        bands = {rec.run: rec.band for rec in self.records if rec.tracker == "ekf"}
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["tracker", "run", "vision", "loop", "location", "step", "blind_seconds",
                    "chosen", "correct", "occluded", "target_error_deg", "ekf_band_deg"])
        for rec in self.records:
            if rec.tracker not in self.summaries:
                continue
            band = bands.get(rec.run)
            for i, c in enumerate(rec.chosen.tolist()):
                step = i * spl
                b = "" if band is None else f"{math.degrees(band[max(step, 1) - 1]):.4f}"
                w.writerow([rec.tracker, rec.run, 0, i // n_loc + 1, i % n_loc, step,
                            f"{step * cfg.robot.dt:.1f}", scene.labels[c],
                            int(c == scene.target), int(occ[i % n_loc]),
                            f"{math.degrees(rec.target_error[step]):.4f}", b])
            for i, c in enumerate(rec.seen_chosen.tolist()):
                w.writerow([rec.tracker, rec.run, 1, 1, i, i * spl, "", scene.labels[c],
                            int(c == scene.target), int(occ[i]), "", ""])
        return buf.getvalue()


def occlusion_key(config: ExperimentConfig, loops: int) -> str:
    """Stable 16-hex-digit name of the records of a configuration's blind trips.

    Parameters
    ----------
    config : ExperimentConfig
        The experiment.
    loops : int
        Loops of each trip.

    Returns
    -------
    str
        SHA-256 (truncated) of ``config.key()``, the loops and the record format.
    """
    text = json.dumps({"config": config.key(), "loops": int(loops), "task": "blind-loops",
                       "format": _RECORD_VERSION}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _check_loops(loops: Any) -> tuple[int, ...]:
    if isinstance(loops, (str, bytes)) or not isinstance(loops, Sequence):
        raise TypeError(f"loops must be a sequence of loop counts, got {loops!r}")
    got = tuple(check_int("loops", k, minimum=1) for k in loops)
    if not got or len(set(got)) != len(got):
        raise ValueError(f"loops must be distinct loop counts >= 1, got {loops!r}")
    return tuple(sorted(got))


def _occlusion_trip(config: ExperimentConfig, spec: TrackerSpec, run: int, model: Any,
                    training: dict | None, loops: int) -> OcclusionRecord:
    """One (tracker, run): the blind trip of ``loops`` loops, with the test's own noise."""
    from mentaltrack.tasks.experiment import build_tracker

    tracker, camera, odometry = build_tracker(config, spec, _STAGE, run, model)
    seed = run_seed(config, spec.name, _STAGE, run)
    trip = blind_loops(tracker, config.scene, np.random.default_rng(seed), loops=loops,
                       params=config.robot, camera=camera, odometry=odometry,
                       steps_per_location=config.steps_per_location)
    seen = mental_tracking_trip(tracker, config.scene, np.random.default_rng(seed),
                                params=config.robot, camera=camera, odometry=odometry,
                                steps_per_location=config.steps_per_location, vision=True)
    return OcclusionRecord(spec.name, run, loops, trip.chosen.astype(np.int64),
                           trip.target_error, trip.band, trip.failed_steps,
                           seen.chosen.astype(np.int64), training)


def _train_and_trip(config: ExperimentConfig, spec: TrackerSpec, runs: tuple[int, ...],
                    cached: Mapping, loops: int, caller: int | None = None) -> dict:
    from mentaltrack.tasks.experiment import _exit_with_parent, _train_chain

    _exit_with_parent(caller)
    want = tuple((_STAGE, r) for r in runs)
    models, new = _train_chain(config, spec, want, cached)
    recs = [_occlusion_trip(config, spec, r, *models[(_STAGE, r)], loops) for r in runs]
    return {"tracker": spec.name, "records": recs, "trained": new}


def _trip_one(config: ExperimentConfig, spec: TrackerSpec, run: int, loops: int,
              caller: int | None = None) -> dict:
    from mentaltrack.tasks.experiment import _exit_with_parent

    _exit_with_parent(caller)
    return {"tracker": spec.name, "records": [_occlusion_trip(config, spec, run, None, None,
                                                              loops)], "trained": {}}


def _summaries(config: ExperimentConfig, loops: tuple[int, ...], done: Mapping,
               names: Sequence[str]) -> tuple[dict, tuple[float, ...]]:
    scene = config.scene
    n_loc, spl = scene.n_locations, config.steps_per_location
    keep = ~scene.occluded()
    out = {}
    for name in names:
        recs = [done[(name, r)] for r in range(config.runs)]
        hit = np.stack([rec.chosen == scene.target for rec in recs])  # (runs, L * n_loc)
        err = np.stack([np.abs(rec.target_error[:: spl][: hit.shape[1]]) for rec in recs])
        correct, unocc, med, p90 = [], [], [], []
        for k in loops:
            cols = slice((k - 1) * n_loc, k * n_loc)
            correct.append(rate_interval(hit[:, cols]))
            unocc.append(rate_interval(hit[:, cols][:, keep]))
            e = np.degrees(err[:, cols])
            med.append(float(np.median(e)))
            p90.append(float(np.percentile(e, 90)))
        seen = np.stack([rec.seen_chosen == scene.target for rec in recs])
        out[name] = OcclusionSummary(loops, tuple(correct), tuple(unocc), tuple(med),
                                     tuple(p90), rate_interval(seen),
                                     rate_interval(seen[:, keep]), _memory_facts(recs),
                                     config.runs)
    band = []
    ekf = [done[("ekf", r)] for r in range(config.runs)]
    steps = np.arange(max(loops) * n_loc) * spl
    b = np.stack([np.degrees(rec.band[np.maximum(steps, 1) - 1]) for rec in ekf])
    for k in loops:
        band.append(float(np.median(b[:, (k - 1) * n_loc : k * n_loc])))
    return out, tuple(band)


def _memory_facts(recs: Sequence[OcclusionRecord]) -> dict | None:
    """Median over runs of the stage-3 memory training's losses, as rms deg, or None."""
    found = [((r.training or {}).get("stage") or {}).get("memory") for r in recs]
    facts = [f for f in found if isinstance(f, dict)]
    if not facts or len(facts) != len(found):
        return None

    def rms(key: str) -> float | None:
        vals = [f.get(key) for f in facts]
        if any(v is None for v in vals):
            return None
        return float(np.median(np.degrees(np.sqrt(np.asarray(vals, dtype=float)))))

    return {"kind": facts[0].get("kind"), "initial_rms_deg": rms("initial_loss"),
            "final_rms_deg": rms("final_loss")}


def _check(config: Any, loops: Any, out: Any, specs: Any, n_jobs: Any, backend: Any,
           progress: Any) -> tuple[ExperimentConfig, tuple[int, ...], dict]:
    """Every check of :func:`run_occlusion`, before any work."""
    from mentaltrack.tasks.experiment import _check_arguments

    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config must be an ExperimentConfig, got {type(config).__name__}")
    ls = _check_loops(loops)
    trackers = tuple(config.trackers) + (() if "ekf" in config.trackers else ("ekf",))
    cfg = config.replace(trackers=trackers, stages=(_STAGE,))
    available, _ = _check_arguments(cfg, out, specs, n_jobs, backend, progress)
    return cfg, ls, available


def run_occlusion(
    config: ExperimentConfig,
    out: str | os.PathLike | Store | None = None,
    *,
    loops: Sequence[int] = DEFAULT_LOOPS,
    specs: Mapping[str, TrackerSpec] | None = None,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> OcclusionResult:
    """Blind trips of several loops for every tracker and run, scored per loop count.

    Parameters
    ----------
    config : ExperimentConfig
        The experiment: trackers, runs, seed, scene, robot, noise and
        training (its ``stages`` are not used: the task is stage 3's). The
        learning trackers are trained as :func:`run_experiment` trains them
        for stage 3 (the curriculum included), so an output folder shares
        their models with ``reproduce``.
    out : str, path-like or Store, optional
        Output folder (or its open store): the finished trips are kept in
        ``out/runs/<occlusion key>/<tracker>-occlusion-run<r>.json`` (format
        ``mentaltrack.occlusion-record``, checksummed and bound to its key,
        tracker and run, as run records are) and reused by a later call; a
        damaged one is recomputed with a warning.
    loops : sequence of int
        Loop counts to report (default :data:`DEFAULT_LOOPS`); each trip
        drives ``max(loops)`` loops.
    specs : dict of str to TrackerSpec, optional
        Trackers beyond the library's.
    n_jobs : int, optional
        Parallel jobs (default all local cores), as :func:`run_experiment`.
    backend : str, optional
        joblib backend.
    progress : bool
        Show a progress bar.

    Returns
    -------
    OcclusionResult

    Raises
    ------
    ValueError, TypeError
        For a bad argument, before anything is created.

    Notes
    -----
    Every trip draws its camera and actuation noise from the stream of the
    (tracker, stage 3, run) test trip, so the first loop of a tracker's trip
    is its stage-3 trip of ``reproduce``, choice for choice. The EKF always
    runs (added when ``config.trackers`` lacks it): its covariance gives the
    band.
    """
    t0 = time.perf_counter()
    cfg, ls, available = _check(config, loops, out, specs, n_jobs, backend, progress)
    with nullcontext() if out is None else Store.open(
            out.root if isinstance(out, Store) else out) as store:
        return _sweep(cfg, config.trackers, ls, store, available, n_jobs, backend, progress, t0)


def _sweep(cfg: ExperimentConfig, names: tuple[str, ...], loops: tuple[int, ...],
           store: Store | None, available: Mapping[str, TrackerSpec], n_jobs: int | None,
           backend: str | None, progress: bool, t0: float) -> OcclusionResult:
    import joblib
    from tqdm import tqdm

    from mentaltrack.tasks.experiment import _chunks, _trained_stages

    n_loops = max(loops)
    key = occlusion_key(cfg, n_loops)
    n_choices = n_loops * cfg.scene.n_locations
    n_steps = n_choices * cfg.steps_per_location
    wanted = [(n, r) for n in cfg.trackers for r in range(cfg.runs)]
    done: dict = {}
    if store is not None:
        for t, r in wanted:
            # bound to the tracker's version too: another version's trip is recomputed
            content = store.read_json(f"runs/{key}/{t}-occlusion-run{r}.json", _RECORD_KIND,
                                      {"key": key, "tracker": t, "run": r,
                                       "version": available[t].version},
                                      version=_RECORD_VERSION)
            if content is None:
                continue
            try:
                rec = OcclusionRecord.from_dict(content, n_choices=n_choices, n_steps=n_steps,
                                                n_cups=cfg.scene.n_cups)
            except ValueError as exc:
                store._damaged(store.root / f"runs/{key}/{t}-occlusion-run{r}.json",
                               f"is not a valid occlusion record ({exc})")
                continue
            if (rec.tracker, rec.run, rec.loops) != (t, r, n_loops) or (
                    t == "ekf" and rec.band is None):
                store._damaged(store.root / f"runs/{key}/{t}-occlusion-run{r}.json",
                               "holds another trip")
                continue
            done[(t, r)] = rec
    missing = [w for w in wanted if w not in done]
    ctx = joblib.parallel_config(backend=backend) if backend is not None else nullcontext()
    computed = []
    caller = os.getpid()
    with ctx:
        jobs_n = n_jobs if n_jobs is not None else -1
        width = max(1, int(joblib.effective_n_jobs(jobs_n)))
        tasks = []
        for name in cfg.trackers:
            spec = available[name]
            runs = sorted(r for n, r in missing if n == name)
            if not runs:
                continue
            if spec.train is None:
                tasks += [joblib.delayed(_trip_one)(cfg, spec, r, n_loops, caller)
                          for r in runs]
                continue
            for chunk in _chunks(runs, width):
                keys = sorted({(s, r) for r in chunk for s in _trained_stages(cfg, _STAGE)})
                cached = ({} if store is None else
                          store.load_models(cfg, name, keys, spec.model_codec,
                                            version=spec.version))
                tasks.append(joblib.delayed(_train_and_trip)(cfg, spec, chunk, cached, n_loops,
                                                             caller))
        parallel = joblib.Parallel(n_jobs=jobs_n, return_as="generator_unordered")
        with tqdm(total=len(missing), desc="mentaltrack occlusion", unit="trip",
                  disable=not progress, leave=False) as bar:
            if tasks:
                for job in parallel(tasks):
                    if store is not None:
                        spec = available[job["tracker"]]
                        store.save_models(cfg, job["tracker"], job["trained"],
                                          spec.model_codec, version=spec.version)
                    for rec in job["records"]:
                        if store is not None:
                            store.write_json(
                                f"runs/{key}/{rec.tracker}-occlusion-run{rec.run}.json",
                                _RECORD_KIND, {"key": key, "tracker": rec.tracker,
                                               "run": rec.run,
                                               "version": available[rec.tracker].version},
                                rec.to_dict(),
                                version=_RECORD_VERSION)
                        done[(rec.tracker, rec.run)] = rec
                        computed.append((rec.tracker, rec.run))
                        bar.update(1)
    summaries, band = _summaries(cfg, loops, done, names)
    order = {w: i for i, w in enumerate(wanted)}
    return OcclusionResult(
        config=cfg.replace(trackers=names),
        loops=loops,
        records=tuple(done[w] for w in wanted),
        summaries=summaries,
        ekf_band=band,
        computed=tuple(sorted(computed, key=order.__getitem__)),
        seconds=time.perf_counter() - t0,
    )


# ================================================================== outputs
def figure_occlusion(result: OcclusionResult, *, fig: Any = None) -> Any:
    """Correct rate and belief error against blind duration, per tracker.

    Parameters
    ----------
    result : OcclusionResult
        What :func:`run_occlusion` returned.
    fig : matplotlib.figure.Figure or matplotlib.figure.SubFigure, optional
        Where to draw (default: a new figure).

    Returns
    -------
    matplotlib.figure.Figure
        Left: the rate of choosing the target per loop count (95% intervals),
        with the egocentric rule's rate and chance. Right: the absolute belief
        error of the target's bearing along the trip (median over runs, deg,
        log scale) with the EKF's predicted 95% band (median over runs,
        shaded), the information bound of dead reckoning.
    """
    if not isinstance(result, OcclusionResult):
        raise TypeError(f"result must be an OcclusionResult, got {type(result).__name__}")
    from mentaltrack.tasks.figures import CUP_MARKERS, TRACKER_COLOURS, _target_figure

    cfg = result.config
    root, fig = _target_figure(fig, 10.5, 4.8)
    ax_c, ax_e = fig.subplots(1, 2)
    dt = cfg.robot.dt
    loop_s = result.steps_per_loop * dt
    x = np.array(result.loops, dtype=float)
    names = list(result.summaries)
    for i, name in enumerate(names):
        s = result.summaries[name]
        colour = TRACKER_COLOURS[i % len(TRACKER_COLOURS)]
        marker = CUP_MARKERS[i % len(CUP_MARKERS)]
        mean = np.array([r.mean for r in s.correct])
        lo = mean - np.array([r.low for r in s.correct])
        hi = np.array([r.high for r in s.correct]) - mean
        off = (i - (len(names) - 1) / 2) * 0.06
        ax_c.errorbar(x + off, mean, yerr=[lo, hi], color=colour, marker=marker, capsize=3,
                      linewidth=1.2, markersize=5, label=name)
        recs = [r for r in result.records if r.tracker == name]
        err = np.degrees(np.median(np.abs(np.stack([r.target_error for r in recs])), axis=0))
        t = np.arange(err.size) * dt
        ax_e.plot(t, np.maximum(err, 1e-3), color=colour, linewidth=1.0, label=name,
                  marker=marker, markevery=max(1, err.size // 12), markersize=4)
    ego = cfg.scene.egocentric_rate
    ax_c.axhline(ego, color="#555555", linestyle="--", linewidth=1.0,
                 label=f"egocentric rule ({ego:.0%} of locations)")
    ax_c.axhline(1 / cfg.scene.n_cups, color="grey", linestyle=":", linewidth=1.0,
                 label="chance")
    ax_c.set_xticks(x, [f"{k:g}\n({k * loop_s:.0f} s)" for k in result.loops])
    ax_c.set_xlabel("loops without vision (blind time at their end)")
    ax_c.set_ylabel("correct (target chosen)")
    ax_c.set_ylim(0, 1.05)
    ax_c.grid(axis="y", alpha=0.3)
    ekf = [r for r in result.records if r.tracker == "ekf"]
    bands = [r.band for r in ekf if r.band is not None]
    if len(bands) != len(ekf):
        raise ValueError("every EKF record must carry its 95% band (OcclusionRecord.band)")
    band = np.degrees(np.median(np.stack(bands), axis=0))
    t_b = (np.arange(band.size) + 1) * dt
    ax_e.fill_between(t_b, 1e-3, band, color="#BBBBBB", alpha=0.6, linewidth=0,
                      label="EKF predicted 95% band")
    for k in range(1, max(result.loops) + 1):
        ax_e.axvline(k * loop_s, color="#DDDDDD", linewidth=0.8, zorder=0)
    ax_e.set_yscale("log")
    ax_e.set_ylim(0.01, 180)
    ax_e.set_xlabel("time without vision (s)")
    ax_e.set_ylabel("|belief error| of the target (deg, median of runs)")
    handles, labels = ax_c.get_legend_handles_labels()
    extra = ax_e.get_legend_handles_labels()
    handles += extra[0][-1:]
    labels += extra[1][-1:]
    fig.legend(handles, labels, loc="outside lower center", ncols=5, fontsize=7,
               frameon=False)
    return root


def write_occlusion(result: OcclusionResult, out: str | os.PathLike | Store, *,
                    started: float | None = None) -> dict:
    """Write ``occlusion.json``, ``occlusion.csv`` and ``occlusion.png`` as one commit.

    Parameters
    ----------
    result : OcclusionResult
        What :func:`run_occlusion` returned.
    out : str, path-like or Store
        Output folder (created if missing), or its open store.
    started : float, optional
        ``time.perf_counter()`` at the start of the whole job: ``seconds`` is
        then the wall time from it to the writing of ``occlusion.json``;
        default ``result.seconds``.

    Returns
    -------
    dict
        The content of ``occlusion.json``. The three files are published
        together with their manifest ``occlusion.manifest.json``, written last.
    """
    if not isinstance(result, OcclusionResult):
        raise TypeError(f"result must be an OcclusionResult, got {type(result).__name__}")
    if started is not None:
        check_nonnegative("started", started)
    from mentaltrack.tasks.figures import save_figure

    data = result.to_dict()
    with Store.open(out.root if isinstance(out, Store) else out) as store:
        with store.commit("occlusion") as commit:
            save_figure(figure_occlusion(result), commit.folder / "occlusion.png")
            commit.write("occlusion.csv", result.to_csv())
            if started is not None:
                data["seconds"] = time.perf_counter() - started
            commit.write("occlusion.json", json.dumps(data, indent=1, sort_keys=True) + "\n")
    return data


def occlusion(
    config: ExperimentConfig | None = None,
    out: str | os.PathLike = "mentaltrack-occlusion",
    *,
    loops: Sequence[int] = DEFAULT_LOOPS,
    specs: Mapping[str, TrackerSpec] | None = None,
    n_jobs: int | None = None,
    backend: str | None = None,
    progress: bool = False,
) -> OcclusionResult:
    """``mentaltrack occlusion``: :func:`run_occlusion` then :func:`write_occlusion`.

    Parameters
    ----------
    config : ExperimentConfig, optional
        Default ``ExperimentConfig(trackers=OCCLUSION_TRACKERS)``.
    out : str or path-like
        Output folder (locked for the call).
    loops : sequence of int
        Loop counts (default :data:`DEFAULT_LOOPS`).
    specs : dict of str to TrackerSpec, optional
        Extra trackers.
    n_jobs : int, optional
        Parallel jobs.
    backend : str, optional
        joblib backend.
    progress : bool
        Show progress bars.

    Returns
    -------
    OcclusionResult
        ``occlusion.json``'s ``seconds`` is the wall time of the whole call,
        outputs included.
    """
    t0 = time.perf_counter()
    config = ExperimentConfig(trackers=OCCLUSION_TRACKERS) if config is None else config
    _check(config, loops, out, specs, n_jobs, backend, progress)  # before creating anything
    with Store.open(out) as store:
        result = run_occlusion(config, store, loops=loops, specs=specs, n_jobs=n_jobs,
                               backend=backend, progress=progress)
        write_occlusion(result, store, started=t0)
    return result

