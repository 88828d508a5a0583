"""The Elman mental tracker: an Elman forward model's hidden state as the memory of the cups.

:class:`ElmanTracker` is the learned tracker of the paper's figure 4 with the
feed-forward forward model replaced by an Elman network
(:class:`~mentaltrack.learners.ElmanNetwork`). Each step

1. the frame is the observation, or at the first step the labelled frame
   given to :meth:`~ElmanTracker.reset` (a trip gives no observation to its
   first step: the frame was seen at the reset); without vision there is none;
2. the inverse model of the one-step networks gives the gaze command
   ``u_v = I(y, u_m)`` on the bearings in view and the belief for the others
   (clipped to what the stage's synergy can realise);
3. the Elman network takes only what the camera gives -- the bearings of the
   cups in view, zero elsewhere, and the visibility mask -- with the
   efference copy and the gaze command, and updates its hidden state; its
   output is the belief of the bearings after the step;
4. the command is split over turret and pan by the stage's synergy.

The state (:class:`ElmanTrackerState`) is the hidden state, the belief and
the frame not yet read; nothing is mutated.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mentaltrack.dynamics import Abilities, RobotParams, wrap_angle
from mentaltrack.dynamics._validation import check_array, check_int, frozen_array
from mentaltrack.learners.elman import ElmanModel
from mentaltrack.sensors import LabelledObservation, check_observation
from mentaltrack.trackers.base import TrackerStep
from mentaltrack.trackers.learned import slot_order
from mentaltrack.trackers.servo import check_efference_limits, max_gaze_rate

__all__ = ["ElmanTracker", "ElmanTrackerState"]


@dataclass(frozen=True, eq=False)
class ElmanTrackerState:
    """Memory of an :class:`ElmanTracker` between steps (immutable).

    Parameters
    ----------
    hidden : numpy.ndarray, shape (H,)
        The Elman network's context units.
    belief : numpy.ndarray, shape (m,)
        Believed bearing of every cup for the coming frame, rad (slot order =
        cup identity).
    target : int
        Slot of the target cup.
    frame : LabelledObservation or None
        The frame seen at :meth:`ElmanTracker.reset`, read by the first step;
        None afterwards.
    """

    hidden: np.ndarray
    belief: np.ndarray
    target: int
    frame: LabelledObservation | None = None

    def __post_init__(self) -> None:
        b = check_array("belief", self.belief, ndim=1)
        t = check_int("target", self.target, minimum=0)
        if t >= b.shape[0]:
            raise ValueError(f"target must be < the number of cups {b.shape[0]}, got {t}")
        if self.frame is not None:
            check_observation("frame", self.frame, b.shape[0])
        object.__setattr__(self, "hidden", frozen_array(check_array("hidden", self.hidden,
                                                                    ndim=1)))
        object.__setattr__(self, "belief", frozen_array(b))
        object.__setattr__(self, "target", t)


@dataclass(frozen=True, eq=False)
class ElmanTracker:
    """Mental tracker running an Elman forward model and a learned inverse model.

    Parameters
    ----------
    model : ElmanModel
        One run's Elman network and the one-step networks whose inverse model
        drives the gaze.
    abilities : Abilities, optional
        The stage the tracker acts in (default: the abilities the one-step
        networks were trained in).
    params : RobotParams, optional
        Robot rate limits for clipping the gaze command (default
        ``RobotParams()``).
    name : str
        Name in results.

    Notes
    -----
    A ``target`` at :meth:`reset` other than the one the networks were
    trained for is served by relabelling the slots cyclically, as
    :class:`~mentaltrack.trackers.LearnedTracker` does
    (:func:`~mentaltrack.trackers.learned.slot_order`).
    """

    model: ElmanModel
    # None (the default) is resolved by __post_init__: once built, never None
    abilities: Abilities = None  # type: ignore[assignment]
    params: RobotParams = None  # type: ignore[assignment]
    name: str = "elman"
    if TYPE_CHECKING:  # set by __post_init__ (not a dataclass field)
        _u_max: float = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, ElmanModel):
            raise TypeError(f"model must be an ElmanModel, got {type(self.model).__name__}")
        ab = self.model.base.abilities if self.abilities is None else self.abilities
        if not isinstance(ab, Abilities):
            raise TypeError(f"abilities must be an Abilities or None, got {type(ab).__name__}")
        params = RobotParams() if self.params is None else self.params
        if not isinstance(params, RobotParams):
            raise TypeError(f"params must be a RobotParams or None, got {type(params).__name__}")
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        object.__setattr__(self, "abilities", ab)
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "_u_max", max_gaze_rate(ab, params))

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return self.model.base.n_cups

    @property
    def dt(self) -> float:
        """The time step the tracker's rate limits are for, s (``params.dt``)."""
        return self.params.dt

    def reset(self, observation: LabelledObservation, joints: np.ndarray, target: int
              ) -> ElmanTrackerState:
        """Start from the labelled first frame.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), cups labelled.
        joints : array_like, shape (2,)
            Turret and pan angles at the start, rad (checked; not used).
        target : int
            Slot of the target cup.

        Returns
        -------
        ElmanTrackerState
            Hidden state zero, belief the frame's bearings, the frame kept for
            the first step.
        """
        m = self.n_cups
        obs = check_observation("observation", observation, m)
        check_array("joints", joints, last=(2,), ndim=1)
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        return ElmanTrackerState(self.model.network.initial_hidden(), obs.bearing, t, obs)

    def step(
        self,
        state: ElmanTrackerState,
        efference_copy: np.ndarray | None,
        observation: LabelledObservation | None,
    ) -> TrackerStep:
        """One step of (mental or visual) tracking.

        Parameters
        ----------
        state : ElmanTrackerState
            From :meth:`reset` or the previous step.
        efference_copy : numpy.ndarray of shape (2,), or None
            Locomotion ``(v, omega)`` about to be executed, m/s and rad/s,
            within ``params.v_max`` and ``params.omega_max``; ``None`` when
            moved passively. Given to the networks only if the abilities say
            the locomotion is self-produced.
        observation : LabelledObservation or None
            The current labelled frame, shape (m,), or ``None`` without vision.

        Returns
        -------
        TrackerStep
            ``state`` a new :class:`ElmanTrackerState`; ``belief`` the Elman
            network's bearings after this step, shape (m,); ``info`` holds
            ``"clipped"`` and ``"n_visible"``.
        """
        if not isinstance(state, ElmanTrackerState):
            raise TypeError(f"state must be an ElmanTrackerState (call reset() first), got "
                            f"{type(state).__name__}")
        m = self.n_cups
        net = self.model.network
        if state.belief.shape != (m,) or state.hidden.shape != (net.spec.hidden,):
            raise ValueError(f"state must hold {m} cups and {net.spec.hidden} hidden units, got "
                             f"belief {state.belief.shape} and hidden {state.hidden.shape}")
        if efference_copy is None:
            u_m = np.zeros(2)
        else:
            ec = check_array("efference_copy", efference_copy, last=(2,), ndim=1)
            check_efference_limits(ec, self.params)
            u_m = self.abilities.efference_copy(ec)
        frame = state.frame
        if observation is not None:
            frame = check_observation("observation", observation, m)
        if frame is None:
            seen, visible = np.zeros(m), np.zeros(m, dtype=bool)
        else:
            seen, visible = np.where(frame.visible, frame.bearing, 0.0), frame.visible
        y = np.where(visible, seen, state.belief)
        order = slot_order(m, self.model.base.target, state.target)
        raw = float(self.model.base.command(y[order], u_m))
        u_v = float(np.clip(raw, -self._u_max, self._u_max))
        hidden, pred = net.step(state.hidden, seen[order], visible[order], u_m, u_v)
        belief = np.empty(m)
        belief[order] = pred
        belief = frozen_array(wrap_angle(belief))
        rates = np.asarray(self.abilities.joint_rates(u_v), dtype=float)
        return TrackerStep(
            state=ElmanTrackerState(hidden, belief, state.target),
            gaze_rate=u_v,
            joint_rates=rates,
            belief=belief,
            ok=True,
            info={"clipped": raw != u_v, "n_visible": int(visible.sum())},
        )
