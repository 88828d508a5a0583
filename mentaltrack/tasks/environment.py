"""The three-cups trip as a gymnasium environment, and any mental tracker as its policy.

:class:`ThreeCupsEnv` is :func:`mentaltrack.tasks.mental_tracking_trip` turned
inside out: the environment is the world (the robot driven round the circle,
the camera, the odometry, the robot's visual tracking of the cups' identities)
and the agent only turns the gaze. It is registered with gymnasium as
``mentaltrack/ThreeCups-v0`` when :mod:`mentaltrack.tasks` is imported and
gymnasium is installed (the ``rl`` extra)::

    import gymnasium
    import mentaltrack.tasks  # registers the environment

    env = gymnasium.make("mentaltrack/ThreeCups-v0", stage=3, vision=False)

**Timing** (that of the trip and of :class:`~mentaltrack.trackers.MentalTracker`).
The observation of step ``n`` holds the labelled frame ``y[n]`` (with vision;
at reset the labelled first frame, always), the efference copy of the
locomotion ``u_m[n]`` about to be executed (zeros when the robot is carried)
and the head's joint angles; the action is the gaze rate ``u_v[n]``, executed
with ``u_m[n]`` (plus the odometry's actuation noise). The reward is minus the
target's absolute true bearing after the step, rad. When the robot arrives at
a test location ``k`` (after ``k * steps_per_location`` steps; location 0 at
reset) ``info["location"]`` is ``k`` and ``info["chosen"]`` the cup nearest the
centre of the real field of view, the choice of the paper's figures 5-7. The
episode ends back at the start, after ``n_locations * steps_per_location``
steps.

The random draws (camera, odometry) come from the environment's
``np_random`` in the order the trip draws them from its generator, so
:func:`run_policy` with a :class:`TrackerPolicy` on ``reset(seed=s)`` gives the
choices of ``mental_tracking_trip(tracker, scene, np.random.default_rng(s))``,
exactly, without vision. With vision the environment labels each frame by
the cups' true bearings and ranges (:func:`~mentaltrack.sensors.associate`
against the noise-free sensation: the identities a perfect visual tracker
keeps), where the trip associates against the tracker's belief: the two agree
wherever the tracker's belief is good enough for the association, and an agent
is never handed swapped identities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from mentaltrack.dynamics import PAN, STAGE_NUMBERS, TURRET, Abilities, RobotParams
from mentaltrack.dynamics import stage as paper_stage
from mentaltrack.dynamics._validation import check_array, check_int, check_positive
from mentaltrack.sensors import Camera, LabelledObservation, Odometry, associate, label_initial
from mentaltrack.tasks.config import LOCOMOTION_MODES
from mentaltrack.tasks.scene import ThreeCupsScene
from mentaltrack.trackers.base import MentalTracker
from mentaltrack.trackers.servo import max_gaze_rate

__all__ = ["ENV_ID", "ThreeCupsEnv", "TrackerPolicy", "Episode", "run_policy"]

#: The id under which :class:`ThreeCupsEnv` is registered with gymnasium.
ENV_ID = "mentaltrack/ThreeCups-v0"

# One observation of the Dict space: arrays, and ``"frame"`` a NumPy integer.
_Observation = dict[str, np.ndarray | np.int64]


class ThreeCupsEnv(gymnasium.Env):
    """The paper's test trip round the three cups, the gaze rate as the action.

    Parameters
    ----------
    stage : int
        Developmental stage 1, 2 or 3 (:func:`mentaltrack.dynamics.stage`):
        which joints serve the gaze, and whether the robot moves itself.
    vision : bool
        Whether the camera stays on during the move (the paper's test is
        without: ``False``).
    locomotion : {"paper", "active", "passive"}
        Who produces the locomotion: the stage decides (``"paper"``), the robot
        itself (an efference copy in every stage) or an external agent (none).
    steps_per_location : int
        Control steps between consecutive test locations.
    scene : ThreeCupsScene, optional
        Cups and test locations (default ``ThreeCupsScene()``).
    params : RobotParams, optional
        The robot (default ``RobotParams()``).
    camera : Camera, optional
        The camera (default: the scene's cups with default noise).
    odometry : Odometry, optional
        Actuation noise of the locomotion (default ``Odometry()``).
    body_share : float
        The turret's share of the gaze rate when the body serves the gaze.
    range_gate : float or None
        With vision, the range gate of the association
        (:func:`mentaltrack.sensors.associate`), m.

    Attributes
    ----------
    abilities : Abilities
        The stage's abilities under ``locomotion``.
    action_space : gymnasium.spaces.Box
        Shape (1,): the gaze rate ``u_v``, rad/s, within what the stage's
        synergy realises without saturating a joint; actions beyond are
        clipped to it.
    observation_space : gymnasium.spaces.Dict
        ``"bearing"``, ``"range"``, ``"elevation"`` (shape (m,), rad, m, rad)
        and ``"visible"`` (MultiBinary m) of the labelled frame, zeros when
        there is none; ``"frame"`` (Discrete 2) 1 when a frame came (at reset,
        and every step with vision); ``"efference_copy"`` (shape (2,), m/s
        and rad/s, zeros when carried); ``"joints"`` (turret and pan, rad).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        stage: int = 3,
        vision: bool = False,
        locomotion: str = "paper",
        steps_per_location: int = 15,
        *,
        scene: ThreeCupsScene | None = None,
        params: RobotParams | None = None,
        camera: Camera | None = None,
        odometry: Odometry | None = None,
        body_share: float = 0.5,
        range_gate: float | None = 0.25,
    ) -> None:
        if not isinstance(vision, (bool, np.bool_)):
            raise TypeError(f"vision must be a bool, got {vision!r}")
        if locomotion not in LOCOMOTION_MODES:
            raise ValueError(f"locomotion must be one of {LOCOMOTION_MODES}, got {locomotion!r}")
        self.scene = ThreeCupsScene() if scene is None else scene
        if not isinstance(self.scene, ThreeCupsScene):
            raise TypeError(f"scene must be a ThreeCupsScene, got {type(self.scene).__name__}")
        self.params = RobotParams() if params is None else params
        if not isinstance(self.params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(self.params).__name__}")
        self.steps_per_location = check_int("steps_per_location", steps_per_location, minimum=1)
        self.model = self.scene.robot_model(self.params)
        self.camera = Camera(self.model, self.scene.cup_radius) if camera is None else camera
        if not isinstance(self.camera, Camera) or self.camera.model.params != self.params:
            raise TypeError(f"camera must be a Camera of this robot, got {self.camera!r:.200}")
        self.odometry = Odometry() if odometry is None else odometry
        if not isinstance(self.odometry, Odometry):
            raise TypeError(f"odometry must be an Odometry, got {type(self.odometry).__name__}")
        self.range_gate = None if range_gate is None else check_positive("range_gate", range_gate)
        number = check_int("stage", stage)
        if number not in STAGE_NUMBERS:
            raise ValueError(f"stage must be one of {STAGE_NUMBERS}, got {number}")
        base = paper_stage(number, body_share=body_share)
        self_produced = base.self_locomotion if locomotion == "paper" else locomotion == "active"
        self.abilities = Abilities(base.body_rotation, self_produced, base.body_share, base.name)
        self.vision = bool(vision)
        self.locomotion = locomotion
        # checked against the rate limits here, once
        self._commands = self.scene.circle_locomotion(self.steps_per_location, self.params.dt,
                                                      self.params)

        m = self.model.n_landmarks
        u_max = max_gaze_rate(self.abilities, self.params)
        lim = self.params
        self.action_space: spaces.Box = spaces.Box(-u_max, u_max, shape=(1,), dtype=np.float64)
        self.observation_space = spaces.Dict({
            "bearing": spaces.Box(-math.pi, math.pi, shape=(m,), dtype=np.float64),
            "range": spaces.Box(0.0, np.inf, shape=(m,), dtype=np.float64),
            "elevation": spaces.Box(-math.pi, math.pi, shape=(m,), dtype=np.float64),
            "visible": spaces.MultiBinary(m),
            "frame": spaces.Discrete(2),
            "efference_copy": spaces.Box(np.array([-lim.v_max, -lim.omega_max]),
                                         np.array([lim.v_max, lim.omega_max]), dtype=np.float64),
            "joints": spaces.Box(np.array([lim.turret_limits[0], lim.pan_limits[0]]),
                                 np.array([lim.turret_limits[1], lim.pan_limits[1]]),
                                 dtype=np.float64),
        })
        self._m = m
        # the trip so far: robot state, steps done, the coming move
        self._x: np.ndarray | None = None
        self._n = 0
        self._move: Any = None

    @property
    def n_steps(self) -> int:
        """Steps of one episode, ``n_locations * steps_per_location``."""
        return int(self._commands.shape[0])

    @property
    def target(self) -> int:
        """Slot of the target cup."""
        return int(self.scene.target)

    # ------------------------------------------------------------ the API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[_Observation, dict[str, Any]]:
        """Put the robot at location 0 with the target centred, and label the first frame.

        Parameters
        ----------
        seed : int, optional
            Seeds the environment's ``np_random`` (gymnasium's convention).
        options : dict, optional
            Not used; must be empty or None.

        Returns
        -------
        observation : dict
            The labelled first frame, the efference copy of the first move, the
            joints.
        info : dict
            ``"location"`` 0, ``"chosen"`` the choice at location 0,
            ``"target"`` the target's slot.
        """
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options must be empty: ThreeCupsEnv takes none, got {options!r}")
        x = self.scene.start_state()
        frame = label_initial(self.camera.observe(x, self.np_random), self.model.bearing(x))
        self._x, self._n = x, 0
        self._move = self._next_move()
        info = {"location": 0, "chosen": self._chosen(x), "target": self.target}
        return self._observation(frame), info

    def step(
        self, action: Any
    ) -> tuple[_Observation, float, bool, bool, dict[str, Any]]:
        """Execute the gaze rate with the locomotion, and observe.

        Parameters
        ----------
        action : array_like, shape (1,)
            The gaze rate ``u_v``, rad/s (clipped to ``action_space``),
            split over turret and pan by the stage's synergy.

        Returns
        -------
        observation : dict
            See ``observation_space``.
        reward : float
            Minus the target's absolute bearing after the step, rad.
        terminated : bool
            True after the last step (back at the start).
        truncated : bool
            Always False.
        info : dict
            ``"step"``; at a test location also ``"location"`` and ``"chosen"``.
        """
        if self._x is None or self._n >= self.n_steps:
            raise RuntimeError("call reset() before step(), and again after the episode ends")
        a = check_array("action", action).reshape(-1)
        if a.shape != (1,):
            raise ValueError(f"action must have shape (1,), got shape {np.shape(action)}")
        u_v = float(np.clip(a[0], self.action_space.low[0], self.action_space.high[0]))
        rates = self.abilities.joint_rates(u_v)
        x = self.model.f(self._x, np.concatenate([self._move.executed, rates, [0.0]]))
        self._x, self._n = x, self._n + 1
        frame = None
        if self.vision:
            frame = associate(self.camera.observe(x, self.np_random), self._truth(x),
                              range_gate=self.range_gate)
        terminated = self._n == self.n_steps
        if not terminated:
            self._move = self._next_move()
        info: dict[str, Any] = {"step": self._n}
        k, rest = divmod(self._n, self.steps_per_location)
        if rest == 0 and k < self.scene.n_locations:
            info["location"], info["chosen"] = k, self._chosen(x)
        reward = -abs(float(self.model.bearing(x)[self.target]))
        obs = self._observation(frame, moving=not terminated)
        return obs, reward, terminated, False, info

    # ------------------------------------------------------------ helpers
    def _next_move(self) -> Any:
        u_m = self._commands[self._n]
        return self.odometry.move(u_m, bool(self.abilities.self_locomotion), self.np_random)

    def _chosen(self, x: np.ndarray) -> int:
        return int(np.argmin(np.abs(self.model.bearing(x))))

    def _truth(self, x: np.ndarray) -> LabelledObservation:
        """The noise-free sensation of every cup, against which a frame is labelled."""
        m = self._m
        y = self.model.g(x)
        return LabelledObservation(y[:m], y[m : 2 * m], y[2 * m :], np.ones(m, dtype=bool))

    def _observation(self, frame: LabelledObservation | None, moving: bool = True
                     ) -> _Observation:
        if self._x is None:
            raise RuntimeError("call reset() before asking for an observation")
        m = self._m
        zeros = np.zeros(m)
        ec = self._move.efference_copy if moving else None
        return {
            "bearing": zeros if frame is None else np.array(frame.bearing, dtype=float),
            "range": zeros if frame is None else np.array(frame.range, dtype=float),
            "elevation": zeros if frame is None else np.array(frame.elevation, dtype=float),
            "visible": np.zeros(m, np.int8) if frame is None else frame.visible.astype(np.int8),
            "frame": np.int64(frame is not None),
            "efference_copy": np.zeros(2) if ec is None else np.array(ec, dtype=float),
            "joints": np.array(self._x[[TURRET, PAN]], dtype=float),
        }


# ---------------------------------------------------------------- the policy
@dataclass(frozen=True)
class TrackerPolicy:
    """Any :class:`~mentaltrack.trackers.MentalTracker` as a policy of :class:`ThreeCupsEnv`.

    Parameters
    ----------
    tracker : MentalTracker
        The tracker; its ``abilities`` decide whether the efference copy of
        the observation reaches it (as in the trip) and should be the
        environment's.
    target : int
        Slot of the target cup (the environment's ``target``).

    Notes
    -----
    :meth:`predict` has stable-baselines3's signature and, like its recurrent
    policies, returns its memory instead of keeping it: the tracker's state.
    The action is the tracker's gaze rate; the environment splits it by the
    stage's synergy, which is the split of the learned, EKF and servo trackers
    (the MPC tracker chooses its own split, so its trips differ).
    """

    tracker: MentalTracker
    target: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.tracker, MentalTracker):
            raise TypeError(
                f"tracker must implement MentalTracker, got {type(self.tracker).__name__}"
            )
        object.__setattr__(self, "target", check_int("target", self.target, minimum=0))

    def predict(
        self,
        observation: dict[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The gaze rate for an observation of :class:`ThreeCupsEnv`.

        Parameters
        ----------
        observation : dict
            From ``reset`` or ``step``.
        state : object, optional
            The tracker's state returned by the previous call; ``None`` (or
            ``episode_start`` true) starts a trip: the tracker is reset on the
            observation's labelled first frame.
        episode_start : bool or array_like of bool, optional
            stable-baselines3's flag of a new episode.
        deterministic : bool
            Ignored (the trackers are deterministic).

        Returns
        -------
        action : numpy.ndarray, shape (1,)
            The gaze rate, rad/s.
        state : object
            The tracker's new state, for the next call.
        """
        if not isinstance(observation, dict):
            raise TypeError(f"observation must be a dict, got {type(observation).__name__}")
        frame = _frame(observation)
        joints = np.asarray(observation["joints"], dtype=float)
        step_frame = frame
        if state is None or bool(np.any(episode_start)):
            if frame is None:
                raise ValueError("observation must hold the labelled first frame to start a trip")
            state = self.tracker.reset(frame, joints, self.target)
            step_frame = None  # the first frame initialises the tracker; the trip steps blind
        ec = None
        if self.tracker.abilities.self_locomotion:
            ec = np.asarray(observation["efference_copy"], dtype=float)
        out = self.tracker.step(state, ec, step_frame)
        return np.array([out.gaze_rate], dtype=float), out.state


def _frame(observation: dict[str, Any]) -> LabelledObservation | None:
    """The labelled frame of an observation, or None when none came."""
    if not int(observation["frame"]):
        return None
    return LabelledObservation(
        np.asarray(observation["bearing"], dtype=float),
        np.asarray(observation["range"], dtype=float),
        np.asarray(observation["elevation"], dtype=float),
        np.asarray(observation["visible"]).astype(bool),
    )


@dataclass(frozen=True)
class Episode:
    """One episode of :func:`run_policy`.

    Attributes
    ----------
    chosen : numpy.ndarray of int, shape (n_locations,)
        Cup chosen at each test location (``info["chosen"]``).
    rewards : numpy.ndarray, shape (N,)
        Reward of every step, rad.
    gaze_rates : numpy.ndarray, shape (N,)
        Action of every step, rad/s.
    """

    chosen: np.ndarray
    rewards: np.ndarray
    gaze_rates: np.ndarray


def run_policy(env: gymnasium.Env, policy: Any, seed: int | None = None) -> Episode:
    """Run one episode of ``env`` under ``policy`` (a :class:`TrackerPolicy`, an SB3 model...).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`ThreeCupsEnv`, possibly wrapped (``gymnasium.make``).
    policy : object
        Anything with stable-baselines3's ``predict(observation, state,
        episode_start, deterministic) -> (action, state)``.
    seed : int, optional
        Passed to ``env.reset``.

    Returns
    -------
    Episode
    """
    if not isinstance(env, gymnasium.Env):
        raise TypeError(f"env must be a gymnasium.Env, got {type(env).__name__}")
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy must have a predict method, got {type(policy).__name__}")
    obs, info = env.reset(seed=seed)
    chosen, rewards, rates = [info["chosen"]], [], []
    state, start, done = None, True, False
    while not done:
        action, state = policy.predict(obs, state=state, episode_start=start,
                                       deterministic=True)
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        rates.append(float(np.asarray(action).reshape(-1)[0]))
        if "chosen" in info:
            chosen.append(info["chosen"])
        done = terminated or truncated
    return Episode(np.array(chosen, dtype=int), np.array(rewards), np.array(rates))
