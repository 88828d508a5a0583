"""The cups test trip: mental tracking while being moved (or moving) round the cups.

This is the closed loop of the experiment, kept short so that it can be read
at a glance. At location 0 the robot sees the cups and has the target labelled;
then it is driven once round the circle of test locations (by an external agent
in stages 1-2, by itself in stage 3). Without vision, the head follows the
tracker's gaze commands only. At every location the robot *chooses* the cup
nearest the centre of its real field of view (smallest ``|bearing|`` given the
real head angles), which is what the paper's figures 6 and 7 plot.

What moves the robot is the locomotion and each step's ``joint_rates`` (turret,
pan), nothing else; the choice is made from the true view, not from the belief
(which serves the landmark variant and diagnostics). So the trip checks, at
every step, what the tracker returns (:func:`mental_tracking_trip`, Notes), and
refuses a tracker built for another time step than the trip's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import PAN, TURRET, Abilities, RobotModel, RobotParams
from mentaltrack.dynamics._validation import check_array, check_int, check_positive
from mentaltrack.sensors import Camera, LabelledObservation, Odometry, associate, label_initial
from mentaltrack.tasks.scene import Scene
from mentaltrack.trackers.base import MentalTracker, TrackerStep

__all__ = [
    "TripResult",
    "mental_tracking_trip",
    "mental_tracking_trips",
    "tracker_dt",
    "check_tracker_step",
]

_PI = math.pi
_F64 = np.dtype(np.float64)
#: Relative tolerance of ``sum(joint_rates) == gaze_rate`` (a few rounding errors).
_SUM_RTOL = 1e-9


@dataclass(frozen=True)
class TripResult:
    """What happened on one trip round the circle.

    Attributes
    ----------
    states : numpy.ndarray, shape (N + 1, 6)
        True robot states, step 0 (location 0) to the end of the trip.
    beliefs : numpy.ndarray, shape (N + 1, m)
        The tracker's believed bearings after each step (row 0: the first
        observation), rad.
    gaze_rates : numpy.ndarray, shape (N,)
        Gaze commands ``u_v`` issued, rad/s.
    ok : numpy.ndarray of bool, shape (N,)
        Whether each step's command was computed normally.
    location_steps : numpy.ndarray of int, shape (n_locations,)
        Step index at which each test location is reached (each choice is
        made; ``n_locations * loops`` of them for several loops).
    view : numpy.ndarray, shape (n_locations, m)
        True bearing of every cup in the real field of view at each location,
        rad (positive to the right): the paper's figures 6 and 7.
    chosen : numpy.ndarray of int, shape (n_locations,)
        Cup chosen at each location: ``argmin |view|``.
    info : tuple of dict, length N
        Each step's :attr:`TrackerStep.info <mentaltrack.trackers.TrackerStep.info>`
        (e.g. the EKF's covariance).
    """

    states: np.ndarray
    beliefs: np.ndarray
    gaze_rates: np.ndarray
    ok: np.ndarray
    location_steps: np.ndarray
    view: np.ndarray
    chosen: np.ndarray
    info: tuple = ()


def tracker_dt(tracker: Any) -> float | None:
    """The time step a tracker was built for, s, or None when it does not say.

    Parameters
    ----------
    tracker : object
        A mental tracker.

    Returns
    -------
    float or None
        Its ``dt`` attribute; else the ``dt`` of its ``params`` (a
        :class:`~mentaltrack.dynamics.RobotParams`) or of its ``model`` (a
        :class:`~mentaltrack.dynamics.RobotModel`); else None. The library's
        trackers all give one.
    """
    dt = getattr(tracker, "dt", None)
    if dt is None:
        params = getattr(tracker, "params", None)
        if isinstance(params, RobotParams):
            dt = params.dt
        else:
            model = getattr(tracker, "model", None)
            if isinstance(model, RobotModel):
                dt = model.dt
    return None if dt is None else check_positive("tracker dt", dt)


def _float_array(value: Any) -> np.ndarray | None:
    """``value`` as a float64 array (itself when it is one), or None when it is not numeric."""
    if type(value) is np.ndarray and value.dtype is _F64:
        return value
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


def _step_problem(out: Any, m: int, turret_free: bool) -> tuple[type, str] | None:
    """What is wrong with one step's result, as (exception type, message), or None.

    Plain Python on the common case (float64 arrays of the right shapes): a few
    microseconds a step, no array allocated.
    """
    if not isinstance(out, TrackerStep):
        return TypeError, f"step must return a TrackerStep, got {type(out).__name__}"
    jr = _float_array(out.joint_rates)
    if jr is None:
        return TypeError, (f"joint_rates must be a real array of shape (2,), got "
                           f"{out.joint_rates!r:.80}")
    if jr.shape != (2,):
        return ValueError, f"joint_rates must have shape (2,) (turret, pan), got shape {jr.shape}"
    turret, pan = jr.tolist()
    g = out.gaze_rate
    if isinstance(g, (bool, np.bool_)) or not isinstance(g, (float, int, np.floating, np.integer)):
        a = np.asarray(g)
        if a.shape != () or a.dtype.kind not in "fiu":
            return TypeError, f"gaze_rate must be a real number, got {g!r:.80}"
    g = float(g)
    if not math.isfinite(turret + pan + g):
        return ValueError, (f"gaze_rate and joint_rates must be finite, got gaze_rate={g!r}, "
                            f"joint_rates=({turret!r}, {pan!r})")
    if abs(turret + pan - g) > _SUM_RTOL * max(1.0, abs(g)):
        return ValueError, (
            f"joint_rates (turret, pan) = ({turret:.6g}, {pan:.6g}) rad/s must sum to "
            f"gaze_rate = {g:.6g} rad/s (only the joint rates move the head)"
        )
    if turret != 0.0 and not turret_free:
        return ValueError, (
            f"joint_rates turn the turret at {turret:.6g} rad/s, but the stage has no body "
            "rotation (abilities.body_rotation is False): the gaze must be the pan's alone"
        )
    b = _float_array(out.belief)
    if b is None:
        return TypeError, f"belief must be a real array of shape ({m},), got {out.belief!r:.80}"
    if b.shape != (m,):
        return ValueError, (f"belief must have shape ({m},) (one bearing per cup), got shape "
                            f"{b.shape}")
    values = b.tolist()
    if not (math.isfinite(sum(values)) and -_PI <= min(values) and max(values) <= _PI):
        if not np.isfinite(b).all():
            return ValueError, f"belief must be finite, got {values}"
        hint = (" (degrees by mistake? wrap(radians(b)))"
                if np.abs(b).max() <= 360.0 else " (wrap it)")
        return ValueError, (f"belief must be bearings in rad within [-pi, pi], got "
                            f"{np.round(b, 4).tolist()}{hint}")
    if not isinstance(out.ok, (bool, np.bool_)):
        return TypeError, f"ok must be a bool, got {out.ok!r:.80}"
    return None


def check_tracker_step(out: Any, n_cups: int, abilities: Abilities) -> TrackerStep:
    """Check what a tracker's ``step`` returned, as the test trip does at every step.

    Parameters
    ----------
    out : TrackerStep
        The result of one :meth:`~mentaltrack.trackers.MentalTracker.step`.
    n_cups : int
        Number of cups ``m`` (>= 1).
    abilities : Abilities
        The stage the tracker acts in.

    Returns
    -------
    TrackerStep
        ``out``, when it passes.

    Raises
    ------
    TypeError
        When ``out`` is not a :class:`~mentaltrack.trackers.TrackerStep`, or a
        field has the wrong type.
    ValueError
        When ``joint_rates`` is not finite of shape (2,), does not sum to
        ``gaze_rate``, or turns the turret in a stage without body rotation;
        or ``belief`` is not of shape (m,) within [-pi, pi] (a belief in
        degrees is named as such).
    """
    m = check_int("n_cups", n_cups, minimum=1)
    if not isinstance(abilities, Abilities):
        raise TypeError(f"abilities must be an Abilities, got {type(abilities).__name__}")
    problem = _step_problem(out, m, bool(abilities.body_rotation))
    if problem is not None:
        raise problem[0](problem[1])
    return out


def mental_tracking_trip(
    tracker: MentalTracker,
    scene: Scene,
    rng: np.random.Generator,
    *,
    params: RobotParams | None = None,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
    steps_per_location: int = 15,
    vision: Any = False,
    range_gate: float | None = 0.25,
    loops: int = 1,
    locomotion: Any = None,
    choice_steps: Any = None,
) -> TripResult:
    """Run one test trip round the cups with a mental tracker.

    Parameters
    ----------
    tracker : MentalTracker
        The tracker; its ``abilities`` say whether the locomotion is
        self-produced (an efference copy reaches it) or passive, and whether
        the turret may serve the gaze.
    scene : Scene
        Cups and test locations (any number of cups).
    rng : numpy.random.Generator
        Source of camera and actuation noise.
    params : RobotParams, optional
        Robot parameters (default ``RobotParams()``).
    camera : Camera, optional
        The camera (default: the scene's cups with default noise); it must
        look at the scene's cups.
    odometry : Odometry, optional
        Actuation noise model (default ``Odometry()``).
    steps_per_location : int
        Control steps between consecutive locations.
    vision : bool or array_like of bool, shape (N,)
        Whether the camera stays on during the move (visual tracking); the
        paper's test is without (``False``). Per step: the frame after step
        ``n`` is seen when ``vision[n]`` (blind stretches between seen ones).
    range_gate : float or None
        With vision, the largest range error, m, at which a detection may
        continue a cup's track (:func:`mentaltrack.sensors.associate`): at a
        crossover two cups share a bearing but not a range, so without it
        identities can swap. ``None`` associates on bearings alone.
    loops : int
        Times round the circle (>= 1; the paper's trip is once), without
        ``locomotion``.
    locomotion : array_like, shape (N, 2), optional
        Another path from location 0: the locomotion commands ``(v, omega)``
        of each step, m/s and rad/s, within ``v_max`` and ``omega_max``
        (default the circle, ``loops`` times).
    choice_steps : array_like of int, optional
        Steps (in ``[0, N]``) at which the view is read and a cup chosen
        (default every ``steps_per_location`` steps: each location passed).

    Returns
    -------
    TripResult

    Raises
    ------
    ValueError
        Before the trip, when the tracker was built for another time step
        (:func:`tracker_dt`) than the robot's ``params.dt``, or the camera
        looks at other cups; during it, at the first step whose result is
        wrong (see Notes), naming the tracker and the step.
    TypeError
        When an argument, or a step's result, has the wrong type.

    Notes
    -----
    The robot executes ``(u_m, turret_rate, pan_rate, 0)`` at each step:
    the locomotion and the tracker's ``joint_rates``, clipped to the rate
    limits by the model; ``gaze_rate`` is only reported. So every step's
    :class:`~mentaltrack.trackers.TrackerStep` is checked
    (:func:`check_tracker_step`): ``joint_rates`` finite of shape (2,) and
    summing to ``gaze_rate`` (relative tolerance 1e-9), no turret rate in a
    stage without body rotation, ``belief`` of shape (m,) within
    :math:`[-\\pi, \\pi]` (rad, wrapped), ``ok`` a bool. The locomotion round
    the circle is checked against ``v_max`` and ``omega_max`` before the trip
    (:meth:`Scene.circle_locomotion`), so no efference copy reports a motion
    beyond the robot's limits. This is :func:`mental_tracking_trips` of one run.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(tracker, MentalTracker):
        raise TypeError(f"tracker must implement MentalTracker, got {type(tracker).__name__}")
    return mental_tracking_trips(
        [tracker], scene, [rng], params=params, camera=camera, odometry=odometry,
        steps_per_location=steps_per_location, vision=vision, range_gate=range_gate,
        loops=loops, locomotion=locomotion, choice_steps=choice_steps,
    )[0]


def mental_tracking_trips(
    trackers: Sequence[MentalTracker],
    scene: Scene,
    rngs: Sequence[np.random.Generator],
    *,
    params: RobotParams | None = None,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
    steps_per_location: int = 15,
    vision: Any = False,
    range_gate: float | None = 0.25,
    loops: int = 1,
    locomotion: Any = None,
    choice_steps: Any = None,
) -> tuple[TripResult, ...]:
    """Run a batch of test trips round the cups, all stepped at once: one per run.

    Run ``i`` is the trip of ``trackers[i]`` with the noise of ``rngs[i]``;
    its result is exactly (bit for bit) that of
    ``mental_tracking_trip(trackers[i], scene, rngs[i], ...)``, whatever the
    other runs of the batch.

    Parameters
    ----------
    trackers : sequence of MentalTracker
        One tracker per run (distinct objects: each keeps its own run's
        state), at least one.
    scene : Scene
        Cups and test locations (any number of cups).
    rngs : sequence of numpy.random.Generator
        One source of camera and actuation noise per run, as many as
        ``trackers`` (distinct generators).
    params, camera, odometry, steps_per_location, vision, range_gate, loops, locomotion, \
choice_steps
        As for :func:`mental_tracking_trip`, shared by every run.

    Returns
    -------
    tuple of TripResult
        One per run, in the order of ``trackers``.

    Raises
    ------
    ValueError, TypeError
        As :func:`mental_tracking_trip`, naming the run (its index in the
        batch) when the batch holds more than one; and for ``trackers`` and
        ``rngs`` of different lengths, empty, or holding the same generator
        twice.

    Notes
    -----
    The loop is :func:`mental_tracking_trip`'s with the runs side by side:
    at every step each run's actuation noise is drawn from its own generator,
    each tracker steps on its own run and every step it returns is checked
    (:func:`check_tracker_step`); then one call of the model's ``f`` moves
    every robot, the states stacked in an array of shape (runs, 6). ``f`` is
    elementwise over its leading axes, so row ``i`` is the state a single
    run's call gives. The noise of run ``i`` is drawn in the same order as
    alone, so no run's draws depend on another's.
    """
    trackers = list(trackers) if isinstance(trackers, (list, tuple)) else trackers
    rngs = list(rngs) if isinstance(rngs, (list, tuple)) else rngs
    if not isinstance(trackers, list) or not trackers:
        raise TypeError(f"trackers must be a non-empty list or tuple of trackers, got "
                        f"{trackers!r:.80}")
    if not isinstance(rngs, list) or len(rngs) != len(trackers):
        raise TypeError(f"rngs must be a list or tuple of {len(trackers)} generators (one per "
                        f"tracker), got {rngs!r:.80}")
    runs = len(trackers)
    where = (lambda i: "") if runs == 1 else (lambda i: f" (run {i} of the batch)")
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
    for i, (tracker, rng) in enumerate(zip(trackers, rngs, strict=True)):
        name = "rng" if runs == 1 else f"rngs[{i}]"
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"{name} must be a numpy.random.Generator, got {type(rng).__name__}")
        name = "tracker" if runs == 1 else f"trackers[{i}]"
        if not isinstance(tracker, MentalTracker):
            raise TypeError(f"{name} must implement MentalTracker, got {type(tracker).__name__}")
        if not isinstance(tracker.abilities, Abilities):
            raise TypeError(f"{name}.abilities must be an Abilities, got "
                            f"{tracker.abilities!r:.80}")
    if len({id(r) for r in rngs}) != runs:
        raise ValueError("rngs must be distinct generators: a generator shared by two runs "
                         "would make each run depend on the other")
    if len({id(t) for t in trackers}) != runs:
        raise ValueError("trackers must be distinct objects, one per run")
    if camera is not None and not isinstance(camera, Camera):
        raise TypeError(f"camera must be a Camera or None, got {type(camera).__name__}")
    if odometry is not None and not isinstance(odometry, Odometry):
        raise TypeError(f"odometry must be an Odometry or None, got {type(odometry).__name__}")
    if range_gate is not None:
        check_positive("range_gate", range_gate)
    steps = check_int("steps_per_location", steps_per_location, minimum=1)
    n_loops = check_int("loops", loops, minimum=1)
    model = scene.robot_model(params)
    if locomotion is None:
        locomotion = np.tile(scene.circle_locomotion(steps, model.dt, model.params), (n_loops, 1))
    else:
        if n_loops != 1:
            raise ValueError(f"loops must be 1 with a locomotion of its own, got {n_loops}")
        locomotion = check_array("locomotion", locomotion, last=(2,), ndim=2)
        p = model.params
        if len(locomotion) < 1 or (np.abs(locomotion[:, 0]) > p.v_max).any() or (
                np.abs(locomotion[:, 1]) > p.omega_max).any():
            raise ValueError(f"locomotion must be N >= 1 commands within |v| <= v_max = "
                             f"{p.v_max:g} m/s and |omega| <= omega_max = {p.omega_max:g} rad/s")
    n_steps = len(locomotion)
    if isinstance(vision, (bool, np.bool_)):
        see = np.full(n_steps, bool(vision))
    else:
        see = np.asarray(vision)
        if see.dtype != np.bool_ or see.shape != (n_steps,):
            raise TypeError(f"vision must be a bool or a bool array of shape ({n_steps},), got "
                            f"{vision!r:.80}")
    if choice_steps is None:
        location_steps = np.arange(0, n_steps, steps)
    else:
        location_steps = np.asarray(choice_steps)
        if location_steps.ndim != 1 or not np.issubdtype(location_steps.dtype, np.integer) or (
                location_steps.size and (location_steps.min() < 0
                                         or location_steps.max() > n_steps)):
            raise ValueError(f"choice_steps must be integer steps in [0, {n_steps}], got "
                             f"{choice_steps!r:.80}")
    camera = camera or Camera(model, scene.cup_radius)
    if not np.array_equal(camera.model.landmarks, model.landmarks):
        raise ValueError("camera must look at the scene's cups (camera.model.landmarks differ "
                         "from scene.cups)")
    odometry = odometry or Odometry()
    names = [str(t.name) for t in trackers]
    for i, tracker in enumerate(trackers):
        built_for = tracker_dt(tracker)
        if built_for is not None and not math.isclose(built_for, model.dt, rel_tol=1e-9):
            raise ValueError(
                f"tracker {names[i]!r}{where(i)} was built for dt={built_for:g} s, but the trip "
                f"steps the robot with dt={model.dt:g} s (params.dt): build it with the trip's "
                "RobotParams"
            )
    self_produced = [bool(t.abilities.self_locomotion) for t in trackers]
    turret_free = [bool(t.abilities.body_rotation) for t in trackers]
    m = scene.n_cups

    x = np.stack([scene.start_state()] * runs)  # (runs, 6): row i is run i's robot
    obs = [label_initial(camera.observe(x[i], rng), model.bearing(x[i]))
           for i, rng in enumerate(rngs)]
    state = [t.reset(o, x[i, [TURRET, PAN]], scene.target)
             for i, (t, o) in enumerate(zip(trackers, obs, strict=True))]

    states, beliefs, rates, ok, infos = [x], [[o.bearing for o in obs]], [], [], []
    observation: list[LabelledObservation | None] = [None] * runs
    for n, u_m in enumerate(locomotion):
        moves = [odometry.move(u_m, s, rng) for s, rng in zip(self_produced, rngs, strict=True)]
        outs = [t.step(st, mv.efference_copy, ob)
                for t, st, mv, ob in zip(trackers, state, moves, observation, strict=True)]
        for i, out in enumerate(outs):
            problem = _step_problem(out, m, turret_free[i])
            if problem is not None:
                kind, text = problem
                raise kind(f"tracker {names[i]!r}{where(i)} at step {n} of the trip (from "
                           f"location {n // steps}): {text}")
        u = np.zeros((runs, 5))  # row i: run i's (v, omega, turret rate, pan rate, 0)
        for i, (mv, out) in enumerate(zip(moves, outs, strict=True)):
            u[i, :2] = mv.executed
            u[i, 2:4] = out.joint_rates
        x = model.f(x, u)
        if see[n]:
            for i, (out, rng) in enumerate(zip(outs, rngs, strict=True)):
                predicted = LabelledObservation(out.belief, obs[i].range, obs[i].elevation,
                                                obs[i].visible)
                obs[i] = associate(camera.observe(x[i], rng), predicted, range_gate=range_gate)
            observation = list(obs)
        else:
            observation = [None] * runs
        state = [out.state for out in outs]
        states.append(x)
        beliefs.append([out.belief for out in outs])
        rates.append([out.gaze_rate for out in outs])
        ok.append([out.ok for out in outs])
        infos.append([out.info for out in outs])

    states_arr = np.stack(states, axis=1)  # (runs, N + 1, 6)
    view = model.bearing(states_arr[:, location_steps])
    return tuple(
        TripResult(
            states=states_arr[i],
            beliefs=np.stack([b[i] for b in beliefs]),
            gaze_rates=np.array([r[i] for r in rates], dtype=float).reshape(-1),
            ok=np.array([k[i] for k in ok], dtype=bool).reshape(-1),
            location_steps=location_steps,
            view=view[i],
            chosen=np.argmin(np.abs(view[i]), axis=-1),
            info=tuple(step[i] for step in infos),
        )
        for i in range(runs)
    )
