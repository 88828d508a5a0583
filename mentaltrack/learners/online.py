"""Online, closed-loop learning: the robot learns from the stream of its own behaviour.

The paper's robot learns while it acts (its figure 3; Jordan & Rumelhart
1992): each control step it moves (or is moved), turns its head by its own
command, sees where the cups went, and both networks learn from that one
step. This module is that loop (DESIGN section 7), for a batch of runs in one
vectorised computation, each run's stream and weights exactly what it gets
alone.

Two objects over one model:

:class:`World`
    The simulated world: the robot among the cups, its camera and its wheels.
    It owns the true state. Each step it executes the robot's gaze command
    together with the locomotion of the step -- the robot's own smooth random
    command (self-produced) or an external agent's (carried) -- and returns
    only what a robot has (:class:`Sensed`): the camera's *unlabelled*
    detections (noisy bearings and stereo ranges), the head's joint angles,
    and the efference copy of the next locomotion command when the robot
    produces it. The experience comes in episodes: the robot is put in front
    of the cups with the target centred and labelled (the experimenter's
    labelling, as at location 0 of the test), then moves round them.
:class:`OnlineLearning`
    The learner's side: the loop of :meth:`OnlineLearning.advance`, which
    reads top to bottom --

    1. the gaze command: babbling (phase 1) or the inverse model's own
       command ``u_v = I(y, u_m)`` plus exploration noise (phase 2), clipped
       to what the stage's synergy can realise;
    2. the world step (:meth:`World.step`: ``f``, then the camera);
    3. the robot's own data association: last frame shifted by its own gaze
       rotation (proprioception), matched to the detections with the stereo
       ranges (:func:`mentaltrack.sensors.associate`);
    4. the forward model's loss on the cups seen at both frames, and the
       inverse model's distal error on the target (not learnt from when the
       target is out of view);
    5. the optimiser steps and the stop rules.

    Its state is explicit (:class:`OnlineState`): a run can be advanced to
    any step, kept, and continued, bit for bit as if never stopped.

No part of the learner's loop reads the world's true state or its true
ranges: it is given a :class:`Sensed` per step and nothing else (a test runs
the loop against a world that only replays recorded :class:`Sensed`).

Phases (``DistalTeacher(phases=...)``): ``"sequential"`` (the paper's) --
phase 1 trains the forward model while the gaze babbles (a random walk held
near the resting posture by proprioception), phase 2 the inverse model in the
loop through the frozen forward model; ``"concurrent"`` -- both from the
first step, the inverse model driving the gaze.

Training conditions are fields of :class:`OnlineExperience`: who moves the
robot while it learns (``locomotion``: as the abilities say, the robot itself,
or an external agent), what the gaze does during the moves (``gaze``: the
robot's own tracking, or the head held still), and gradual development
(``maturation``, a :class:`Maturation`: the body's share of the gaze and the
share of self-produced locomotion grow with experience; the stop rules start
once the abilities are mature).

Randomness: the world draws each episode from its own stream, and the
learner its exploration per episode from another, both derived from the
run's seed and the episode's index; nothing depends on other runs or on
where a run was stopped and continued.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np

from mentaltrack.dynamics import TURRET, RobotModel, base_displacement, wrap_angle
from mentaltrack.dynamics._validation import (
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
)
from mentaltrack.learners import _fused
from mentaltrack.learners.experience import (
    _as_abilities,
    as_seed_sequences,
    check_radius_range,
    derived_seed,
    gaze_limits,
)
from mentaltrack.learners.models import LearnedPair, rescale_weights
from mentaltrack.learners.networks import Scaling
from mentaltrack.sensors import (
    Camera,
    Detections,
    LabelledObservation,
    Odometry,
    associate,
    label_initial,
)

__all__ = [
    "GAZE_CONDITIONS",
    "LOCOMOTION_CONDITIONS",
    "MATURATION_CURVES",
    "Maturation",
    "OnlineExperience",
    "Sensed",
    "Episode",
    "WorldState",
    "World",
    "OnlineState",
    "Stream",
    "OnlineLearning",
]

#: Values of ``OnlineExperience(gaze=...)``.
GAZE_CONDITIONS: tuple[str, ...] = ("tracking", "still")
#: Values of ``OnlineExperience(locomotion=...)`` (besides None: as the abilities say).
LOCOMOTION_CONDITIONS: tuple[str, ...] = ("active", "passive")
#: Values of ``Maturation(curve=...)``.
MATURATION_CURVES: tuple[str, ...] = ("logistic", "linear", "step")
#: Streams derived from a run's seed (:func:`derived_seed` purposes).
_WORLD_STREAM, _ROBOT_STREAM = 10, 11


# ============================================================== configuration
@dataclass(frozen=True)
class Maturation:
    """Abilities that mature with experience: gradual motor development (DESIGN section 7).

    Instead of the paper's three discrete stages, two abilities grow along a
    curve of the experience ``s`` (world steps since learning began), from
    stage 1's (the head alone serves the gaze, the robot is carried) to the
    world's own abilities (its mature body):

    - the body's share of the gaze, ``body_share(s) = c_body(s) * b``, ``b``
      the mature synergy share (0 when the body does not serve the gaze);
    - the share of self-produced locomotion, the probability that an
      episode's locomotion is the robot's own, ``p_self(s) = c_self(s)``
      (0 when the mature robot does not move itself).

    Both are drawn per episode, at its first step.

    Parameters
    ----------
    body_midpoint : float
        Experience at which the body's curve is half way, world steps (>= 0).
    self_midpoint : float
        Experience at which the self-produced locomotion's curve is half way,
        world steps (>= 0).
    width : float
        How gradual the growth is, world steps (> 0): the logistic's scale;
        half the ramp of ``"linear"``; unused by ``"step"``.
    curve : {"logistic", "linear", "step"}
        The shape of both curves (Notes).
    tolerance : float
        The abilities count as mature once both curves are within
        ``tolerance`` of 1, in (0, 1).

    Notes
    -----
    With midpoint :math:`m` and width :math:`w` each curve is, for
    :math:`s \\ge 0`,

    - ``"logistic"``: :math:`c(s) = (\\sigma((s - m)/w) - \\sigma(-m/w)) /
      (1 - \\sigma(-m/w))`, :math:`\\sigma(z) = 1/(1 + e^{-z})`: the logistic
      shifted and scaled to start at exactly 0 (stage 1) and to tend to 1;
      :math:`c(m) \\approx 1/2` when :math:`m \\gg w`;
    - ``"linear"``: :math:`c(s) = \\min(1, \\max(0, (s - m + w) / (2w)))`, a
      ramp from :math:`m - w` to :math:`m + w`;
    - ``"step"``: :math:`c(s) = 1` from :math:`s = m` on, else 0 (discrete
      stages: the paper's development on a fixed timetable).

    A :class:`World` whose experience matures starts each network's stop rule
    only once the abilities are mature (:attr:`World.mature_step`): no network
    stops learning while the body it serves is still changing. Its step
    budget applies throughout.
    """

    body_midpoint: float
    self_midpoint: float
    width: float = 250.0
    curve: str = "logistic"
    tolerance: float = 0.01

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("body_midpoint", check_nonnegative("body_midpoint", self.body_midpoint))
        set_("self_midpoint", check_nonnegative("self_midpoint", self.self_midpoint))
        set_("width", check_positive("width", self.width))
        if not isinstance(self.curve, str) or self.curve not in MATURATION_CURVES:
            raise ValueError(f"curve must be one of {MATURATION_CURVES}, got {self.curve!r}")
        set_("tolerance", check_interval("tolerance", self.tolerance, 0.0, 1.0))

    def progress(self, steps: Any, midpoint: float) -> np.ndarray:
        """One curve at the given experience, in [0, 1].

        Parameters
        ----------
        steps : array_like, shape (...)
            Experience, world steps (>= 0).
        midpoint : float
            The curve's midpoint, world steps (``body_midpoint`` or
            ``self_midpoint``).

        Returns
        -------
        numpy.ndarray, shape (...)
            :math:`c(s)` of the Notes.
        """
        s = np.asarray(steps, dtype=float)
        m, w = float(midpoint), self.width
        if self.curve == "step":
            return (s >= m).astype(float)
        if self.curve == "linear":
            return np.clip((s - m + w) / (2.0 * w), 0.0, 1.0)
        sig = lambda z: 0.5 * (1.0 + np.tanh(0.5 * z))  # noqa: E731 - the logistic, overflow-free
        s0 = sig(-m / w)
        return np.clip((sig((s - m) / w) - s0) / (1.0 - s0), 0.0, 1.0)

    def shares(self, steps: Any, abilities: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
        """Each run's share of self-produced locomotion and body share of the gaze.

        Parameters
        ----------
        steps : array_like, shape (R,)
            Each run's experience, world steps.
        abilities : sequence of Abilities, length R
            Each run's mature abilities.

        Returns
        -------
        p_self : numpy.ndarray, shape (R,)
            Probability that the locomotion is self-produced.
        body_share : numpy.ndarray, shape (R,)
            The turret's share of the gaze command.
        """
        mature_self = np.array([float(a.self_locomotion) for a in abilities])
        mature_body = np.array([a.body_share if a.body_rotation else 0.0 for a in abilities])
        return (mature_self * self.progress(steps, self.self_midpoint),
                mature_body * self.progress(steps, self.body_midpoint))

    def mature_step(self, episode_steps: int) -> int:
        """The first episode start from which both curves are within ``tolerance`` of 1.

        Parameters
        ----------
        episode_steps : int
            Steps per episode (the abilities are drawn at each episode's start).

        Returns
        -------
        int
            A multiple of ``episode_steps``, world steps.
        """
        T = check_int("episode_steps", episode_steps, minimum=1)
        ok = lambda n: all(float(self.progress(n * T, m)) >= 1.0 - self.tolerance  # noqa: E731
                           for m in (self.body_midpoint, self.self_midpoint))
        hi = 1
        while not ok(hi):  # every curve reaches 1 - tolerance: at most ~log2(steps) doublings
            hi *= 2
        lo = 0
        while lo < hi:  # the first episode start where both are mature (the curves grow)
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if ok(mid) else (mid + 1, hi)
        return lo * T

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class OnlineExperience:
    """How the world gives the robot its experience while it learns online.

    Parameters
    ----------
    episode_steps : int
        Control steps per episode (>= 2). Each episode starts with the robot
        put in front of the cups, the target centred and labelled.
    radius_range : tuple of float
        ``(low, high)`` radii of the circles driven round the cups' centre, m
        (``0 < low <= high``), drawn per episode. The default contains the
        test circle (1.5 m).
    speed_std : float
        Stationary standard deviation of the tangential speed, m/s (>= 0): an
        Ornstein--Uhlenbeck process clipped to the speed limits, as in
        :class:`~mentaltrack.learners.ExperienceConfig`.
    speed_tau : float
        Time constant of the speed process, s (> 0).
    gaze : {"tracking", "still"}
        The gaze while the robot moves: ``"tracking"`` -- its own command
        (babbling in phase 1, the inverse model in phase 2); ``"still"`` --
        once the babbling phase is over the head is held still relative to
        the body, so the target drifts out of view (a training condition of
        Acredolo, Adams & Goodwyn 1984). The inverse model then learns only
        from the predicted performance error.
    target : int
        Slot of the target cup (centred at each episode start).
    locomotion : {"active", "passive"} or None
        Who moves the robot while it learns: None (default) as each run's
        abilities say; ``"active"`` the robot itself (an efference copy of
        its command reaches the networks); ``"passive"`` an external agent
        (the networks' locomotion input is zero). The world's abilities are
        those of the run with ``self_locomotion`` set accordingly. A training
        condition of Acredolo, Adams & Goodwyn (1984).
    maturation : Maturation, dict or None
        Gradual development: the abilities grow with experience along a
        curve (:class:`Maturation`, or a dict of its fields); None (default)
        the abilities are the run's from the start.

    Notes
    -----
    The defaults drive like :class:`~mentaltrack.learners.ExperienceConfig`:
    500-step episodes (50 s) round the cups at about the test's speed.
    """

    episode_steps: int = 500
    radius_range: tuple[float, float] = (1.2, 1.8)
    speed_std: float = 0.25
    speed_tau: float = 3.0
    gaze: str = "tracking"
    target: int = 0
    locomotion: str | None = None
    maturation: Maturation | None = None

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("episode_steps", check_int("episode_steps", self.episode_steps, minimum=2))
        set_("radius_range", check_radius_range(self.radius_range))
        set_("speed_std", check_nonnegative("speed_std", self.speed_std))
        set_("speed_tau", check_positive("speed_tau", self.speed_tau))
        if self.gaze not in GAZE_CONDITIONS:
            raise ValueError(f"gaze must be one of {GAZE_CONDITIONS}, got {self.gaze!r}")
        set_("target", check_int("target", self.target, minimum=0))
        if self.locomotion is not None and self.locomotion not in LOCOMOTION_CONDITIONS:
            raise ValueError(f"locomotion must be None or one of {LOCOMOTION_CONDITIONS}, got "
                             f"{self.locomotion!r}")
        if isinstance(self.maturation, Mapping):
            try:
                set_("maturation", Maturation(**self.maturation))
            except TypeError as exc:
                raise TypeError(f"maturation has a bad entry: {exc}") from None
        elif self.maturation is not None and not isinstance(self.maturation, Maturation):
            raise TypeError(f"maturation must be a Maturation, a dict of its fields or None, "
                            f"got {type(self.maturation).__name__}")

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        d = dataclasses.asdict(self)
        d["radius_range"] = list(self.radius_range)
        return d


# ============================================================== the world
@dataclass(frozen=True, eq=False)
class Sensed:
    """What the robot has after one world step, for every run (nothing else).

    Attributes
    ----------
    detections : Detections or None
        The camera's unlabelled detections of the frame the step produced,
        shape (R, m) (noisy bearings, rad; stereo ranges, m); ``None`` before
        the first step.
    joints : numpy.ndarray, shape (R, 2)
        Turret and pan angles after the step, rad (proprioception).
    efference_copy : numpy.ndarray, shape (R, 2)
        The locomotion command ``(v, omega)`` of the coming step, m/s and
        rad/s, when the robot produces it; zeros when it is carried.
    self_produced : numpy.ndarray of bool, shape (R,)
        Whether the coming step's locomotion is the robot's own.
    body_share : numpy.ndarray, shape (R,)
        The turret's share of the gaze command in the current episode (0 when
        the body does not serve the gaze).
    gaze_limit : numpy.ndarray, shape (R,)
        The largest gaze rate that synergy realises, rad/s.
    restart : LabelledObservation or None
        When a new episode begins: its first frame, labelled by the
        experimenter, shape (R, m); the robot's frame continues from it.
        ``None`` otherwise.
    restart_joints : numpy.ndarray or None
        The new episode's turret and pan angles, shape (R, 2), when one begins.
    """

    detections: Detections | None
    joints: np.ndarray
    efference_copy: np.ndarray
    self_produced: np.ndarray
    body_share: np.ndarray
    gaze_limit: np.ndarray
    restart: LabelledObservation | None
    restart_joints: np.ndarray | None


@dataclass(frozen=True, eq=False)
class Episode:
    """One episode of the world, for every run, simulated when it starts (immutable).

    The locomotion does not depend on the gaze, so the base's path and what
    follows from it are computed at the episode's start.

    Attributes
    ----------
    start : int
        World step at which the episode starts.
    base : numpy.ndarray, shape (R, T + 1, 3)
        The base path ``(px, py, theta)``, m and rad.
    bearing0 : numpy.ndarray, shape (R, T + 1, m)
        Bearings of the cups with turret and pan at 0, rad.
    ranges, elevations : numpy.ndarray, shape (R, T + 1, m)
        True ranges (m) and elevations (rad) of the cups.
    unhidden : numpy.ndarray of bool, shape (R, T + 1, m)
        Cups not hidden by a nearer cup (and inside the vertical field of view).
    locomotion : numpy.ndarray, shape (R, T, 2)
        The locomotion commands ``(v, omega)``.
    executed : numpy.ndarray, shape (R, T, 2)
        The locomotion executed: the commands plus the actuation noise.
    noise : numpy.ndarray, shape (R, T + 1, 3 m)
        Standard normal draws of the camera's bearing, range and elevation noise.
    self_produced : numpy.ndarray of bool, shape (R,)
        Whether the locomotion is the robot's own.
    body_share : numpy.ndarray, shape (R,)
        The turret's share of the gaze.
    gaze_limit : numpy.ndarray, shape (R,)
        The largest gaze rate the synergy realises, rad/s.
    joints : numpy.ndarray, shape (R, 2)
        Turret and pan angles at the start, rad.
    """

    start: int
    base: np.ndarray
    bearing0: np.ndarray
    ranges: np.ndarray
    elevations: np.ndarray
    unhidden: np.ndarray
    locomotion: np.ndarray
    executed: np.ndarray
    noise: np.ndarray
    self_produced: np.ndarray
    body_share: np.ndarray
    gaze_limit: np.ndarray
    joints: np.ndarray


@dataclass(frozen=True, eq=False)
class WorldState:
    """The world's true state, for every run (explicit, immutable).

    Attributes
    ----------
    step : int
        World steps done since the start (every run of a batch alike).
    joints : numpy.ndarray, shape (R, 2)
        Turret and pan angles now, rad.
    episode : Episode
        The current episode.
    """

    step: int
    joints: np.ndarray
    episode: Episode

    def state(self) -> np.ndarray:
        """The robot's true state now, shape (R, 6) (for tests and figures, not for learning).

        Returns
        -------
        numpy.ndarray, shape (R, 6)
        """
        ep = self.episode
        x = np.zeros((ep.base.shape[0], 6))
        x[:, :3] = ep.base[:, self.step - ep.start]
        x[:, TURRET : TURRET + 2] = self.joints
        return x


def _detections(bearing: np.ndarray, rng_: np.ndarray, elevation: np.ndarray,
                visible: np.ndarray) -> Detections:
    """Unlabelled detections: the visible cups sorted left to right, padding last.

    The rule of :meth:`mentaltrack.sensors.Camera.observe`, on noise drawn
    from each run's own stream (``observe`` draws from one generator for the
    whole batch, which would make a run's stream depend on the batch).
    """
    order = np.argsort(np.where(visible, bearing, np.inf), axis=-1, kind="stable")
    rows = np.arange(order.shape[0])[:, None]
    valid = visible[rows, order]
    return Detections(np.where(valid, bearing[rows, order], 0.0),
                      np.where(valid, rng_[rows, order], 0.0),
                      np.where(valid, elevation[rows, order], 0.0), valid)


@dataclass(frozen=True, eq=False)
class World:
    """The simulated world the robot learns in: robot, cups, camera, wheels; R runs.

    Parameters
    ----------
    model : RobotModel
        The robot with the cups as landmarks.
    abilities : Abilities, int, or sequence of those
        Each run's stage (one for all, or one per seed): who produces the
        locomotion and which joints serve the gaze.
    seeds : int, numpy.random.SeedSequence, or sequence of those
        One seed per run.
    config : OnlineExperience, optional
        Episodes, locomotion and gaze condition (default ``OnlineExperience()``).
    camera : Camera, optional
        Field of view, occlusion and noise (default ``Camera(model)``).
    odometry : Odometry, optional
        Actuation noise of the base (default ``Odometry()``).
    schedule : callable, optional
        Gradual development: ``schedule(steps) -> (self_share, body_share)``,
        given the world step at which each run's episode starts (array (R,)),
        returns per run the probability that the episode's locomotion is
        self-produced and the turret's share of the gaze, in [0, 1]. Default:
        ``config.maturation``'s curves when it has one
        (:meth:`Maturation.shares`, not together with ``schedule``), else each
        run's ``abilities`` (share 0 or 1; ``body_share`` when the body
        serves the gaze, else 0).

    Notes
    -----
    The locomotion does not depend on the gaze, so each episode's base path is
    simulated at its start, vectorised over its steps: headings by cumulative
    sums of the turns, positions by cumulative sums of the chords
    (:func:`mentaltrack.dynamics.base_displacement`, the exact zero-order hold
    of :meth:`RobotModel.f`), the cups' bearings with the head at rest
    (:meth:`RobotModel.bearing`) and their occlusions (:meth:`Camera.visible`
    with the whole circle in view). Each step then turns the head as
    :meth:`RobotModel.f` does (rates and angles clipped) and adds the head's
    angles to those bearings. A test checks the result against iterating
    :meth:`RobotModel.f` and :meth:`RobotModel.g`.

    With ``config.locomotion`` set, ``abilities`` are the runs' with
    ``self_locomotion`` replaced (``"active"``: True, ``"passive"``: False).
    """

    model: RobotModel
    abilities: Any
    seeds: Any
    # None (the default) is resolved by __post_init__: once built, never None
    config: OnlineExperience = None  # type: ignore[assignment]
    camera: Camera = None  # type: ignore[assignment]
    odometry: Odometry = None  # type: ignore[assignment]
    schedule: Callable[[np.ndarray], tuple[Any, Any]] | None = None
    if TYPE_CHECKING:  # set by __post_init__ (not dataclass fields)
        _wide: Camera = dataclasses.field(init=False)
        _m: int = dataclasses.field(init=False)
        _dt: float = dataclasses.field(init=False)
        _half_fov: float = dataclasses.field(init=False)
        _rate_max: np.ndarray = dataclasses.field(init=False)
        _joint_lo: np.ndarray = dataclasses.field(init=False)
        _joint_hi: np.ndarray = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, RobotModel):
            raise TypeError(f"model must be a RobotModel, got {type(self.model).__name__}")
        if self.model.n_landmarks < 1:
            raise ValueError("model must have the cups as landmarks, got a model without "
                             "landmarks")
        seeds = as_seed_sequences(self.seeds)
        object.__setattr__(self, "seeds", seeds)
        object.__setattr__(self, "abilities", _as_abilities(self.abilities, len(seeds)))
        config = OnlineExperience() if self.config is None else self.config
        if not isinstance(config, OnlineExperience):
            raise TypeError(f"config must be an OnlineExperience, got {type(config).__name__}")
        object.__setattr__(self, "config", config)
        if config.locomotion is not None:  # who moves the robot while it learns
            own = config.locomotion == "active"
            object.__setattr__(self, "abilities", tuple(
                dataclasses.replace(a, self_locomotion=own) for a in self.abilities))
        if self.schedule is not None and config.maturation is not None:
            raise ValueError("schedule must be None when config.maturation is given (both "
                             "say how the abilities grow)")
        camera = Camera(self.model) if self.camera is None else self.camera
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a Camera, got {type(camera).__name__}")
        if camera.model is not self.model and not np.array_equal(camera.model.landmarks,
                                                                 self.model.landmarks):
            raise ValueError("camera must look at the same cups as model (camera.model.landmarks"
                             " differ from model.landmarks)")
        object.__setattr__(self, "camera", camera)
        odometry = Odometry() if self.odometry is None else self.odometry
        if not isinstance(odometry, Odometry):
            raise TypeError(f"odometry must be an Odometry, got {type(odometry).__name__}")
        object.__setattr__(self, "odometry", odometry)
        if self.schedule is not None and not callable(self.schedule):
            raise TypeError(f"schedule must be callable or None, got {self.schedule!r}")
        if config.target >= self.model.n_landmarks:
            raise ValueError(f"config.target must be < the number of cups "
                             f"{self.model.n_landmarks}, got {config.target}")
        # occlusion and vertical field of view only: the whole circle in view
        object.__setattr__(self, "_wide", dataclasses.replace(
            camera, field_of_view=float(np.nextafter(2 * math.pi, 0.0))))
        p = self.model.params
        for name, value in (("_m", self.model.n_landmarks), ("_dt", p.dt),
                            ("_half_fov", 0.5 * camera.field_of_view),
                            ("_rate_max", np.array([p.turret_rate_max, p.pan_rate_max])),
                            ("_joint_lo", p.joint_limits[:2, 0]),
                            ("_joint_hi", p.joint_limits[:2, 1])):
            object.__setattr__(self, name, value)

    @property
    def n_runs(self) -> int:
        """Number of runs ``R``."""
        return len(self.seeds)

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return self.model.n_landmarks

    @property
    def mature_step(self) -> int:
        """World step from which the abilities are mature (0 without ``config.maturation``).

        :meth:`Maturation.mature_step` of the episodes; the online loop starts
        the stop rules there.
        """
        m = self.config.maturation
        return 0 if m is None else m.mature_step(self.config.episode_steps)

    def gaze_limit(self, body_share: Any) -> np.ndarray:
        """The largest gaze rate each run's synergy realises, rad/s.

        Parameters
        ----------
        body_share : array_like, shape (R,)
            The turret's share of the gaze.

        Returns
        -------
        numpy.ndarray, shape (R,)
            :func:`~mentaltrack.learners.experience.gaze_limits`.
        """
        return gaze_limits(body_share, self.model.params)

    def select(self, runs: Sequence[int]) -> World:
        """The same world for some of the runs.

        Parameters
        ----------
        runs : sequence of int
            Run indices.

        Returns
        -------
        World
        """
        idx = [check_int(f"runs[{i}]", r, minimum=0) for i, r in enumerate(runs)]
        if not idx or max(idx) >= self.n_runs:
            raise ValueError(f"runs must name runs in [0, {self.n_runs}), got {list(runs)}")
        return dataclasses.replace(self, abilities=tuple(self.abilities[r] for r in idx),
                                   seeds=tuple(self.seeds[r] for r in idx))

    # ---------------------------------------------------------------- episodes
    def _episode(self, step: int) -> Episode:
        """Draw and simulate the episode that starts at world step ``step``."""
        cfg, model, p = self.config, self.model, self.model.params
        R, T, m, dt = self.n_runs, cfg.episode_steps, self.n_cups, p.dt
        lo, hi = cfg.radius_range
        radius, angle, speed0, draw = (np.empty(R) for _ in range(4))
        kicks, odo, noise = np.empty((R, T)), np.empty((R, T, 2)), np.empty((R, T + 1, 3 * m))
        for r, s in enumerate(self.seeds):  # each run's own stream (once per episode)
            g = np.random.Generator(np.random.PCG64(
                derived_seed(derived_seed(s, _WORLD_STREAM), step // T)))
            radius[r] = g.uniform(lo, hi) if hi > lo else lo
            angle[r] = g.uniform(-math.pi, math.pi)
            speed0[r] = g.standard_normal()
            kicks[r] = g.standard_normal(T)
            odo[r] = g.standard_normal((T, 2))
            noise[r] = g.standard_normal((T + 1, 3 * m))
            draw[r] = g.uniform()
        if self.config.maturation is not None:
            p_self, share = self.config.maturation.shares(np.full(R, step), self.abilities)
        elif self.schedule is None:
            p_self = np.array([float(a.self_locomotion) for a in self.abilities])
            share = np.array([a.body_share if a.body_rotation else 0.0 for a in self.abilities])
        else:
            p_self, share = (np.broadcast_to(np.asarray(v, dtype=float), (R,)).copy()
                             for v in self.schedule(np.full(R, step)))
            if not (np.all((p_self >= 0) & (p_self <= 1)) and np.all((share >= 0)
                                                                      & (share <= 1))):
                raise ValueError(f"schedule must return shares in [0, 1], got {p_self}, {share}")
        # the tangential speed: Ornstein-Uhlenbeck, clipped to the limits
        s_max = np.minimum(p.v_max, p.omega_max * radius)
        a_s = math.exp(-dt / cfg.speed_tau)
        kick = cfg.speed_std * math.sqrt(1.0 - a_s * a_s)
        speed = np.empty((R, T))
        speed[:, 0] = np.clip(cfg.speed_std * speed0, -s_max, s_max)
        for n in range(1, T):
            speed[:, n] = np.minimum(np.maximum(a_s * speed[:, n - 1] + kick * kicks[:, n - 1],
                                                -s_max), s_max)
        locomotion = np.stack([speed, speed / radius[:, None]], axis=-1)
        executed = locomotion + odo * np.array([self.odometry.speed_noise,
                                                self.odometry.turn_noise])
        v = np.clip(executed[..., 0], -p.v_max, p.v_max)
        w = np.clip(executed[..., 1], -p.omega_max, p.omega_max)
        dx, dy, dth = base_displacement(v, w, dt)
        # the base path: start on the circle, heading along it (counter-clockwise)
        centre = model.landmarks.mean(axis=0)
        theta = np.cumsum(np.concatenate([wrap_angle(angle + math.pi / 2)[:, None], dth],
                                         axis=1), axis=1)
        c, sn = np.cos(theta[:, :-1]), np.sin(theta[:, :-1])
        px = np.cumsum(np.concatenate([(centre[0] + radius * np.cos(angle))[:, None],
                                       c * dx - sn * dy], axis=1), axis=1)
        py = np.cumsum(np.concatenate([(centre[1] + radius * np.sin(angle))[:, None],
                                       sn * dx + c * dy], axis=1), axis=1)
        base = np.stack([px, py, theta], axis=-1)
        x = np.zeros((R, T + 1, 6))
        x[..., :3] = base
        y = model.g(x)
        bearing0 = y[..., :m]
        # head at the start: turret a quarter turn left, pan centring the target
        turret = np.clip(math.pi / 2, *p.turret_limits)
        pan = np.clip(-wrap_angle(bearing0[:, 0, cfg.target] + turret), *p.pan_limits)
        return Episode(
            start=step, base=base, bearing0=bearing0, ranges=y[..., m : 2 * m],
            elevations=y[..., 2 * m :], unhidden=self._wide.visible(x),
            locomotion=locomotion, executed=executed, noise=noise, self_produced=draw < p_self,
            body_share=share,
            gaze_limit=gaze_limits(share, p), joints=np.stack([np.full(R, turret), pan], axis=-1),
        )

    def _frame(self, episode: Episode, t: int, joints: np.ndarray
               ) -> tuple[Detections, np.ndarray]:
        """The camera's detections at step ``t`` of the episode, and the true bearings."""
        m, cam = self._m, self.camera
        b = wrap_angle(episode.bearing0[:, t] + (joints[:, 0] + joints[:, 1])[:, None])
        visible = (np.abs(b) < self._half_fov) & episode.unhidden[:, t]
        z = episode.noise[:, t]
        det = _detections(wrap_angle(b + cam.bearing_noise * z[:, :m]),
                          np.maximum(episode.ranges[:, t] + cam.range_noise * z[:, m : 2 * m],
                                     0.0),
                          episode.elevations[:, t] + cam.elevation_noise * z[:, 2 * m :],
                          visible)
        return det, b

    @staticmethod
    def _sensed(episode: Episode, t: int, detections: Detections | None, joints: np.ndarray,
                restart: LabelledObservation | None) -> Sensed:
        own = episode.self_produced
        efference = episode.locomotion[:, t] * own[:, None]
        return Sensed(detections, joints, efference, own, episode.body_share,
                      episode.gaze_limit, restart, None if restart is None else episode.joints)

    def _begin(self, step: int, detections: Detections | None, joints: np.ndarray
               ) -> tuple[WorldState, Sensed]:
        episode = self._episode(step)
        first, true_bearing = self._frame(episode, 0, episode.joints)
        sensed = self._sensed(episode, 0, detections, joints, label_initial(first, true_bearing))
        return WorldState(step, episode.joints, episode), sensed

    def start(self) -> tuple[WorldState, Sensed]:
        """The first episode: the robot in front of the cups, the target centred and labelled.

        Returns
        -------
        state : WorldState
        sensed : Sensed
            ``detections`` None; ``restart`` the labelled first frame.
        """
        return self._begin(0, None, np.zeros((self.n_runs, 2)))

    def step(self, state: WorldState, gaze_rate: Any) -> tuple[WorldState, Sensed]:
        """Execute one step of locomotion and the robot's gaze command.

        Parameters
        ----------
        state : WorldState
            The world now.
        gaze_rate : numpy.ndarray, shape (R,)
            The robot's gaze command ``u_v``, rad/s, split over turret and pan
            by each run's synergy.

        Returns
        -------
        state : WorldState
            The world after the step (a new episode when this one is over).
        sensed : Sensed
            The frame the step produced and the joints after it, and the
            next step's efference copy; ``restart`` (and ``restart_joints``)
            set when a new episode begins.
        """
        u_v = np.asarray(gaze_rate, dtype=float)
        if u_v.shape != (self.n_runs,):
            raise ValueError(f"gaze_rate must have shape ({self.n_runs},), got {u_v.shape}")
        ep = state.episode
        # the head, exactly as RobotModel.f turns it: rates, then angles, clipped
        turret = ep.body_share * u_v
        rates = np.minimum(np.maximum(np.stack([turret, u_v - turret], axis=-1),
                                      -self._rate_max), self._rate_max)
        joints = np.minimum(np.maximum(state.joints + rates * self._dt, self._joint_lo),
                            self._joint_hi)
        step = state.step + 1
        t = step - ep.start
        detections, _ = self._frame(ep, t, joints)
        if t < self.config.episode_steps:
            return WorldState(step, joints, ep), self._sensed(ep, t, detections, joints, None)
        return self._begin(step, detections, joints)


# ============================================================== the learner
@dataclass(frozen=True, eq=False)
class Stream:
    """The recorded stream of an online loop: what the robot had and did, per step.

    Attributes
    ----------
    steps : numpy.ndarray of int, shape (N,)
        World step of each row.
    bearing : numpy.ndarray, shape (R, N, m)
        The robot's labelled frame ``y[n]`` (bearings in view; a cup not seen
        carries its predicted bearing), rad.
    visible : numpy.ndarray of bool, shape (R, N, m)
        Which cups the robot saw in that frame (the visibility mask).
    efference_copy : numpy.ndarray, shape (R, N, 2)
        The locomotion input of the networks, ``u_m[n]`` (zeros when carried).
    gaze_rate : numpy.ndarray, shape (R, N)
        The gaze command executed, ``u_v[n]``, rad/s (after exploration and
        clipping).
    inverse_command : numpy.ndarray, shape (R, N)
        The inverse model's own command ``I(y[n], u_m[n])``, rad/s.
    driver : numpy.ndarray of str, shape (R, N)
        Who drove the gaze: ``"babble"``, ``"inverse"`` or ``"still"``.
    restart : numpy.ndarray of bool, shape (N,)
        Whether a new episode began after the step (the next row's frame is
        the experimenter's labelling, not an association).
    """

    steps: np.ndarray
    bearing: np.ndarray
    visible: np.ndarray
    efference_copy: np.ndarray
    gaze_rate: np.ndarray
    inverse_command: np.ndarray
    driver: np.ndarray
    restart: np.ndarray


@dataclass(frozen=True, eq=False)
class OnlineState:
    """Everything an online loop carries from one step to the next (immutable).

    Arrays have a leading run axis ``R``. Advancing a state returns a new one;
    a state can be kept and continued any number of times.

    Attributes
    ----------
    world : WorldState
        The world's state.
    sensed : Sensed
        What the robot sensed at the last step (the coming step's efference
        copy, the joints, the synergy).
    frame : LabelledObservation
        The robot's labelled frame ``y[n]``, shape (R, m).
    joints : numpy.ndarray, shape (R, 2)
        Turret and pan angles now, rad (proprioception).
    rest : numpy.ndarray, shape (R,)
        Gaze relative to the body at the episode start, rad (the posture the
        babbling returns to).
    forward_weights, inverse_weights : numpy.ndarray, shape (R, P_f), (R, P_i)
        The networks' weights.
    forward_moments, inverse_moments : tuple of numpy.ndarray
        The optimisers' state (SGD momentum; Adam's two moments).
    active : numpy.ndarray of bool, shape (R, 2)
        Whether the forward and the inverse model are still learning.
    steps : numpy.ndarray of int, shape (R, 2)
        World steps spent in each network's training so far.
    updates : numpy.ndarray of int, shape (R, 2)
        Steps in which each network learnt (a cup seen / the target seen).
    count : numpy.ndarray of int, shape (R, 2)
        Consecutive learning steps below the stop rule's threshold.
    converged : numpy.ndarray of bool, shape (R, 2)
        Whether each network met its stop rule before its budget.
    last_errors : numpy.ndarray, shape (R, 2, P)
        Each network's last ``patience`` step errors (NaN where none yet, and
        beyond a network's own patience), rad²; ``P`` the larger patience.
    curve_sum, curve_n : numpy.ndarray, shape (R, 2, n_blocks)
        Per network, sums and counts of step errors per block of
        ``record_every`` steps.
    identity : numpy.ndarray, shape (R, 2)
        Sum and count of the squared one-step change of the cups seen, rad²
        (the error of predicting no change).
    memory : numpy.ndarray or None
        Replay memory of past samples, (R, capacity, width), when minibatches
        are larger than one sample.
    memory_size : numpy.ndarray of int, shape (R,)
        Samples in the memory.
    robot_noise : numpy.ndarray
        This episode's exploration draws of the robot, (R, T, 2 + batch - 1).
    step : int
        World steps taken so far (the robot's own count).
    episode_step : int
        Steps since the current episode began.
    wall_time : float
        Seconds spent advancing this state so far.
    """

    world: WorldState
    sensed: Sensed
    frame: LabelledObservation
    joints: np.ndarray
    rest: np.ndarray
    forward_weights: np.ndarray
    inverse_weights: np.ndarray
    forward_moments: tuple
    inverse_moments: tuple
    active: np.ndarray
    steps: np.ndarray
    updates: np.ndarray
    count: np.ndarray
    converged: np.ndarray
    last_errors: np.ndarray
    curve_sum: np.ndarray
    curve_n: np.ndarray
    identity: np.ndarray
    memory: np.ndarray | None
    memory_size: np.ndarray
    robot_noise: np.ndarray
    step: int
    episode_step: int
    wall_time: float

    @property
    def done(self) -> bool:
        """Whether every run has finished both networks' training."""
        return not bool(self.active.any())



class OnlineLearning:
    """The online loop of a :class:`~mentaltrack.learners.DistalTeacher` in a :class:`World`.

    Parameters
    ----------
    teacher : DistalTeacher
        Hyperparameters (checked here, before any work).
    world : World
        The world of the runs.
    init : sequence of LearnedPair, optional
        Each run's starting networks (a curriculum's previous stage), mixed
        with fresh weights by ``teacher.warm_start``.

    Notes
    -----
    Networks are evaluated in the units of
    :meth:`~mentaltrack.learners.Scaling.from_limits` (fixed before the
    experience: online there is nothing to standardise on yet). The forward
    model's step error is the squared bearing error of the cups seen at both
    frames, averaged over them, rad²; the inverse model's, the target's
    squared bearing error after the step (the performance error), or as the
    forward model predicts it (the predicted performance error), rad². With
    ``StopRule(units="scaled")`` the same errors in the networks' units decide
    instead. A network stops when its error was below the threshold for
    ``patience`` consecutive learning steps, or after ``max_steps`` world
    steps of its training; in ``"sequential"`` phases the inverse model's
    training starts at the step after the forward model's ends. In a world
    whose abilities mature (:class:`Maturation`) the consecutive steps are
    counted only from :attr:`World.mature_step` on.
    """

    def __init__(self, teacher: Any, world: World, init: Sequence[LearnedPair] | None = None
                 ) -> None:
        from mentaltrack.learners.training import DistalTeacher

        if not isinstance(teacher, DistalTeacher):
            raise TypeError(f"teacher must be a DistalTeacher, got {type(teacher).__name__}")
        if not isinstance(world, World):
            raise TypeError(f"world must be a World, got {type(world).__name__}")
        h = teacher._resolve(world.n_cups, world.config.target, online=True)
        self.teacher, self.world, self.h = teacher, world, h
        self.spec = h.spec
        p = world.model.params
        self.scaling = (h.scaling if isinstance(h.scaling, Scaling) else Scaling.from_limits(
            world.n_cups, p, world.camera.field_of_view, residual=h.spec.residual))
        if self.scaling.n_cups != world.n_cups:
            raise ValueError(f"scaling is for {self.scaling.n_cups} cups, the world has "
                             f"{world.n_cups}")
        self.init = None
        if init is not None:
            init = tuple(init)
            if len(init) != world.n_runs or not all(isinstance(q, LearnedPair) for q in init):
                raise TypeError(f"init must be {world.n_runs} LearnedPair (one per run), got "
                                f"{init!r:.200}")
            for i, q in enumerate(init):
                if q.spec != self.spec:
                    raise ValueError(f"init[{i}] has architecture {q.spec}, expected {self.spec}")
                if q.target != h.target:
                    raise ValueError(f"init[{i}] was trained for target {q.target}, expected "
                                     f"{h.target}")
            self.init = init
        self._k = _Kernels(h, self.scaling, world.n_runs, world.config.gaze == "still")

    # ---------------------------------------------------------------- state
    def _robot_noise(self, step: int) -> np.ndarray:
        """The robot's exploration draws for the episode starting at ``step``."""
        T = self.world.config.episode_steps
        k = 2 + self.h.batch_size - 1
        out = np.empty((self.world.n_runs, T, k))
        for r, s in enumerate(self.world.seeds):
            g = np.random.Generator(np.random.PCG64(
                derived_seed(derived_seed(s, _ROBOT_STREAM), step // T)))
            out[r, :, :2] = g.standard_normal((T, 2))
            out[r, :, 2:] = g.random((T, k - 2))
        return out

    def start(self) -> OnlineState:
        """The state before the first step: fresh (or warm-started) networks, episode 0.

        Returns
        -------
        OnlineState
        """
        h, world, R = self.h, self.world, self.world.n_runs
        lay_f, lay_i = self.spec.forward_layout, self.spec.inverse_layout
        wf = np.empty((R, lay_f.size))
        wi = np.empty((R, lay_i.size))
        for r, s in enumerate(world.seeds):
            wf[r] = lay_f.init(np.random.Generator(np.random.PCG64(derived_seed(s, 1))))
            wi[r] = lay_i.init(np.random.Generator(np.random.PCG64(derived_seed(s, 2))))
            if self.init is not None:
                q = self.init[r]
                f0, i0 = rescale_weights(self.spec, q.forward_weights, q.inverse_weights,
                                         q.scaling, self.scaling)
                lam = float(h.warm_start)
                wf[r] = lam * f0 + (1.0 - lam) * wf[r] if lam < 1.0 else f0
                wi[r] = lam * i0 + (1.0 - lam) * wi[r] if lam < 1.0 else i0
        ws, sensed = world.start()
        frame = sensed.restart
        if frame is None or sensed.restart_joints is None:
            raise RuntimeError("World.start() returned no episode start (restart is None)")
        moments = lambda w: (np.zeros_like(w),) if h.optimizer == "sgd" else (  # noqa: E731
            np.zeros_like(w), np.zeros_like(w))
        blocks = [-(-rule.max_steps // h.record_every) for rule in (h.forward_stop,
                                                                     h.inverse_stop)]
        m = world.n_cups
        memory = None
        if h.batch_size > 1:
            memory = np.zeros((R, min(h.replay, h.forward_stop.max_steps
                                      + h.inverse_stop.max_steps), 3 * m + 4))
        sequential = h.phases == "sequential"
        return OnlineState(
            world=ws, sensed=sensed, frame=frame, joints=sensed.restart_joints,
            rest=sensed.restart_joints.sum(axis=-1),
            forward_weights=wf, inverse_weights=wi, forward_moments=moments(wf),
            inverse_moments=moments(wi),
            active=np.stack([np.ones(R, bool), np.full(R, not sequential)], axis=-1),
            steps=np.zeros((R, 2), np.int64), updates=np.zeros((R, 2), np.int64),
            count=np.zeros((R, 2), np.int64), converged=np.zeros((R, 2), bool),
            last_errors=np.full((R, 2, max(h.forward_stop.patience, h.inverse_stop.patience)),
                                np.nan),
            curve_sum=np.zeros((R, 2, max(blocks))), curve_n=np.zeros((R, 2, max(blocks)),
                                                                      np.int64),
            identity=np.zeros((R, 2)), memory=memory, memory_size=np.zeros(R, np.int64),
            robot_noise=self._robot_noise(0), step=0, episode_step=0, wall_time=0.0,
        )

    # ---------------------------------------------------------------- the loop
    def advance(self, state: OnlineState, steps: int | None = None) -> OnlineState:
        """Advance every run by world steps (default: until every run is done).

        Parameters
        ----------
        state : OnlineState
            From :meth:`start` or an earlier call (left unchanged).
        steps : int, optional
            World steps to take (>= 0); ``None``: until both networks of every
            run have stopped.

        Returns
        -------
        OnlineState
            ``advance(advance(s, a), b)`` equals ``advance(s, a + b)`` bit for bit.
        """
        return self._advance(state, steps, record=False)[0]

    def record(self, state: OnlineState, steps: int | None = None, *, learn: bool = True
               ) -> tuple[OnlineState, Stream]:
        """:meth:`advance`, keeping the stream of the steps taken.

        Parameters
        ----------
        state : OnlineState
            Where to start (left unchanged).
        steps : int, optional
            World steps to take; ``None``: until every run is done.
        learn : bool
            Whether the networks learn. ``False`` (``steps`` then required):
            the robot acts with its networks as they are -- the inverse
            model's command plus exploration drives the gaze, no babbling --
            and nothing learns or counts towards a stop rule: the stream of a
            trained robot's own behaviour (what the memory models of
            :mod:`mentaltrack.learners.rollout` and
            :mod:`mentaltrack.learners.elman` learn from).

        Returns
        -------
        state : OnlineState
        stream : Stream
            One row per step taken.
        """
        return self._advance(state, steps, record=True, learn=learn)

    @overload
    def _advance(self, state: OnlineState, steps: int | None, record: Literal[True],
                 learn: bool = ...) -> tuple[OnlineState, Stream]: ...
    @overload
    def _advance(self, state: OnlineState, steps: int | None, record: Literal[False],
                 learn: bool = ...) -> tuple[OnlineState, None]: ...
    def _advance(self, state: OnlineState, steps: int | None, record: bool, learn: bool = True
                 ) -> tuple[OnlineState, Stream | None]:
        if not isinstance(state, OnlineState):
            raise TypeError(f"state must be an OnlineState, got {type(state).__name__}")
        if state.forward_weights.shape[0] != self.world.n_runs:
            raise ValueError(f"state must hold {self.world.n_runs} runs, got "
                             f"{state.forward_weights.shape[0]}")
        limit = None if steps is None else check_int("steps", steps, minimum=0)
        if not isinstance(learn, (bool, np.bool_)):
            raise TypeError(f"learn must be a bool, got {learn!r}")
        if not learn and limit is None:
            raise ValueError("steps must be given when learn is False (nothing stops the loop)")
        t_start = time.perf_counter()
        h, world, k = self.h, self.world, self._k
        sequential, still = h.phases == "sequential", world.config.gaze == "still"
        mature = world.mature_step  # the stop rules count from here (0: from the start)
        s = state  # frozen: every update below makes new arrays, the caller's state is kept
        ws, sensed, frame, joints, rest = s.world, s.sensed, s.frame, s.joints, s.rest
        wf, wi, mom_f, mom_i = (s.forward_weights, s.inverse_weights, s.forward_moments,
                                s.inverse_moments)
        # the stop rules' counters and the error curves (copies of the state's)
        book = _Book(s, (h.forward_stop, h.inverse_stop), h.record_every)
        memory = None if s.memory is None else s.memory.copy()
        mem_size, noise = s.memory_size.copy(), s.robot_noise
        step, t = s.step, s.episode_step  # the robot's own clock: steps, steps in the episode
        rows: list[tuple] = []
        taken = 0
        bar = None
        if h.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=limit if limit is not None else int(book.max_steps.sum()),
                       desc="online learning", unit="step", leave=False)
        while (book.active.any() or not learn) and (limit is None or taken < limit):
            if bar is not None and taken % 256 == 0:
                bar.update(taken - bar.n)
                bar.set_postfix(learning=int(book.active.any(axis=1).sum()))
            u_m = sensed.efference_copy                     # zeros when carried
            y0, vis0, gaze = frame.bearing, frame.visible, joints[:, 0] + joints[:, 1]
            x_i = k.inverse_inputs(y0, u_m)

            # 1. the gaze command: babbling (phase 1), else the inverse model's own + exploration
            babbling = sequential & book.active[:, 0] & learn
            u_inverse = (k.command(wi, x_i) if record or not babbling.all()
                         else np.zeros(len(y0)))
            u_v = np.where(babbling,
                           (rest - gaze) / h.babble_tau + h.babble_std * noise[:, t, 0],
                           0.0 if still else u_inverse + h.explore_std * noise[:, t, 1])
            u_v = np.minimum(np.maximum(u_v, -sensed.gaze_limit), sensed.gaze_limit)

            # 2. the world step: f, then the camera (unlabelled detections)
            ws, sensed = world.step(ws, u_v)
            if sensed.detections is None:
                raise RuntimeError("World.step() returned no detections")

            # 3. the robot's own association: its last frame turned by its own gaze rotation
            turned = sensed.joints[:, 0] + sensed.joints[:, 1] - gaze
            frame1 = associate(sensed.detections, LabelledObservation(
                y0 + turned[:, None], frame.range, frame.elevation, vis0),
                range_gate=h.range_gate)

            # 4. the networks' losses and gradients: the forward model on the cups seen at
            #    both frames (this step's sample and, with minibatches, replayed ones), the
            #    inverse model on the target's distal error
            sample = k.sample(x_i, u_v, y0, vis0, frame1.bearing, frame1.visible)
            if memory is not None and learn:
                memory[k.runs, mem_size % memory.shape[1]] = sample
                mem_size = mem_size + 1
                pick = (noise[:, t, 2:] * np.minimum(mem_size, memory.shape[1])[:, None]
                        ).astype(np.int64)
                batch = np.concatenate([sample[:, None], memory[k.runs[:, None], pick]], axis=1)
            else:
                batch = sample[:, None]
            fwd = k.forward(wf, batch) if learn and book.active[:, 0].any() else k.idle(wf)
            inv = (k.inverse(wi, wf, x_i, batch, frame1.bearing, frame1.visible)
                   if learn and book.active[:, 1].any() else k.idle(wi))

            # 5. the optimiser steps, then the stop rules
            if learn:
                wf, mom_f = k.update(0, wf, fwd, mom_f, book)
                wi, mom_i = k.update(1, wi, inv, mom_i, book)
                book.record_step(fwd, inv, sequential, counting=step >= mature)
            if not (np.isfinite(wf).all() and np.isfinite(wi).all()):
                bad = np.flatnonzero(~(np.isfinite(wf).all(axis=1) & np.isfinite(wi).all(axis=1)))
                raise FloatingPointError(f"online learning: the weights of run(s) {bad.tolist()} "
                                         f"became non-finite at step {step + 1}; lower the "
                                         "learning rates")
            if record:
                rows.append((step, y0, vis0, u_m, u_v, u_inverse,
                             np.where(babbling, "babble", "still" if still else "inverse"),
                             sensed.restart is not None))

            # the next step starts from this frame, or from a new episode's labelled one
            step, t, taken = step + 1, t + 1, taken + 1
            if sensed.restart is not None:
                if sensed.restart_joints is None:
                    raise RuntimeError("World.step() began an episode without its joints")
                frame, joints, t = sensed.restart, sensed.restart_joints, 0
                rest = joints[:, 0] + joints[:, 1]
                noise = self._robot_noise(step)
            else:
                frame, joints = frame1, sensed.joints

        if bar is not None:
            bar.close()
        out = OnlineState(
            world=ws, sensed=sensed, frame=frame, joints=joints, rest=rest, forward_weights=wf,
            inverse_weights=wi, forward_moments=mom_f, inverse_moments=mom_i,
            active=book.active, steps=book.steps, updates=book.updates, count=book.count,
            converged=book.converged, last_errors=book.last, curve_sum=book.c_sum,
            curve_n=book.c_n, identity=book.identity,
            memory=memory, memory_size=mem_size, robot_noise=noise, step=step, episode_step=t,
            wall_time=s.wall_time + time.perf_counter() - t_start,
        )
        return out, (_stream(rows, self.world.n_runs, world.n_cups) if record else None)

    # ---------------------------------------------------------------- results
    def pairs(self, state: OnlineState) -> tuple[LearnedPair, ...]:
        """The networks of every run, as they are in ``state``.

        Parameters
        ----------
        state : OnlineState
            A state of this loop.

        Returns
        -------
        tuple of LearnedPair
            One per run, with the limits' scaling and the run's abilities.
        """
        h = self.h
        return tuple(
            LearnedPair(self.spec, state.forward_weights[r], state.inverse_weights[r],
                        self.scaling, self.world.abilities[r], h.target, h.desired_bearing)
            for r in range(self.world.n_runs)
        )

    def result(self, state: OnlineState) -> Any:
        """Steps, convergence and error curves of both networks, as a ``TrainingResult``.

        Parameters
        ----------
        state : OnlineState
            A state of this loop.

        Returns
        -------
        TrainingResult
            ``steps`` are world steps of each network's training; the errors
            are squared bearing errors, rad²; ``n_samples`` the learning
            steps (forward, inverse).
        """
        from mentaltrack.learners.training import PhaseResult, TrainingResult

        phases = []
        for j, rule in enumerate((self.h.forward_stop, self.h.inverse_stop)):
            blocks = -(-rule.max_steps // self.h.record_every)
            c_n, c_sum = state.curve_n[:, j, :blocks], state.curve_sum[:, j, :blocks]
            curve = np.where(c_n > 0, c_sum / np.maximum(c_n, 1), np.nan)
            last = state.last_errors[:, j, : rule.patience]
            seen = np.isfinite(last)
            n = seen.sum(axis=1)
            final = np.where(n > 0, np.where(seen, last, 0.0).sum(axis=1) / np.maximum(n, 1),
                             np.nan)
            phases.append(PhaseResult(_ro(state.steps[:, j]), _ro(state.converged[:, j]),
                                      _ro(final), _ro(curve), int(self.h.record_every),
                                      float(state.wall_time)))
        return TrainingResult(phases[0], phases[1], _ro(state.updates.copy()))

    def experience(self, state: OnlineState) -> np.ndarray:
        """World steps each run has learnt for: from the start until both networks stopped.

        Parameters
        ----------
        state : OnlineState
            A state of this loop.

        Returns
        -------
        numpy.ndarray of int, shape (R,)
            Steps of a run still learning: ``state.step``; of a run done: the
            world step at which its last network stopped (the forward plus the
            inverse model's steps in ``"sequential"`` phases, the larger of
            the two in ``"concurrent"`` ones).
        """
        if not isinstance(state, OnlineState):
            raise TypeError(f"state must be an OnlineState, got {type(state).__name__}")
        steps = state.steps.sum(axis=1) if self.h.phases == "sequential" else \
            state.steps.max(axis=1)
        return np.where(state.active.any(axis=1), state.step, steps).astype(np.int64)

    def reference_errors(self, state: OnlineState) -> dict:
        """What the forward model's step error means, in its units (rad²).

        Parameters
        ----------
        state : OnlineState
            A state of this loop.

        Returns
        -------
        dict
            ``"identity"`` (R,): mean squared one-step change of the cups seen
            during the forward model's training (the error of predicting no
            change); ``"noise_floor"``: ``2 sigma_b^2`` (the camera noise of
            both frames), rad².
        """
        with np.errstate(invalid="ignore", divide="ignore"):
            ident = np.where(state.identity[:, 1] > 0,
                             state.identity[:, 0] / np.maximum(state.identity[:, 1], 1), np.nan)
        return {"identity": ident, "noise_floor": 2.0 * self.world.camera.bearing_noise**2}


@dataclass(frozen=True)
class _Step:
    """One network's part of a step: gradient, step errors, which runs learn."""

    grad: np.ndarray
    error: np.ndarray          # rad², (R,)
    scaled: np.ndarray         # the same in the networks' units, (R,)
    learn: np.ndarray          # (R,) bool
    identity: np.ndarray | None = None  # forward: squared one-step change of the cups seen


class _Kernels:
    """The networks' arithmetic of one online step, batched over runs (private).

    Inputs are in the networks' units, ``(x - offset) / scale``, with a
    trailing column of ones; the forward model's sample row is ``(y, u_m,
    u_v, target, seen at both frames (m), target seen now)``.
    """

    def __init__(self, h: Any, scaling: Scaling, n_runs: int, still: bool) -> None:
        spec = h.spec
        self.h, self.spec, self.m, self.tg = h, spec, spec.n_cups, h.target
        self.lay_f, self.lay_i, self.act = spec.forward_layout, spec.inverse_layout, \
            spec.activation
        self.runs = np.arange(n_runs)
        tg = self.tg
        self.in_off, self.in_scale = scaling.input_offset, scaling.input_scale
        self.out_off, self.out_scale = scaling.output_offset, scaling.output_scale
        self.u_off, self.u_scale = self.in_off[-1], self.in_scale[-1]
        # the target's predicted bearing, in the networks' units: o_t + base_k x_t + base_c
        self.base_k = self.in_scale[tg] / self.out_scale[tg] if spec.residual else 0.0
        self.base_c = ((self.in_off[tg] if spec.residual else 0.0) + self.out_off[tg]
                       - h.desired_bearing) / self.out_scale[tg]
        # the head held still executes no command: nothing but the prediction to learn from
        self.performance = h.distal_error == "performance" and not still

    def inverse_inputs(self, y: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        """``(y, u_m, 1)`` in the networks' units, shape (R, 1, m + 3)."""
        m = self.m
        x = np.ones((len(y), 1, m + 3))
        x[:, 0, :m] = (y - self.in_off[:m]) / self.in_scale[:m]
        x[:, 0, m : m + 2] = (u_m - self.in_off[m : m + 2]) / self.in_scale[m : m + 2]
        return x

    def command(self, wi: np.ndarray, x_i: np.ndarray) -> np.ndarray:
        """The inverse model's gaze command ``I(y, u_m)``, rad/s, shape (R,)."""
        a = np.empty((len(wi), 1, self.lay_i.n_hidden))
        o = _fused.mlp_forward(self.lay_i, self.act, self.lay_i.views(wi), x_i, a)
        return self.u_off + self.u_scale * o[:, 0, 0]

    def sample(self, x_i: np.ndarray, u_v: np.ndarray, y0: np.ndarray, vis0: np.ndarray,
               y1: np.ndarray, vis1: np.ndarray) -> np.ndarray:
        """This step's training sample, shape (R, 3 m + 4)."""
        target = wrap_angle(y1 - y0) if self.spec.residual else y1
        return np.concatenate([x_i[:, 0, : self.m + 2], ((u_v - self.u_off) / self.u_scale)[
            :, None], (target - self.out_off) / self.out_scale, vis0 & vis1,
            vis0[:, self.tg, None]], axis=-1)

    @staticmethod
    def idle(w: np.ndarray) -> _Step:
        """No run of the batch trains this network now."""
        r = len(w)
        return _Step(np.zeros_like(w), np.zeros(r), np.zeros(r), np.zeros(r, bool))

    def forward(self, wf: np.ndarray, batch: np.ndarray) -> _Step:
        """The forward model's prediction error on the cups seen, and its gradient."""
        m, lay = self.m, self.lay_f
        r, b = batch.shape[:2]
        x = np.concatenate([batch[..., : m + 3], np.ones((r, b, 1))], axis=-1)
        target, seen = batch[..., m + 3 : 2 * m + 3], batch[..., 2 * m + 3 : 3 * m + 3]
        a, work = np.empty((r, b, lay.n_hidden)), np.empty((r, b, lay.n_hidden))
        views = lay.views(wf)
        e = (_fused.mlp_forward(lay, self.act, views, x, a) - target) * seen
        grad = np.zeros_like(wf)
        n = np.maximum(seen.sum(axis=(1, 2)), 1.0)
        _fused.mlp_backward(lay, self.act, views, lay.views(grad), x, a,
                            e * (2.0 / n)[:, None, None], work)
        n_live = seen[:, 0].sum(axis=-1)
        live = e[:, 0]
        scaled = (live * live).sum(axis=-1) / np.maximum(n_live, 1.0)
        error = ((live * self.out_scale) ** 2).sum(axis=-1) / np.maximum(n_live, 1.0)
        change = batch[:, 0, m + 3 : 2 * m + 3] * self.out_scale + self.out_off
        if not self.spec.residual:
            change = wrap_angle(change - (batch[:, 0, :m] * self.in_scale[:m] + self.in_off[:m]))
        identity = ((change * seen[:, 0]) ** 2).sum(axis=-1) / np.maximum(n_live, 1.0)
        return _Step(grad, error, scaled, n_live > 0, identity)

    def inverse(self, wi: np.ndarray, wf: np.ndarray, x_i: np.ndarray, batch: np.ndarray,
                y1: np.ndarray, vis1: np.ndarray) -> _Step:
        """The inverse model's distal error on the target and its gradient (J&R 1992)."""
        m, tg, lay_i, lay_f, act = self.m, self.tg, self.lay_i, self.lay_f, self.act
        r = len(wi)
        if self.performance or self.h.batch_size == 1:
            x = x_i
            seen = vis0_target = batch[:, :1, 3 * m + 3 :]
            if self.performance:
                seen = vis0_target * vis1[:, tg, None, None]
        else:  # the predicted error on replayed frames too
            x = np.concatenate([batch[..., : m + 2], np.ones(batch.shape[:2] + (1,))], axis=-1)
            seen = batch[..., 3 * m + 3 :]
        b = x.shape[1]
        a_i, work = np.empty((r, b, lay_i.n_hidden)), np.empty((r, b, lay_i.n_hidden))
        views_i = lay_i.views(wi)
        u = _fused.mlp_forward(lay_i, act, views_i, x, a_i)  # the command, networks' units
        # the frozen forward model at (y, u_m, u): its target output and J = dF_t/du
        views_f = lay_f.views(wf)
        a_f, slope = np.empty((r, b, lay_f.n_hidden)), np.empty((r, b, lay_f.n_hidden))
        x_f = np.concatenate([x[..., : m + 2], u, x[..., m + 2 :]], axis=-1)
        o_t = _fused.mlp_forward(lay_f, act, views_f, x_f, a_f, out_cols=slice(tg, tg + 1))
        w1f, wof = views_f
        h = lay_f.n_hidden
        _fused._slope_into(act, a_f, slope)
        jac = np.matmul(slope * w1f[:, None, m + 2, :], wof[:, :h, tg : tg + 1])
        if self.spec.shortcut:
            jac = jac + wof[:, None, h + m + 2, tg : tg + 1]
        if self.performance:  # the world's outcome: the target's bearing after the step
            e = ((y1[:, tg] - self.h.desired_bearing) / self.out_scale[tg])[:, None, None]
        else:                 # as the forward model predicts it
            e = o_t + self.base_k * x[..., tg : tg + 1] + self.base_c
        e = e * seen
        grad = np.zeros_like(wi)
        n = np.maximum(seen.sum(axis=(1, 2)), 1.0)
        _fused.mlp_backward(lay_i, act, views_i, lay_i.views(grad), x, a_i,
                            jac * e * (2.0 / n)[:, None, None], work)
        scaled = e[:, 0, 0] ** 2
        return _Step(grad, scaled * self.out_scale[tg] ** 2, scaled, seen[:, 0, 0] > 0)

    def update(self, j: int, w: np.ndarray, step: _Step, moments: tuple, book: _Book
               ) -> tuple[np.ndarray, tuple]:
        """One optimiser step of the runs that learn (network ``j``: 0 forward, 1 inverse)."""
        h = self.h
        if not (step.learn & book.active[:, j]).any():
            return w, moments
        rule = (h.forward_stop, h.inverse_stop)[j]
        lr = _learning_rates((h.forward_lr, h.inverse_lr)[j], h.lr_schedule, book.steps[:, j],
                             rule.max_steps)
        return _fused.masked_step(h.optimizer, w, step.grad, moments, book.updates[:, j], lr,
                                  step.learn & book.active[:, j], momentum=h.momentum,
                                  betas=h.betas, eps=h.eps)


class _Book:
    """The stop rules' counters and the error curves of a batch (copies of a state's).

    Both networks are book-kept at once: arrays of shape (R, 2) (forward,
    inverse), (R, 2, P) for the last errors and (R, 2, n_blocks) for the curves.
    """

    def __init__(self, s: OnlineState, rules: tuple, record_every: int) -> None:
        self.record_every = record_every
        self.threshold = np.array([r.threshold for r in rules])
        self.patience = np.array([r.patience for r in rules])
        self.max_steps = np.array([r.max_steps for r in rules])
        self.rad2 = np.array([r.units == "rad2" for r in rules])
        self.active, self.steps, self.updates = s.active.copy(), s.steps.copy(), s.updates.copy()
        self.count, self.converged = s.count.copy(), s.converged.copy()
        self.identity = s.identity.copy()
        self.last, self.c_sum, self.c_n = (s.last_errors.copy(), s.curve_sum.copy(),
                                           s.curve_n.copy())
        self.rows = np.arange(len(self.active))[:, None]
        self.nets = np.arange(2)[None, :]

    def record_step(self, fwd: _Step, inv: _Step, sequential: bool, counting: bool = True
                    ) -> None:
        """Count this step's errors; stop the networks that met their rule or their budget.

        ``counting`` False (abilities still maturing): no step counts towards the stop rule.
        """
        on = self.active.copy()
        learn = np.stack([fwd.learn, inv.learn], axis=-1) & on
        error = np.stack([fwd.error, inv.error], axis=-1)
        judged = np.where(self.rad2, error, np.stack([fwd.scaled, inv.scaled], axis=-1))
        rows, nets = self.rows, self.nets
        blk = np.minimum(self.steps // self.record_every, self.c_sum.shape[2] - 1)
        self.c_sum[rows, nets, blk] += np.where(learn, error, 0.0)
        self.c_n[rows, nets, blk] += learn
        at = self.updates % self.patience
        self.last[rows, nets, at] = np.where(learn, error, self.last[rows, nets, at])
        self.count = np.where(learn & counting,
                              np.where(judged < self.threshold, self.count + 1, 0), self.count)
        self.updates = self.updates + learn
        self.steps = self.steps + on
        met = on & (self.count >= self.patience)
        self.converged = self.converged | met
        self.active = on & ~met & (self.steps < self.max_steps)
        if fwd.identity is not None:
            self.identity = self.identity + np.stack(
                [np.where(learn[:, 0], fwd.identity, 0.0), learn[:, 0]], axis=-1)
        if sequential:  # the inverse model's training starts when the forward model's ends
            self.active[:, 1] |= on[:, 0] & ~self.active[:, 0]


def _learning_rates(base: float, schedule: str, steps: np.ndarray, max_steps: int) -> np.ndarray:
    """Each run's learning rate at its own step of training."""
    if schedule == "constant":
        return np.full(steps.shape, float(base))
    return base * 0.5 * (1.0 + np.cos(math.pi * np.minimum(steps, max_steps) / max_steps))


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def _stream(rows: list[tuple], R: int, m: int) -> Stream:
    if not rows:
        e = np.empty
        return Stream(e(0, np.int64), e((R, 0, m)), e((R, 0, m), bool), e((R, 0, 2)),
                      e((R, 0)), e((R, 0)), e((R, 0), "<U7"), e(0, bool))
    cols = list(zip(*rows, strict=True))
    stack = lambda k: np.stack(cols[k], axis=1)  # noqa: E731
    return Stream(np.array(cols[0], np.int64), stack(1), stack(2), stack(3), stack(4), stack(5),
                  stack(6), np.array(cols[7], bool))
