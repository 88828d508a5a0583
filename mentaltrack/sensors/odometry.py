"""Odometry: the efference copy of the locomotion command.

When the robot produces its own locomotion (stage 3) its internal models receive
a copy of the command it sent to the wheels. The wheels do not execute it
perfectly: the movement actually made is the command plus zero-mean Gaussian
actuation noise, so the efference copy is a noisy account of the real motion.
When an external agent moves the robot (stages 1-2) there is no copy at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import RobotParams
from mentaltrack.dynamics._validation import check_array, check_nonnegative

__all__ = ["Odometry", "Movement"]


@dataclass(frozen=True)
class Movement:
    """One step of locomotion as executed and as known to the robot.

    Attributes
    ----------
    executed : numpy.ndarray, shape (..., 2)
        ``(v, omega)`` actually applied to the base, m/s and rad/s.
    efference_copy : numpy.ndarray or None
        The command the robot itself sent, shape (..., 2), or ``None`` when the
        movement was passive (no copy exists).
    """

    executed: np.ndarray
    efference_copy: np.ndarray | None


@dataclass(frozen=True)
class Odometry:
    """Actuation noise between the locomotion command and the movement made.

    Parameters
    ----------
    speed_noise : float
        Standard deviation of the executed forward speed about the command, m/s.
    turn_noise : float
        Standard deviation of the executed turning rate about the command, rad/s.
    """

    speed_noise: float = 0.005
    turn_noise: float = 0.005

    def __post_init__(self) -> None:
        check_nonnegative("speed_noise", self.speed_noise)
        check_nonnegative("turn_noise", self.turn_noise)

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of the executed motion about the command, shape (2, 2)."""
        return np.diag([self.speed_noise**2, self.turn_noise**2])

    def move(
        self,
        command: Any,
        self_produced: bool,
        rng: np.random.Generator,
        *,
        params: RobotParams | None = None,
    ) -> Movement:
        """Execute a locomotion command.

        Parameters
        ----------
        command : array_like, shape (..., 2)
            ``(v, omega)`` commanded by the robot (self-produced) or by the
            external agent carrying it (passive), m/s and rad/s.
        self_produced : bool
            Whether the robot produced the command itself.
        rng : numpy.random.Generator
            Source of the actuation noise.
        params : RobotParams, optional
            When given, a command beyond its ``v_max`` or ``omega_max`` is
            refused: the wheels would saturate, and the efference copy would
            report a motion that is not made.

        Returns
        -------
        Movement
            The executed motion, and the efference copy (the command) when
            ``self_produced``, else ``None``.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if not isinstance(self_produced, (bool, np.bool_)):
            raise TypeError(f"self_produced must be a bool, got {self_produced!r}")
        u = check_array("command", command, last=(2,))
        if params is not None:
            if not isinstance(params, RobotParams):
                raise TypeError(f"params must be a RobotParams or None, got {params!r}")
            limits = (params.v_max, params.omega_max)
            if (np.abs(u) > limits).any():
                raise ValueError(
                    f"command must be within the rate limits |v| <= v_max={limits[0]:g} m/s, "
                    f"|omega| <= omega_max={limits[1]:g} rad/s, got {u.tolist()!r:.120}"
                )
        noise = rng.standard_normal(u.shape) * np.array([self.speed_noise, self.turn_noise])
        return Movement(executed=u + noise, efference_copy=u.copy() if self_produced else None)
