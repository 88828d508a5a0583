"""One run's trained pair of networks: the forward and the inverse model.

A :class:`LearnedPair` is what training produces per run and what the learned
mental tracker (:class:`mentaltrack.trackers.LearnedTracker`) runs on: the flat
weights of both networks, their :class:`~mentaltrack.learners.networks.Scaling`,
the architecture, the target slot and the abilities it was trained in. It
evaluates both networks with NumPy (no PyTorch import), in physical units,
batched over leading axes, and gives the equivalent PyTorch modules on demand.
It satisfies the ``ForwardModelLike`` and ``InverseModelLike`` protocols of
:mod:`mentaltrack.trackers.compare`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import Abilities, wrap_angle
from mentaltrack.dynamics._validation import check_array, check_finite_scalar, check_int
from mentaltrack.learners.networks import NetworkSpec, Scaling

__all__ = ["LearnedPair", "rescale_weights"]




def _readonly(a: Any, name: str, size: int) -> np.ndarray:
    arr = check_array(name, a, ndim=1).copy()
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class LearnedPair:
    """The trained forward and inverse models of one run.

    Parameters
    ----------
    spec : NetworkSpec
        Architecture of both networks.
    forward_weights : array_like, shape (P_f,)
        Flat forward-model weights (layout ``spec.forward_layout``).
    inverse_weights : array_like, shape (P_i,)
        Flat inverse-model weights (layout ``spec.inverse_layout``).
    scaling : Scaling
        Physical units to network units and back.
    abilities : Abilities
        The abilities the pair was trained in.
    target : int
        Slot of the target cup whose bearing the inverse model drives to
        ``desired_bearing``.
    desired_bearing : float
        The desired sensation ``y*`` of the target, rad (0: centre of view).

    Notes
    -----
    Forward model, with :math:`\\tilde x = (x - \\mu)/\\sigma` the scaled
    input :math:`x = (y, u_m, u_v)` and :math:`N_f` the network:
    :math:`\\hat y = \\beta + c + s \\circ N_f(\\tilde x)`, with
    :math:`\\beta = y` for a residual network (else 0), wrapped to
    :math:`[-\\pi, \\pi)`. Inverse model: :math:`u_v = \\mu_{u} + \\sigma_{u}
    N_i(\\tilde x_{1..m+2})`, in the forward model's scaling of :math:`u_v`.
    """

    spec: NetworkSpec
    forward_weights: Any
    inverse_weights: Any
    scaling: Scaling
    abilities: Abilities
    target: int = 0
    desired_bearing: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.spec, NetworkSpec):
            raise TypeError(f"spec must be a NetworkSpec, got {type(self.spec).__name__}")
        if not isinstance(self.scaling, Scaling):
            raise TypeError(f"scaling must be a Scaling, got {type(self.scaling).__name__}")
        if not isinstance(self.abilities, Abilities):
            raise TypeError(f"abilities must be an Abilities, got {type(self.abilities).__name__}")
        if self.scaling.n_cups != self.spec.n_cups:
            raise ValueError(
                f"scaling is for {self.scaling.n_cups} cups but spec.n_cups is {self.spec.n_cups}"
            )
        object.__setattr__(self, "forward_weights", _readonly(
            self.forward_weights, "forward_weights", self.spec.forward_layout.size))
        object.__setattr__(self, "inverse_weights", _readonly(
            self.inverse_weights, "inverse_weights", self.spec.inverse_layout.size))
        t = check_int("target", self.target, minimum=0)
        if t >= self.spec.n_cups:
            raise ValueError(f"target must be < n_cups = {self.spec.n_cups}, got {t}")
        object.__setattr__(self, "target", t)
        object.__setattr__(
            self, "desired_bearing", check_finite_scalar("desired_bearing", self.desired_bearing)
        )

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return self.spec.n_cups

    # ------------------------------------------------------------ evaluation
    def _inputs(self, y: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        sc = self.scaling
        k = self.n_cups + 2
        return (np.concatenate([y, u_m], axis=-1) - sc.input_offset[:k]) / sc.input_scale[:k]

    def command(self, y_prev: Any, u_m: Any) -> np.ndarray:
        """Inverse model: the gaze command that centres the target.

        Parameters
        ----------
        y_prev : array_like, shape (..., m)
            Bearings ``y[n-1]`` (slot order = cup identity), rad.
        u_m : array_like, shape (..., 2)
            Locomotion input ``(v, omega)`` (the efference copy, or zeros),
            m/s and rad/s; broadcast against ``y_prev``.

        Returns
        -------
        numpy.ndarray, shape (...)
            ``u_v[n-1]``, rad/s.
        """
        y = check_array("y_prev", y_prev, last=(self.n_cups,))
        u = check_array("u_m", u_m, last=(2,))
        return self._command(*_broadcast_rows(y, u))

    def _command(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`command` of checked float64 arrays of one batch shape, (..., m) and (..., 2)."""
        o = self.spec.inverse_layout.evaluate(
            self.inverse_weights, self._inputs(y, u), self.spec.activation
        )[..., 0]
        sc = self.scaling
        return sc.input_offset[-1] + sc.input_scale[-1] * o

    def predict_bearings(self, y_prev: Any, u_m: Any, u_v: Any) -> np.ndarray:
        """Forward model: the bearings after one step of the commands.

        Parameters
        ----------
        y_prev : array_like, shape (..., m)
            Bearings ``y[n-1]``, rad.
        u_m : array_like, shape (..., 2)
            Locomotion input (efference copy or zeros), m/s and rad/s.
        u_v : array_like, shape (...)
            Gaze command, rad/s.

        Returns
        -------
        numpy.ndarray, shape (..., m)
            ``y_hat[n]``, rad, wrapped to ``[-pi, pi)``.
        """
        y = check_array("y_prev", y_prev, last=(self.n_cups,))
        u = check_array("u_m", u_m, last=(2,))
        v = check_array("u_v", u_v)
        y, u = _broadcast_rows(y, u)
        return self._predict_bearings(y, u, np.broadcast_to(v, y.shape[:-1]))

    def _predict_bearings(self, y: np.ndarray, u: np.ndarray, v: Any) -> np.ndarray:
        """:meth:`predict_bearings` of checked float64 arrays of one batch shape.

        ``y`` (..., m), ``u`` (..., 2) and ``v`` (...), a float for one row.
        """
        sc = self.scaling
        x = np.concatenate([self._inputs(y, u), ((v - sc.input_offset[-1])
                                                 / sc.input_scale[-1])[..., None]], axis=-1)
        o = self.spec.forward_layout.evaluate(self.forward_weights, x, self.spec.activation)
        base = y if self.spec.residual else 0.0
        return wrap_angle(base + sc.output_offset + sc.output_scale * o)

    # --------------------------------------------------------------- torch
    def forward_module(self, dtype: Any = None) -> Any:
        """The forward model as a PyTorch module with these weights.

        Parameters
        ----------
        dtype : torch.dtype, optional
            Parameter dtype (default ``torch.float64``).

        Returns
        -------
        mentaltrack.learners.ForwardModel
        """
        from mentaltrack.learners._torch import ForwardModel

        return ForwardModel.from_pair(self, dtype=dtype)

    def inverse_module(self, dtype: Any = None) -> Any:
        """The inverse model as a PyTorch module with these weights.

        Parameters
        ----------
        dtype : torch.dtype, optional
            Parameter dtype (default ``torch.float64``).

        Returns
        -------
        mentaltrack.learners.InverseModel
        """
        from mentaltrack.learners._torch import InverseModel

        return InverseModel.from_pair(self, dtype=dtype)

    # ---------------------------------------------------------------- files
    def save(self, path: Any) -> None:
        """Write the pair to one file, atomically (see :func:`mentaltrack.learners.save_pairs`).

        Parameters
        ----------
        path : str or path-like
            Destination (``.npz``).
        """
        from mentaltrack.learners.io import save_pairs

        save_pairs(path, [self])

    @classmethod
    def load(cls, path: Any, *, spec: NetworkSpec | None = None) -> LearnedPair:
        """Read a pair written by :meth:`save`.

        Parameters
        ----------
        path : str or path-like
            The file.
        spec : NetworkSpec, optional
            The architecture expected; a file made for another one raises
            ``ValueError``.

        Returns
        -------
        LearnedPair
        """
        from mentaltrack.learners.io import load_pairs

        pairs = load_pairs(path, spec=spec)
        if len(pairs) != 1:
            raise ValueError(f"{path} holds {len(pairs)} pairs, expected exactly 1")
        return pairs[0]

    def with_weights(self, forward_weights: Any, inverse_weights: Any) -> LearnedPair:
        """A copy with other weights (same architecture, scaling and abilities).

        Parameters
        ----------
        forward_weights : array_like, shape (P_f,)
            New forward-model weights.
        inverse_weights : array_like, shape (P_i,)
            New inverse-model weights.

        Returns
        -------
        LearnedPair
        """
        return LearnedPair(self.spec, forward_weights, inverse_weights, self.scaling,
                           self.abilities, self.target, self.desired_bearing)


def _broadcast_rows(y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lead = np.broadcast_shapes(y.shape[:-1], u.shape[:-1])
    return (np.broadcast_to(y, lead + y.shape[-1:]), np.broadcast_to(u, lead + u.shape[-1:]))


def rescale_weights(
    spec: NetworkSpec,
    forward_weights: Any,
    inverse_weights: Any,
    old: Scaling,
    new: Scaling,
) -> tuple[np.ndarray, np.ndarray]:
    """Re-express both networks' weights for another scaling, keeping their functions.

    Used to warm-start a stage from the previous stage's networks when the new
    experience has other statistics (curriculum): the networks compute exactly
    the same physical mapping before and after.

    Parameters
    ----------
    spec : NetworkSpec
        Architecture.
    forward_weights : array_like, shape (P_f,)
        Forward-model weights for ``old``.
    inverse_weights : array_like, shape (P_i,)
        Inverse-model weights for ``old``.
    old, new : Scaling
        The scaling the weights were made for, and the one wanted.

    Returns
    -------
    forward_weights, inverse_weights : numpy.ndarray
        Weights for ``new``, shapes (P_f,) and (P_i,).

    Notes
    -----
    With :math:`D = \\sigma_{new}/\\sigma_{old}` and :math:`\\delta =
    (\\mu_{new} - \\mu_{old})/\\sigma_{old}` the old scaled input is
    :math:`D\\tilde x_{new} + \\delta`, so :math:`W_1 \\to D W_1`,
    :math:`b_1 \\to b_1 + W_1^T\\delta` (likewise the shortcut), and an output
    :math:`c + s\\,o` is kept by :math:`o_{new} = (c_{old} - c_{new} + s_{old}
    o_{old})/s_{new}`.

    An input marked ``old.constant`` (it never varied in the old experience:
    the locomotion input before self-locomotion) carried no information, and
    its weights were never trained. It keeps them as they are, acting on the
    new standardised input (:math:`D = 1`, :math:`\\delta = (\\mu_{new} -
    \\mu_{old})/\\sigma_{new}`): the networks compute the same function on
    the old experience, and the new input starts with the strength of a fresh
    random connection instead of one shrunk by :math:`\\sigma_{new}` (which
    leaves a warm-started forward model stuck without the new input's effect).
    """
    for name, s in (("old", old), ("new", new)):
        if not isinstance(s, Scaling) or s.n_cups != spec.n_cups:
            raise ValueError(f"{name} must be a Scaling for {spec.n_cups} cups, got {s!r}")
    wf = _readonly(forward_weights, "forward_weights", spec.forward_layout.size).astype(float)
    wi = _readonly(inverse_weights, "inverse_weights", spec.inverse_layout.size).astype(float)
    shift = new.input_offset - old.input_offset
    d = np.where(old.constant, 1.0, new.input_scale / old.input_scale)
    delta = np.where(old.constant, shift / new.input_scale, shift / old.input_scale)
    # inverse-model output (u_v in the forward model's scaling)
    k_u = old.input_scale[-1] / new.input_scale[-1]
    c_u = (old.input_offset[-1] - new.input_offset[-1]) / new.input_scale[-1]
    out_f = _rescale_net(spec.forward_layout, wf.copy(), d, delta,
                         old.output_scale / new.output_scale,
                         (old.output_offset - new.output_offset) / new.output_scale)
    k = spec.n_cups + 2
    out_i = _rescale_net(spec.inverse_layout, wi.copy(), d[:k], delta[:k],
                         np.array([k_u]), np.array([c_u]))
    return out_f, out_i


def _rescale_net(layout: Any, theta: np.ndarray, d: np.ndarray, delta: np.ndarray,
                 k_out: np.ndarray, c_out: np.ndarray) -> np.ndarray:
    w1, wo = layout.views(theta)
    n, h = layout.n_in, layout.n_hidden
    w1_in = w1[:n].copy()
    w1[n] = w1[n] + delta @ w1_in
    w1[:n] = d[:, None] * w1_in
    bias = wo[-1].copy()
    if layout.shortcut:
        ws = wo[h : h + n].copy()
        bias = bias + delta @ ws
        wo[h : h + n] = d[:, None] * ws * k_out
    wo[:h] = wo[:h] * k_out
    wo[-1] = bias * k_out + c_out
    return theta
