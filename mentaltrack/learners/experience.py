"""Training experience: locomotion round the cups while the target is tracked.

The paper trains its networks on "experience at self-locomotion with visual
tracking" (section 3.1). Here the experience of one *run* is ``n_episodes``
episodes of ``n_steps`` control steps, all simulated on the explicit model
(:class:`mentaltrack.dynamics.RobotModel`), batched over episodes and runs:

Locomotion
    Each episode drives round the cups on a circle about their centre, of a
    radius drawn uniformly from ``radius_range`` (an annulus that contains the
    test circle), starting at a uniformly drawn angle with the base heading
    along the circle (counter-clockwise tangent) and the turret a quarter turn
    to the left, as in the test. The tangential speed ``s`` is an
    Ornstein--Uhlenbeck process (zero mean, stationary standard deviation
    ``speed_std``, time constant ``speed_tau``), clipped to the speed limits,
    and ``u_m = (s, s / radius)``: smooth, random, both directions equally
    likely (``v`` and ``omega`` have zero mean), and exactly on the circle up
    to the actuation noise of :class:`mentaltrack.sensors.Odometry`. The
    stage decides who produces it: an efference copy of ``u_m`` reaches the
    networks only when :attr:`Abilities.self_locomotion` (stage 3); otherwise
    their locomotion input is zero.

Visual tracking
    The gaze follows the target with :class:`mentaltrack.controllers.GazeServo`
    (gain ``servo_gain``; with the efference copy's feed-forward when the
    locomotion is self-produced), plus white exploration noise of standard
    deviation ``explore_std`` on the gaze command, so that the forward model
    sees the command's effect apart from the target's motion. The command is
    clipped to what the stage's synergy can realise and split over turret and
    pan by :meth:`Abilities.joint_rates`.

Sensation
    ``y`` is the three cups' bearings *labelled by data association*, slot
    order = cup identity: a cup seen this frame (inside the field of view and
    not hidden, :meth:`mentaltrack.sensors.Camera.visible`) carries its noisy
    camera bearing, a hidden cup its predicted bearing and ``visible = False``.
    The prediction used for the association is the noise-free model bearing:
    the robot's tracking module keeps the cups' identities through crossings
    (as the paper's hardware tracker does), which is exactly
    ``associate(camera.observe(x), predicted=g(x))`` without ever swapping two
    cups (a test checks the equivalence). Ranges are not given to the networks.

Randomness
    Every draw of a run comes from its own stream
    (``SeedSequence(entropy, spawn_key + (0,))`` of the run's seed), drawn
    before the simulation in a fixed order, and the simulation is elementwise
    across runs: a run's experience is bit-identical whether it is generated
    alone or in any batch. Runs with the same seed but different abilities
    share their locomotion, noise and starting points (common random numbers),
    so stages differ only by what the stage changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.controllers import GazeServo
from mentaltrack.dynamics import (
    PAN,
    PX,
    PY,
    THETA,
    TURRET,
    Abilities,
    RobotModel,
    stage,
    wrap_angle,
)
from mentaltrack.dynamics._validation import (
    check_finite_scalar,
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
)
from mentaltrack.sensors import Camera, Odometry

__all__ = ["ExperienceConfig", "Experience", "generate_experience", "as_seed_sequences",
           "derived_seed", "gaze_limits"]

_TWO_PI = 2.0 * math.pi




def derived_seed(seed: np.random.SeedSequence, purpose: int) -> np.random.SeedSequence:
    """A child stream of a run's seed, the same every time it is asked for.

    Parameters
    ----------
    seed : numpy.random.SeedSequence
        The run's seed.
    purpose : int
        Which stream (>= 0): 0 experience, 1 forward-model weights, 2
        inverse-model weights, 3 forward-model minibatches, 4 inverse-model
        minibatches.

    Returns
    -------
    numpy.random.SeedSequence
        ``SeedSequence(seed.entropy, spawn_key=seed.spawn_key + (purpose,))``;
        unlike :meth:`SeedSequence.spawn` this does not change ``seed``.
    """
    if not isinstance(seed, np.random.SeedSequence):
        raise TypeError(f"seed must be a numpy.random.SeedSequence, got {type(seed).__name__}")
    purpose = check_int("purpose", purpose, minimum=0)
    return np.random.SeedSequence(
        seed.entropy, spawn_key=tuple(seed.spawn_key) + (purpose,), pool_size=seed.pool_size
    )


def as_seed_sequences(seeds: Any) -> tuple[np.random.SeedSequence, ...]:
    """Normalise run seeds to a tuple of ``SeedSequence``.

    Parameters
    ----------
    seeds : int, numpy.random.SeedSequence, or sequence of those
        One seed per run (an int ``s`` means ``SeedSequence(s)``).

    Returns
    -------
    tuple of numpy.random.SeedSequence
    """
    if isinstance(seeds, (int, np.integer, np.random.SeedSequence)) and not isinstance(
        seeds, bool
    ):
        seeds = [seeds]
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, (Sequence, np.ndarray, range)):
        raise TypeError(
            f"seeds must be an int, a SeedSequence or a sequence of them, got {seeds!r}"
        )
    out = []
    for i, s in enumerate(seeds):
        if isinstance(s, np.random.SeedSequence):
            out.append(s)
        else:
            out.append(np.random.SeedSequence(check_int(f"seeds[{i}]", s, minimum=0)))
    if not out:
        raise ValueError("seeds must name at least one run, got an empty sequence")
    return tuple(out)


def _as_abilities(abilities: Any, n: int) -> tuple[Abilities, ...]:
    def one(a: Any, where: str) -> Abilities:
        if isinstance(a, Abilities):
            return a
        if isinstance(a, (int, np.integer)) and not isinstance(a, bool):
            return stage(int(a))
        raise TypeError(f"{where} must be an Abilities or a stage number, got {a!r}")

    if isinstance(abilities, (Abilities, int, np.integer)) and not isinstance(abilities, bool):
        return (one(abilities, "abilities"),) * n
    if isinstance(abilities, (str, bytes)) or not isinstance(abilities, Sequence):
        raise TypeError(f"abilities must be an Abilities, a stage number or a sequence, got "
                        f"{abilities!r}")
    out = tuple(one(a, f"abilities[{i}]") for i, a in enumerate(abilities))
    if len(out) != n:
        raise ValueError(f"abilities must give one entry per seed ({n}), got {len(out)}")
    return out


@dataclass(frozen=True)
class ExperienceConfig:
    """How the training experience is generated (see the module docstring).

    Parameters
    ----------
    n_episodes : int
        Episodes per run (>= 1).
    n_steps : int
        Control steps per episode (>= 2).
    radius_range : tuple of float
        ``(low, high)`` radii of the circles driven round the cups' centre, m;
        ``0 < low <= high``. The default contains the test circle (1.5 m).
    speed_std : float
        Stationary standard deviation of the tangential speed, m/s (>= 0).
        The default makes the test speed of ``steps_per_location = 15`` (0.31
        m/s) about one standard deviation and the fastest legal trip (0.47
        m/s at 10 steps per location) within two.
    speed_tau : float
        Time constant of the speed's Ornstein--Uhlenbeck process, s (> 0).
    explore_std : float
        Standard deviation of the white exploration noise on the gaze
        command, rad/s (>= 0). It spreads the target over a few degrees of
        the view, so that the camera noise (0.2 deg) is small against the
        spread of every input.
    servo_gain : float
        Gain of the visual-tracking servo, in (0, 1].
    target : int
        Slot of the target cup, tracked during the experience.

    Notes
    -----
    The defaults give 32 000 steps per run (64 episodes of 50 s, each a little
    more than once round the circle at the typical speed), of which about two
    thirds see all three cups in this and the next frame and train the forward
    model (the rest are crossings, where one cup hides another). Many short
    episodes simulate faster than few long ones (the batch is wider, the loop
    shorter).
    """

    n_episodes: int = 64
    n_steps: int = 500
    radius_range: tuple[float, float] = (1.2, 1.8)
    speed_std: float = 0.25
    speed_tau: float = 3.0
    explore_std: float = 0.3
    servo_gain: float = 0.5
    target: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_episodes", check_int("n_episodes", self.n_episodes, minimum=1))
        object.__setattr__(self, "n_steps", check_int("n_steps", self.n_steps, minimum=2))
        object.__setattr__(self, "radius_range", check_radius_range(self.radius_range))
        object.__setattr__(self, "speed_std", check_nonnegative("speed_std", self.speed_std))
        object.__setattr__(self, "speed_tau", check_positive("speed_tau", self.speed_tau))
        object.__setattr__(self, "explore_std", check_nonnegative("explore_std", self.explore_std))
        object.__setattr__(
            self, "servo_gain",
            check_interval("servo_gain", self.servo_gain, 0.0, 1.0, closed=(False, True)),
        )
        object.__setattr__(self, "target", check_int("target", self.target, minimum=0))

    @classmethod
    def quick(cls, **changes: Any) -> ExperienceConfig:
        """A quarter of the default experience (16 episodes of 500 steps), for smoke tests.

        Parameters
        ----------
        **changes
            Fields to set on top of the quick preset.

        Returns
        -------
        ExperienceConfig
        """
        base: dict[str, Any] = dict(n_episodes=16, n_steps=500)
        base.update(changes)
        return cls(**base)

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {
            "n_episodes": self.n_episodes,
            "n_steps": self.n_steps,
            "radius_range": list(self.radius_range),
            "speed_std": self.speed_std,
            "speed_tau": self.speed_tau,
            "explore_std": self.explore_std,
            "servo_gain": self.servo_gain,
            "target": self.target,
        }


def check_radius_range(value: Any) -> tuple[float, float]:
    """``(low, high)`` radii of the circles driven round the cups, checked: ``0 < low <= high``.

    Parameters
    ----------
    value : pair of float
        The radii, m.

    Returns
    -------
    tuple of float
    """
    try:
        lo, hi = value
    except (TypeError, ValueError) as exc:
        raise TypeError(f"radius_range must be a pair (low, high) of floats, got {value!r}"
                        ) from exc
    lo = check_positive("radius_range[0]", lo)  # refuses bools and strings
    hi = check_finite_scalar("radius_range[1]", hi)
    if hi < lo:
        raise ValueError(f"radius_range must satisfy low <= high, got {value!r}")
    return lo, hi


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Experience:
    """The experience of ``R`` runs, ``E`` episodes each, ``T`` steps per episode.

    Attributes
    ----------
    model : RobotModel
        The robot and cups it was generated with.
    config : ExperienceConfig
        How it was generated.
    abilities : tuple of Abilities
        Each run's abilities (length ``R``).
    seeds : tuple of numpy.random.SeedSequence
        Each run's seed (length ``R``); the trainer derives its own streams
        from it.
    states : numpy.ndarray, shape (R, E, T + 1, 6)
        True robot states ``x[0..T]``.
    bearings : numpy.ndarray, shape (R, E, T + 1, m)
        Labelled bearings ``y[0..T]`` (slot order = cup identity), rad.
    visible : numpy.ndarray of bool, shape (R, E, T + 1, m)
        Whether each cup was seen in each frame.
    locomotion : numpy.ndarray, shape (R, E, T, 2)
        Locomotion commands ``u_m[0..T-1] = (v, omega)``, m/s and rad/s.
    executed : numpy.ndarray, shape (R, E, T, 2)
        The locomotion actually executed (the command plus actuation noise).
    gaze_rate : numpy.ndarray, shape (R, E, T)
        Gaze commands ``u_v[0..T-1]`` executed, rad/s.

    Notes
    -----
    Step ``n`` pairs the frame ``y[n]`` with the commands ``u_m[n]``,
    ``u_v[n]`` executed after it, and their outcome ``y[n+1]``: the timing
    of the paper's equations (1)-(3) and of
    :class:`mentaltrack.trackers.MentalTracker`.
    """

    model: RobotModel
    config: ExperienceConfig
    abilities: tuple[Abilities, ...]
    seeds: tuple[np.random.SeedSequence, ...]
    states: np.ndarray
    bearings: np.ndarray
    visible: np.ndarray
    locomotion: np.ndarray
    executed: np.ndarray
    gaze_rate: np.ndarray

    @property
    def n_runs(self) -> int:
        """Number of runs ``R``."""
        return int(self.states.shape[0])

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return int(self.bearings.shape[-1])

    @property
    def efference(self) -> np.ndarray:
        """What the networks receive of the locomotion, shape (R, E, T, 2).

        The command itself for runs whose locomotion is self-produced, zeros
        for the others (:meth:`Abilities.efference_copy`).
        """
        own = np.array([a.self_locomotion for a in self.abilities], dtype=bool)
        return np.where(own[:, None, None, None], self.locomotion, 0.0)

    def select(self, runs: Any) -> Experience:
        """The experience of some of the runs.

        Parameters
        ----------
        runs : int or sequence of int
            Run indices, in the order wanted.

        Returns
        -------
        Experience
        """
        if isinstance(runs, (int, np.integer)) and not isinstance(runs, bool):
            runs = [runs]
        idx = [check_int(f"runs[{i}]", r, minimum=0) for i, r in enumerate(runs)]
        if not idx:
            raise ValueError("runs must name at least one run, got an empty sequence")
        bad = [r for r in idx if r >= self.n_runs]
        if bad:
            raise ValueError(f"runs must be < {self.n_runs}, got {bad}")
        pick = lambda a: _frozen(a[idx].copy())  # noqa: E731
        return Experience(
            self.model, self.config, tuple(self.abilities[r] for r in idx),
            tuple(self.seeds[r] for r in idx), pick(self.states), pick(self.bearings),
            pick(self.visible), pick(self.locomotion), pick(self.executed), pick(self.gaze_rate),
        )


def gaze_limits(body_share: Any, params: Any) -> np.ndarray:
    """Largest gaze rate a synergy realises without a joint at its rate limit, per share.

    Parameters
    ----------
    body_share : array_like, shape (...)
        The turret's share of the gaze command, in [0, 1] (0 when the body does
        not serve the gaze).
    params : RobotParams
        The robot's rate limits.

    Returns
    -------
    numpy.ndarray, shape (...)
        :math:`u_{max} = \\min(\\dot\\phi_{max}/s,\\ \\dot\\psi_{max}/(1 - s))`, rad/s
        (a term is left out when its share is 0).
    """
    share = np.asarray(body_share, dtype=float)
    turret = np.where(share > 0.0, params.turret_rate_max / np.where(share > 0.0, share, 1.0),
                      np.inf)
    pan = np.where(share < 1.0, params.pan_rate_max / np.where(share < 1.0, 1.0 - share, 1.0),
                   np.inf)
    return np.minimum(turret, pan)


def _gaze_limit(abilities: Abilities, model: RobotModel) -> float:
    """Largest gaze rate the synergy realises without a joint at its rate limit."""
    share = abilities.body_share if abilities.body_rotation else 0.0
    return float(gaze_limits(share, model.params))


def generate_experience(
    model: RobotModel,
    abilities: Any,
    seeds: Any,
    config: ExperienceConfig | None = None,
    *,
    camera: Camera | None = None,
    odometry: Odometry | None = None,
) -> Experience:
    """Simulate the training experience of a batch of runs.

    Parameters
    ----------
    model : RobotModel
        The robot, with the cups as its landmarks (e.g.
        ``ThreeCupsScene().robot_model()``).
    abilities : Abilities, int, or sequence of those
        Each run's developmental stage (one for all runs, or one per seed);
        an int ``k`` means :func:`mentaltrack.dynamics.stage` ``(k)``.
    seeds : int, numpy.random.SeedSequence, or sequence of those
        One seed per run.
    config : ExperienceConfig, optional
        Locomotion, tracking and size (default ``ExperienceConfig()``).
    camera : Camera, optional
        The camera (field of view, occlusion, noise); default
        ``Camera(model)``.
    odometry : Odometry, optional
        Actuation noise of the base; default ``Odometry()``.

    Returns
    -------
    Experience
        Arrays of shape (R, E, ...), R the number of seeds.

    Notes
    -----
    Per episode, with the centre :math:`c` of the cups, radius :math:`\\rho`
    and angle :math:`\\alpha`: :math:`p_0 = c + \\rho(\\cos\\alpha,
    \\sin\\alpha)`, :math:`\\theta_0 = \\alpha + \\pi/2`, turret
    :math:`\\pi/2`, pan centring the target. The speed follows
    :math:`s_{n+1} = a s_n + \\sigma_s\\sqrt{1 - a^2}\\,\\xi_n` with
    :math:`a = e^{-dt/\\tau_s}`, clipped to :math:`\\min(v_{max},
    \\omega_{max}\\rho)`, and :math:`u_m = (s, s/\\rho)`. The gaze command is
    :math:`u_v = \\operatorname{clip}(\\mathrm{servo}(y_t) + \\sigma_e\\eta_n,
    \\pm u_{max})`.
    """
    if not isinstance(model, RobotModel):
        raise TypeError(f"model must be a RobotModel, got {type(model).__name__}")
    if model.n_landmarks < 1:
        raise ValueError("model must have the cups as landmarks, got a model without landmarks")
    ss = as_seed_sequences(seeds)
    abil = _as_abilities(abilities, len(ss))
    config = ExperienceConfig() if config is None else config
    if not isinstance(config, ExperienceConfig):
        raise TypeError(f"config must be an ExperienceConfig, got {type(config).__name__}")
    camera = Camera(model) if camera is None else camera
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a Camera, got {type(camera).__name__}")
    if camera.model is not model and not np.array_equal(camera.model.landmarks, model.landmarks):
        raise ValueError("camera must look at the same cups as model (camera.model.landmarks "
                         "differ from model.landmarks)")
    odometry = Odometry() if odometry is None else odometry
    if not isinstance(odometry, Odometry):
        raise TypeError(f"odometry must be an Odometry, got {type(odometry).__name__}")
    m = model.n_landmarks
    if config.target >= m:
        raise ValueError(f"config.target must be < the number of cups {m}, got {config.target}")

    R, E, T = len(ss), config.n_episodes, config.n_steps
    p = model.params
    dt = p.dt
    lo, hi = config.radius_range

    # ---- every draw of every run, in a fixed order, before the simulation
    radius = np.empty((R, E))
    angle = np.empty((R, E))
    speed0 = np.empty((R, E))
    speed_kick = np.empty((T, R, E))
    explore = np.empty((T, R, E))
    odo = np.empty((T, R, E, 2))
    cam = np.empty((T + 1, R, E, 2 * m))
    for r, s in enumerate(ss):
        g = np.random.Generator(np.random.PCG64(derived_seed(s, 0)))
        radius[r] = g.uniform(lo, hi, E) if hi > lo else np.full(E, lo)
        angle[r] = g.uniform(-math.pi, math.pi, E)
        speed0[r] = g.standard_normal(E)
        speed_kick[:, r] = g.standard_normal((T, E))
        explore[:, r] = g.standard_normal((T, E))
        odo[:, r] = g.standard_normal((T, E, 2))
        cam[:, r] = g.standard_normal((T + 1, E, 2 * m))

    own = np.array([a.self_locomotion for a in abil], dtype=bool)[:, None]
    share = np.array([a.body_share if a.body_rotation else 0.0 for a in abil])[:, None]
    u_max = np.array([_gaze_limit(a, model) for a in abil])[:, None]
    servo = GazeServo(dt=dt, gain=config.servo_gain, max_rate=float(u_max.max()))
    t = config.target
    centre = model.landmarks.mean(axis=0)
    s_max = np.minimum(p.v_max, p.omega_max * radius)
    a_s = math.exp(-dt / config.speed_tau)
    kick = config.speed_std * math.sqrt(1.0 - a_s * a_s)
    odo_sd = np.array([odometry.speed_noise, odometry.turn_noise])

    x = np.zeros((R, E, 6))
    x[..., PX] = centre[0] + radius * np.cos(angle)
    x[..., PY] = centre[1] + radius * np.sin(angle)
    x[..., THETA] = wrap_angle(angle + math.pi / 2)
    x[..., TURRET] = np.clip(math.pi / 2, *p.turret_limits)
    x[..., PAN] = np.clip(-model.bearing(x)[..., t], *p.pan_limits)
    speed = np.clip(config.speed_std * speed0, -s_max, s_max)

    states = np.empty((R, E, T + 1, 6))
    bearings = np.empty((R, E, T + 1, m))
    visible = np.empty((R, E, T + 1, m), dtype=bool)
    locomotion = np.empty((R, E, T, 2))
    executed = np.empty((R, E, T, 2))
    gaze_rate = np.empty((R, E, T))

    def sense(n: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = model.g(x)
        vis = camera.visible(x)
        nb, nr = cam[n, ..., :m], cam[n, ..., m:]
        b = np.where(vis, wrap_angle(y[..., :m] + camera.bearing_noise * nb), y[..., :m])
        rng_ = np.where(vis, np.maximum(y[..., m : 2 * m] + camera.range_noise * nr, 0.0),
                        y[..., m : 2 * m])
        states[:, :, n] = x
        bearings[:, :, n] = b
        visible[:, :, n] = vis
        return b, rng_

    for n in range(T):
        b, rng_ = sense(n, x)
        u_m = np.stack([speed, speed / radius], axis=-1)
        move = u_m + odo[n] * odo_sd
        plain = servo.command(b[..., t])
        fed = servo.command(b[..., t], target_range=np.maximum(rng_[..., t], 1e-6),
                            gaze_in_body=x[..., TURRET] + x[..., PAN], efference_copy=u_m)
        u_v = np.where(own, fed, plain) + config.explore_std * explore[n]
        u_v = np.clip(u_v, -u_max, u_max)
        turret = share * u_v
        u = np.concatenate(
            [move, turret[..., None], (u_v - turret)[..., None], np.zeros((R, E, 1))], axis=-1
        )
        locomotion[:, :, n] = u_m
        executed[:, :, n] = move
        gaze_rate[:, :, n] = u_v
        x = model.f(x, u)
        speed = np.clip(a_s * speed + kick * speed_kick[n], -s_max, s_max)
    sense(T, x)

    return Experience(
        model, config, abil, ss, _frozen(states), _frozen(bearings), _frozen(visible),
        _frozen(locomotion), _frozen(executed), _frozen(gaze_rate),
    )
