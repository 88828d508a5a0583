"""The learned mental tracker: the Jordan--Rumelhart networks run as an internal simulation.

:class:`LearnedTracker` is the paper's figure 4. Its belief is the bearings
the forward model predicts; each step

1. the input bearings are the observation's for the cups seen in this frame,
   and the belief for the others (all of them without vision);
2. the locomotion input is the efference copy when the robot produces its own
   locomotion, zeros otherwise (passive transport, or no copy given);
3. the inverse model gives the gaze command ``u_v = I(y, u_m)`` (clipped to
   what the stage's synergy can realise);
4. the forward model predicts the bearings after the step,
   ``y+ = F(y, u_m, u_v)`` -- the next belief;
5. the command is split over turret and pan by the stage's synergy.

Without vision the tracker thus *mentally* tracks the target, exactly as it
learnt to track it visually. The networks are a
:class:`~mentaltrack.learners.LearnedPair` (NumPy, no PyTorch at run time).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from mentaltrack.dynamics import Abilities, RobotParams, wrap_angle
from mentaltrack.dynamics._validation import check_array, check_int, frozen_array
from mentaltrack.dynamics.model import _iosystem_params, _robot_params_for
from mentaltrack.learners import LearnedPair
from mentaltrack.sensors import LabelledObservation, check_observation
from mentaltrack.trackers.base import TrackerStep
from mentaltrack.trackers.servo import check_efference_limits, max_gaze_rate

__all__ = ["LearnedTracker", "LearnedTrackerState", "slot_order"]


def slot_order(n_cups: int, trained_target: int, target: int) -> np.ndarray:
    """Which of the tracker's slots feeds each of the networks' slots, for a relabelled target.

    Parameters
    ----------
    n_cups : int
        Number of cups ``m``.
    trained_target : int
        The slot the networks were trained to centre.
    target : int
        The slot the tracker is asked to centre.

    Returns
    -------
    numpy.ndarray of int, shape (m,)
        ``order[i] = (i - trained_target + target) mod m``: the networks see
        ``y[order]`` and their prediction ``p`` is the belief ``b[order] =
        p``; ``order[trained_target] = target`` (a cyclic relabelling).
    """
    return (np.arange(n_cups) - trained_target + target) % n_cups


@dataclass(frozen=True, eq=False)
class LearnedTrackerState:
    """Memory of a :class:`LearnedTracker` between steps (immutable).

    Parameters
    ----------
    belief : numpy.ndarray, shape (m,)
        Believed bearing of every cup for the coming frame, rad, positive to
        the right (slot order = cup identity).
    target : int
        Slot of the target cup.
    """

    belief: np.ndarray
    target: int

    def __post_init__(self) -> None:
        b = check_array("belief", self.belief, ndim=1)
        t = check_int("target", self.target, minimum=0)
        if t >= b.shape[0]:
            raise ValueError(f"target must be < the number of cups {b.shape[0]}, got {t}")
        object.__setattr__(self, "belief", frozen_array(b))
        object.__setattr__(self, "target", t)




@dataclass(frozen=True, eq=False)
class LearnedTracker:
    """Mental tracker running a trained forward/inverse pair (the paper's figure 4).

    Parameters
    ----------
    pair : LearnedPair
        The trained networks of one run.
    abilities : Abilities, optional
        The stage the tracker acts in (which joints serve the gaze; whether an
        efference copy reaches the networks). Default: the abilities the pair
        was trained in.
    params : RobotParams, optional
        Robot rate limits for clipping the gaze command (default
        ``RobotParams()``).
    name : str
        Name in results.

    Notes
    -----
    The networks were trained to centre the cup in slot ``pair.target``. A
    different ``target`` at :meth:`reset` is served by relabelling the slots
    cyclically (slot ``j`` of the tracker is slot ``(j - target +
    pair.target) mod m`` of the networks), which is exact when the cups form
    a regular polygon and the experience is rotation-invariant about their
    centre, as the three-cups scene and the default experience are.
    """

    pair: LearnedPair
    # None (the default) is resolved by __post_init__: once built, never None
    abilities: Abilities = None  # type: ignore[assignment]
    params: RobotParams = None  # type: ignore[assignment]
    name: str = "learned"
    if TYPE_CHECKING:  # set by __post_init__ (not a dataclass field)
        _u_max: float = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.pair, LearnedPair):
            raise TypeError(f"pair must be a LearnedPair, got {type(self.pair).__name__}")
        ab = self.pair.abilities if self.abilities is None else self.abilities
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
        return self.pair.n_cups

    @property
    def dt(self) -> float:
        """The time step the tracker's rate limits are for, s (``params.dt``)."""
        return self.params.dt

    def _order(self, target: int) -> np.ndarray:
        return slot_order(self.n_cups, self.pair.target, target)

    def reset(self, observation: LabelledObservation, joints: Any, target: int
              ) -> LearnedTrackerState:
        """Start from the labelled first frame.

        Parameters
        ----------
        observation : LabelledObservation
            The first frame, shape (m,), cups labelled.
        joints : array_like, shape (2,)
            Turret and pan angles at the start, rad (checked; the networks do
            not use proprioception).
        target : int
            Slot of the target cup.

        Returns
        -------
        LearnedTrackerState
            Belief = the frame's bearings (a cup not seen keeps the frame's
            carried bearing).
        """
        m = self.n_cups
        obs = check_observation("observation", observation, m)
        check_array("joints", joints, last=(2,), ndim=1)
        t = check_int("target", target, minimum=0)
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        return LearnedTrackerState(obs.bearing, t)

    def step(
        self,
        state: LearnedTrackerState,
        efference_copy: np.ndarray | None,
        observation: LabelledObservation | None,
    ) -> TrackerStep:
        """One step of (mental or visual) tracking.

        Parameters
        ----------
        state : LearnedTrackerState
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
            ``state`` a new :class:`LearnedTrackerState`; ``belief`` the
            forward model's bearings after this step, shape (m,); ``info``
            holds ``"clipped"`` (whether the command hit the gaze-rate limit)
            and ``"n_visible"``.
        """
        if not isinstance(state, LearnedTrackerState):
            raise TypeError(f"state must be a LearnedTrackerState (call reset() first), got "
                            f"{type(state).__name__}")
        m = self.n_cups
        if state.belief.shape != (m,):
            raise ValueError(f"state must hold {m} cups, got belief of shape "
                             f"{state.belief.shape}")
        if efference_copy is None:
            u_m = np.zeros(2)
        else:
            ec = check_array("efference_copy", efference_copy, last=(2,), ndim=1)
            check_efference_limits(ec, self.params)
            u_m = self.abilities.efference_copy(ec)
        y = state.belief
        n_visible = 0
        if observation is not None:
            obs = check_observation("observation", observation, m)
            y = np.where(obs.visible, obs.bearing, y)
            n_visible = int(obs.visible.sum())
        order = self._order(state.target)
        y_net = y[order]
        # y_net (m,) and u_m (2,) are float64 arrays checked above: the pair's unchecked paths
        raw = float(self.pair._command(y_net, u_m))
        u_v = float(np.clip(raw, -self._u_max, self._u_max))
        pred = self.pair._predict_bearings(y_net, u_m, u_v)
        belief = np.empty(m)
        belief[order] = pred
        belief = frozen_array(wrap_angle(belief))
        rates = np.asarray(self.abilities.joint_rates(u_v), dtype=float)
        return TrackerStep(
            state=LearnedTrackerState(belief, state.target),
            gaze_rate=u_v,
            joint_rates=rates,
            belief=belief,
            ok=True,
            info={"clipped": raw != u_v, "n_visible": n_visible},
        )

    def to_iosystem(self, target: int | None = None, name: str = "learned") -> Any:
        """The tracker as a discrete-time python-control ``NonlinearIOSystem``, its belief as state.

        ``control.interconnect`` closes the loop with
        :meth:`mentaltrack.dynamics.RobotModel.to_iosystem` (the signals
        ``turret_rate`` and ``pan_rate`` connect by name), and
        ``input_output_response`` gives the states of
        :func:`mentaltrack.tasks.mental_tracking_trip` without vision.

        Parameters
        ----------
        target : int, optional
            Slot of the target cup (default ``pair.target``).
        name : str
            System name.

        Returns
        -------
        control.NonlinearIOSystem
            States ``belief_0..m-1`` (believed bearings, rad); inputs
            ``efference_v`` (m/s), ``efference_omega`` (rad/s), used only when
            the abilities say the locomotion is self-produced (the trip gives
            no efference copy otherwise); outputs ``turret_rate``, ``pan_rate``
            (rad/s); sampling time ``params.dt``. Its ``params`` are the
            robot's (the gaze-rate limit follows them), honoured as in
            :meth:`RobotModel.to_iosystem`.

        Notes
        -----
        One update is :meth:`step` without an observation, from the state
        :class:`LearnedTrackerState` ``(x, target)``; the output is that step's
        joint rates.
        """
        import control

        t = self.pair.target if target is None else check_int("target", target, minimum=0)
        m = self.n_cups
        if t >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {t}")
        base = self.params
        trackers: dict[RobotParams, LearnedTracker] = {base: self}

        def one_step(x: np.ndarray, u: np.ndarray, p: dict) -> TrackerStep:
            robot = _robot_params_for(p, base, name)
            if robot not in trackers:
                trackers[robot] = replace(self, params=robot)
            ec = np.asarray(u, dtype=float) if self.abilities.self_locomotion else None
            return trackers[robot].step(LearnedTrackerState(np.asarray(x, float), t), ec, None)

        def updfcn(t_: float, x: np.ndarray, u: np.ndarray, p: dict) -> np.ndarray:
            return np.array(one_step(x, u, p).belief)

        def outfcn(t_: float, x: np.ndarray, u: np.ndarray, p: dict) -> np.ndarray:
            return np.array(one_step(x, u, p).joint_rates)

        return control.NonlinearIOSystem(
            updfcn,
            outfcn,
            inputs=["efference_v", "efference_omega"],
            outputs=["turret_rate", "pan_rate"],
            states=[f"belief_{j}" for j in range(m)],
            dt=base.dt,
            name=name,
            params=_iosystem_params(base),
        )
