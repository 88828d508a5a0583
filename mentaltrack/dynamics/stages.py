"""Developmental stages: which actuators serve the gaze, and who produces the locomotion.

The paper's manipulation (its section 4.1):

=======  ==========================  =====================  ==========================
stage    gaze actuators              locomotion             efference copy of ``u_m``
=======  ==========================  =====================  ==========================
1        head (pan) only             external agent         absent (networks see 0)
2        head and body (turret)      external agent         absent (networks see 0)
3        head and body (turret)      self-produced          present
=======  ==========================  =====================  ==========================

The visual-tracking command ``u_v`` is one number, a gaze rate (rad/s). When the
body serves the gaze it is split by a fixed **synergy**: the turret takes
``body_share * u_v`` and the pan the rest, so the gaze direction
``theta + turret + pan`` turns at ``u_v`` whatever the share. This removes the
many-to-one redundancy for the learned and EKF trackers; the MPC tracker instead
chooses the split by cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_int, check_interval

__all__ = ["Abilities", "stage", "STAGE_NUMBERS"]

STAGE_NUMBERS: tuple[int, ...] = (1, 2, 3)


@dataclass(frozen=True)
class Abilities:
    """What the robot may do at one developmental stage.

    Parameters
    ----------
    body_rotation : bool
        Whether the turret (body) serves the gaze.
    self_locomotion : bool
        Whether the robot produces its own locomotion, so that an efference
        copy of ``u_m`` reaches its internal models.
    body_share : float
        Fraction of the gaze rate given to the turret when ``body_rotation``;
        in [0, 1].
    name : str
        Label used in results and figures.
    """

    body_rotation: bool
    self_locomotion: bool
    body_share: float = 0.5
    name: str = ""

    def __post_init__(self) -> None:
        for attr in ("body_rotation", "self_locomotion"):
            if not isinstance(getattr(self, attr), (bool, np.bool_)):
                raise TypeError(f"{attr} must be a bool, got {getattr(self, attr)!r}")
        object.__setattr__(
            self, "body_share",
            check_interval("body_share", self.body_share, 0.0, 1.0, closed=(True, True)),
        )

    def joint_rates(self, gaze_rate: Any) -> np.ndarray:
        """Split gaze rates into (turret rate, pan rate) by the synergy.

        Parameters
        ----------
        gaze_rate : array_like, shape (...)
            Visual-tracking commands ``u_v``, rad/s.

        Returns
        -------
        numpy.ndarray, shape (..., 2)
            Turret and pan rates, rad/s; their sum equals ``gaze_rate``.
        """
        u_v = check_array("gaze_rate", gaze_rate)
        share = self.body_share if self.body_rotation else 0.0
        turret = share * u_v
        return np.stack([turret, u_v - turret], axis=-1)

    def efference_copy(self, locomotion: Any) -> np.ndarray:
        """What the internal models receive of the locomotion command.

        Parameters
        ----------
        locomotion : array_like, shape (..., 2)
            ``u_m = (v, omega)``, m/s and rad/s.

        Returns
        -------
        numpy.ndarray, shape (..., 2)
            ``u_m`` itself when the locomotion is self-produced, zeros otherwise
            (stages 1-2: there is no efference copy of an external agent's push).
        """
        u_m = check_array("locomotion", locomotion, last=(2,))
        return u_m.copy() if self.self_locomotion else np.zeros_like(u_m)


_STAGES = {
    1: Abilities(body_rotation=False, self_locomotion=False, name="stage1"),
    2: Abilities(body_rotation=True, self_locomotion=False, name="stage2"),
    3: Abilities(body_rotation=True, self_locomotion=True, name="stage3"),
}


def stage(number: int, *, body_share: float = 0.5) -> Abilities:
    """Abilities of the paper's stage 1, 2 or 3.

    Parameters
    ----------
    number : int
        1, 2 or 3.
    body_share : float
        Synergy share of the turret (used by stages 2 and 3).

    Returns
    -------
    Abilities
    """
    number = check_int("number", number)
    if number not in _STAGES:
        raise ValueError(f"number must be one of {STAGE_NUMBERS}, got {number}")
    base = _STAGES[number]
    return Abilities(base.body_rotation, base.self_locomotion, body_share, base.name)
