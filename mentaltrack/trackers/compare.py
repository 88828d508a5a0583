"""Learned models against the analytic references, on the same states.

The design (DESIGN section 3) asks that the learned Jordan--Rumelhart pair be
checked against the classical references built on the one explicit model:

- the learned **forward model** against the analytic prediction
  :math:`b(f(x, u))` (:func:`compare_forward`);
- the learned **inverse model** against the MPC's optimal command
  (:func:`compare_inverse`).

Both take the learned models through a minimal protocol, so any object with the
right method works (the networks of :mod:`mentaltrack.learners`, a stand-in,
another learner):

``forward.predict_bearings(y_prev, u_m, u_v) -> y_next``
    ``y_prev`` shape (N, m) bearings (rad), ``u_m`` shape (N, 2) locomotion
    input (m/s, rad/s), ``u_v`` shape (N,) gaze rate (rad/s); returns the
    predicted bearings, shape (N, m), rad.
``inverse.command(y_prev, u_m) -> u_v``
    ``y_prev`` shape (N, m), ``u_m`` shape (N, 2); returns the gaze rates,
    shape (N,), rad/s.

The networks receive what the stage gives them: the locomotion input is the
efference copy (:meth:`mentaltrack.dynamics.Abilities.efference_copy`), zero
in stages 1-2; the analytic side always uses the locomotion actually executed.
In stages 1-2 the forward comparison therefore includes what the network cannot
know; pass zero locomotion to compare on the information alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mentaltrack.controllers.mpc import GazeMPC
from mentaltrack.dynamics import Abilities, RobotModel, wrap_angle
from mentaltrack.dynamics._validation import check_array, check_int, frozen_array

__all__ = [
    "ForwardModelLike",
    "InverseModelLike",
    "ForwardComparison",
    "InverseComparison",
    "compare_forward",
    "compare_inverse",
]






@runtime_checkable
class ForwardModelLike(Protocol):
    """A forward model of the bearings (the learned network's interface)."""

    def predict_bearings(self, y_prev: np.ndarray, u_m: np.ndarray, u_v: np.ndarray) -> Any:
        """Predicted bearings after one step.

        Parameters
        ----------
        y_prev : numpy.ndarray, shape (N, m)
            Bearings now, rad.
        u_m : numpy.ndarray, shape (N, 2)
            Locomotion input (efference copy, or zeros), m/s and rad/s.
        u_v : numpy.ndarray, shape (N,)
            Gaze rate, rad/s.

        Returns
        -------
        array_like, shape (N, m)
            Bearings after the step, rad.
        """
        ...


@runtime_checkable
class InverseModelLike(Protocol):
    """An inverse model: the gaze rate that centres the target (the learned network's interface)."""

    def command(self, y_prev: np.ndarray, u_m: np.ndarray) -> Any:
        """Gaze rate for the coming step.

        Parameters
        ----------
        y_prev : numpy.ndarray, shape (N, m)
            Bearings now, rad.
        u_m : numpy.ndarray, shape (N, 2)
            Locomotion input (efference copy, or zeros), m/s and rad/s.

        Returns
        -------
        array_like, shape (N,)
            ``u_v``, rad/s.
        """
        ...


@dataclass(frozen=True)
class ForwardComparison:
    """The learned forward model against ``g(f(x, u))`` on the same states.

    Attributes
    ----------
    learned : numpy.ndarray, shape (N, m)
        Bearings predicted by the learned model, rad.
    analytic : numpy.ndarray, shape (N, m)
        Bearings of ``g(f(x, u))``, rad.
    error : numpy.ndarray, shape (N, m)
        ``wrap(learned - analytic)``, rad.
    rmse : numpy.ndarray, shape (m,)
        Root-mean-square error of each slot, rad.
    max_abs : numpy.ndarray, shape (m,)
        Largest absolute error of each slot, rad.
    rmse_total : float
        Root-mean-square error over all slots and states, rad.
    """

    learned: np.ndarray
    analytic: np.ndarray
    error: np.ndarray
    rmse: np.ndarray
    max_abs: np.ndarray
    rmse_total: float


@dataclass(frozen=True)
class InverseComparison:
    """The learned inverse model against the MPC's command on the same states.

    Attributes
    ----------
    learned : numpy.ndarray, shape (N,)
        Gaze rates of the learned model, rad/s.
    mpc : numpy.ndarray, shape (N,)
        Gaze rates of the MPC (the sum of its turret and pan rates), rad/s.
    error : numpy.ndarray, shape (N,)
        ``learned - mpc``, rad/s.
    rmse : float
        Root-mean-square of ``error``, rad/s.
    max_abs : float
        Largest ``|error|``, rad/s.
    learned_bearing : numpy.ndarray, shape (N,)
        True target bearing after one step of the learned command (split into
        joint rates by the stage's synergy), rad.
    mpc_bearing : numpy.ndarray, shape (N,)
        True target bearing after one step of the MPC's command, rad.
    mpc_ok : numpy.ndarray of bool, shape (N,)
        Whether each MPC solve succeeded (else its fallback was used).
    """

    learned: np.ndarray
    mpc: np.ndarray
    error: np.ndarray
    rmse: float
    max_abs: float
    learned_bearing: np.ndarray
    mpc_bearing: np.ndarray
    mpc_ok: np.ndarray


def _check_states(states: Any, locomotion: Any) -> tuple[np.ndarray, np.ndarray]:
    x = check_array("states", states, last=(6,), ndim=2)
    n = x.shape[0]
    if n < 1:
        raise ValueError(f"states must hold at least one state, got shape {x.shape}")
    u_m = check_array("locomotion", locomotion, last=(2,), ndim=2)
    if u_m.shape[0] != n:
        raise ValueError(f"locomotion must have shape ({n}, 2) like states, got shape {u_m.shape}")
    return x, u_m


def _check_abilities(abilities: Any) -> Abilities:
    if not isinstance(abilities, Abilities):
        raise TypeError(f"abilities must be an Abilities, got {type(abilities).__name__}")
    return abilities


def _inputs(locomotion: np.ndarray, joint_rates: np.ndarray) -> np.ndarray:
    u = np.zeros(locomotion.shape[:-1] + (5,))
    u[..., :2] = locomotion
    u[..., 2:4] = joint_rates
    return u


def compare_forward(
    forward: ForwardModelLike,
    model: RobotModel,
    states: Any,
    locomotion: Any,
    gaze_rate: Any,
    abilities: Abilities,
) -> ForwardComparison:
    """Compare a forward model's predicted bearings with the analytic ``g(f(x, u))``.

    Parameters
    ----------
    forward : ForwardModelLike
        Object with ``predict_bearings(y_prev, u_m, u_v)`` (see the module docstring).
    model : RobotModel
        The explicit model giving the analytic answer.
    states : array_like, shape (N, 6)
        States on which to compare.
    locomotion : array_like, shape (N, 2)
        Locomotion ``(v, omega)`` executed at each state, m/s and rad/s.
    gaze_rate : array_like, shape (N,)
        Gaze command ``u_v`` at each state, rad/s.
    abilities : Abilities
        The stage: the synergy that splits ``u_v`` into turret and pan rates,
        and what the network receives of the locomotion.

    Returns
    -------
    ForwardComparison

    Notes
    -----
    With :math:`y = b(x)` the bearings, :math:`u = (u_m, \\sigma(u_v), 0)` where
    :math:`\\sigma` is the synergy (:meth:`Abilities.joint_rates`), the analytic
    answer is :math:`b(f(x, u))` and the learned one
    :math:`F(y, e(u_m), u_v)` with :math:`e` the efference copy
    (:meth:`Abilities.efference_copy`). Errors are wrapped to
    :math:`[-\\pi, \\pi)`.
    """
    if not callable(getattr(forward, "predict_bearings", None)):
        raise TypeError(
            f"forward must have a predict_bearings(y_prev, u_m, u_v) method, got"
            f" {type(forward).__name__}"
        )
    if not isinstance(model, RobotModel):
        raise TypeError(f"model must be a RobotModel, got {type(model).__name__}")
    x, u_m = _check_states(states, locomotion)
    n, m = x.shape[0], model.n_landmarks
    u_v = check_array("gaze_rate", gaze_rate, last=(n,), ndim=1)
    ab = _check_abilities(abilities)
    y_prev = model.bearing(x)
    analytic = model.bearing(model.f(x, _inputs(u_m, ab.joint_rates(u_v))))
    learned = check_array(
        "forward.predict_bearings(...)",
        forward.predict_bearings(y_prev, ab.efference_copy(u_m), u_v.copy()),
    )
    if learned.shape != (n, m):
        raise ValueError(
            f"forward.predict_bearings(...) must return shape ({n}, {m}), got {learned.shape}"
        )
    err = wrap_angle(learned - analytic)
    return ForwardComparison(
        learned=frozen_array(learned),
        analytic=frozen_array(analytic),
        error=frozen_array(err),
        rmse=frozen_array(np.sqrt(np.mean(err * err, axis=0))),
        max_abs=frozen_array(np.max(np.abs(err), axis=0)),
        rmse_total=float(np.sqrt(np.mean(err * err))),
    )


def compare_inverse(
    inverse: InverseModelLike,
    controller: GazeMPC,
    states: Any,
    locomotion: Any,
    target: int,
    abilities: Abilities,
) -> InverseComparison:
    """Compare an inverse model's gaze commands with the MPC's on the same states.

    Parameters
    ----------
    inverse : InverseModelLike
        Object with ``command(y_prev, u_m)`` (see the module docstring).
    controller : GazeMPC
        The optimal controller; its ``model`` gives the bearings and the
        one-step outcomes.
    states : array_like, shape (N, 6)
        States on which to compare.
    locomotion : array_like, shape (N, 2)
        Locomotion ``(v, omega)`` executed at each state, m/s and rad/s.
    target : int
        Slot of the target cup.
    abilities : Abilities
        The stage: both the network and the MPC receive the efference copy
        only when the locomotion is self-produced, and the turret serves the
        MPC only when the body rotates.

    Returns
    -------
    InverseComparison

    Notes
    -----
    Both sides get the same information: the bearings :math:`b(x)` (the MPC
    the full state, which carries no more about the target than bearings and
    ranges do) and the efference copy :math:`e(u_m)`. The network's command
    :math:`I(b(x), e(u_m))` is split by the synergy; the MPC chooses its own
    split. Each is then applied with the real locomotion to report the target
    bearing one step later.
    """
    if not callable(getattr(inverse, "command", None)):
        raise TypeError(
            f"inverse must have a command(y_prev, u_m) method, got {type(inverse).__name__}"
        )
    if not isinstance(controller, GazeMPC):
        raise TypeError(f"controller must be a GazeMPC, got {type(controller).__name__}")
    x, u_m = _check_states(states, locomotion)
    ab = _check_abilities(abilities)
    model = controller.model
    n, m = x.shape[0], model.n_landmarks
    t = check_int("target", target, minimum=0)
    if t >= m:
        raise ValueError(f"target must be < the number of cups {m}, got {t}")
    seen = ab.efference_copy(u_m)
    y_prev = model.bearing(x)
    learned = check_array("inverse.command(...)", inverse.command(y_prev, seen.copy()))
    if learned.shape != (n,):
        raise ValueError(f"inverse.command(...) must return shape ({n},), got {learned.shape}")
    mpc_rates = np.zeros((n, 2))
    ok = np.zeros(n, dtype=bool)
    for i in range(n):
        sol = controller.command(
            x[i], t, seen[i] if ab.self_locomotion else None,
            body_rotation=bool(ab.body_rotation),
        )
        mpc_rates[i] = sol.joint_rates
        ok[i] = sol.ok
    mpc = mpc_rates.sum(axis=-1)
    b_learned = model.bearing(model.f(x, _inputs(u_m, ab.joint_rates(learned))))[:, t]
    b_mpc = model.bearing(model.f(x, _inputs(u_m, mpc_rates)))[:, t]
    err = learned - mpc
    return InverseComparison(
        learned=frozen_array(learned),
        mpc=frozen_array(mpc),
        error=frozen_array(err),
        rmse=float(np.sqrt(np.mean(err * err))),
        max_abs=float(np.max(np.abs(err))),
        learned_bearing=frozen_array(b_learned),
        mpc_bearing=frozen_array(b_mpc),
        mpc_ok=frozen_array(ok, dtype=bool),
    )
