"""The three-cups test trip: mental tracking while being moved (or moving) round the cups.

This is the closed loop of the experiment, kept short so that it can be read
at a glance. At location 0 the robot sees the cups and has the target labelled;
then it is driven once round the circle of test locations (by an external agent
in stages 1-2, by itself in stage 3). Without vision, the head follows the
tracker's gaze commands only. At every location the robot *chooses* the cup
nearest the centre of its real field of view (smallest ``|bearing|`` given the
real head angles), which is what the paper's figures 6 and 7 plot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mentaltrack.dynamics import PAN, TURRET, RobotParams
from mentaltrack.dynamics._validation import check_int
from mentaltrack.sensors import Camera, LabelledObservation, Odometry, associate, label_initial
from mentaltrack.tasks.scene import ThreeCupsScene
from mentaltrack.trackers.base import MentalTracker

__all__ = ["TripResult", "mental_tracking_trip"]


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
        Step index at which each test location is reached.
    view : numpy.ndarray, shape (n_locations, m)
        True bearing of every cup in the real field of view at each location,
        rad (positive to the right): the paper's figures 6 and 7.
    chosen : numpy.ndarray of int, shape (n_locations,)
        Cup chosen at each location: ``argmin |view|``.
    """

    states: np.ndarray
    beliefs: np.ndarray
    gaze_rates: np.ndarray
    ok: np.ndarray
    location_steps: np.ndarray
    view: np.ndarray
    chosen: np.ndarray


def mental_tracking_trip(
    tracker: MentalTracker,
    scene: ThreeCupsScene,
    rng: np.random.Generator,
    *,
    params: RobotParams | None = None,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
    steps_per_location: int = 15,
    vision: bool = False,
    range_gate: float | None = 0.25,
) -> TripResult:
    """Run one three-cups trip with a mental tracker.

    Parameters
    ----------
    tracker : MentalTracker
        The tracker; its ``abilities`` say whether the locomotion is
        self-produced (an efference copy reaches it) or passive.
    scene : ThreeCupsScene
        Cups and test locations.
    rng : numpy.random.Generator
        Source of camera and actuation noise.
    params : RobotParams, optional
        Robot parameters (default ``RobotParams()``).
    camera : Camera, optional
        The camera (default: the scene's cups with default noise).
    odometry : Odometry, optional
        Actuation noise model (default ``Odometry()``).
    steps_per_location : int
        Control steps between consecutive locations.
    vision : bool
        Whether the camera stays on during the move (visual tracking); the
        paper's test is without (``False``).
    range_gate : float or None
        With vision, the largest range error, m, at which a detection may
        continue a cup's track (:func:`mentaltrack.sensors.associate`): at a
        crossover two cups share a bearing but not a range, so without it
        identities can swap. ``None`` associates on bearings alone.

    Returns
    -------
    TripResult
    """
    if not isinstance(scene, ThreeCupsScene):
        raise TypeError(f"scene must be a ThreeCupsScene, got {type(scene).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(tracker, MentalTracker):
        raise TypeError(f"tracker must implement MentalTracker, got {type(tracker).__name__}")
    steps = check_int("steps_per_location", steps_per_location, minimum=1)
    model = scene.robot_model(params)
    camera = camera or Camera(model, scene.cup_radius)
    odometry = odometry or Odometry()
    self_produced = bool(tracker.abilities.self_locomotion)

    x = scene.start_state()
    obs = label_initial(camera.observe(x, rng), model.bearing(x))
    state = tracker.reset(obs, x[[TURRET, PAN]], scene.target)
    locomotion = scene.circle_locomotion(steps, model.dt, model.params)

    states, beliefs, rates, ok = [x], [obs.bearing], [], []
    observation: LabelledObservation | None = None
    for u_m in locomotion:
        move = odometry.move(u_m, self_produced, rng)
        out = tracker.step(state, move.efference_copy, observation)
        x = model.f(x, np.concatenate([move.executed, out.joint_rates, [0.0]]))
        if vision:
            predicted = LabelledObservation(out.belief, obs.range, obs.elevation, obs.visible)
            obs = associate(camera.observe(x, rng), predicted, range_gate=range_gate)
            observation = obs
        state = out.state
        states.append(x)
        beliefs.append(out.belief)
        rates.append(out.gaze_rate)
        ok.append(out.ok)

    states_arr = np.stack(states)
    location_steps = np.arange(scene.n_locations) * steps
    view = model.bearing(states_arr[location_steps])
    return TripResult(
        states=states_arr,
        beliefs=np.stack(beliefs),
        gaze_rates=np.asarray(rates, dtype=float),
        ok=np.asarray(ok, dtype=bool),
        location_steps=location_steps,
        view=view,
        chosen=np.argmin(np.abs(view), axis=-1),
    )
