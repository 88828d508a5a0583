"""PyTorch modules of the forward and inverse models (imported on first use).

Importing this module imports PyTorch (about 2 s); the rest of
:mod:`mentaltrack.learners` does not.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from mentaltrack.dynamics import wrap_angle
from mentaltrack.learners.networks import Layout, NetworkSpec, Scaling

__all__ = ["ForwardModel", "InverseModel"]


def _act(name: str, z: torch.Tensor) -> torch.Tensor:
    return torch.tanh(z) if name == "tanh" else torch.sigmoid(z)


class _Perceptron(nn.Module):
    """One hidden layer, optional shortcut; scaled units in and out."""

    def __init__(self, layout: Layout, activation: str, dtype: torch.dtype) -> None:
        super().__init__()
        self.layout, self.activation = layout, activation
        self.hidden = nn.Linear(layout.n_in, layout.n_hidden, dtype=dtype)
        self.out = nn.Linear(layout.n_hidden, layout.n_out, dtype=dtype)
        self.skip = (nn.Linear(layout.n_in, layout.n_out, bias=False, dtype=dtype)
                     if layout.shortcut else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        o = self.out(_act(self.activation, self.hidden(x)))
        if self.skip is not None:
            o = o + self.skip(x)
        return o

    def load_flat(self, theta: np.ndarray) -> None:
        w1, wo = self.layout.views(np.asarray(theta, dtype=float))
        h, n = self.layout.n_hidden, self.layout.n_in
        dt = self.hidden.weight.dtype
        with torch.no_grad():
            self.hidden.weight.copy_(torch.as_tensor(w1[:n].T.copy(), dtype=dt))
            self.hidden.bias.copy_(torch.as_tensor(w1[n].copy(), dtype=dt))
            self.out.weight.copy_(torch.as_tensor(wo[:h].T.copy(), dtype=dt))
            self.out.bias.copy_(torch.as_tensor(wo[-1].copy(), dtype=dt))
            if self.skip is not None:
                self.skip.weight.copy_(torch.as_tensor(wo[h : h + n].T.copy(), dtype=dt))

    def flat(self, grads: bool = False) -> np.ndarray:
        def get(p: torch.Tensor) -> np.ndarray:
            t = p.grad if grads else p
            if t is None:
                return np.zeros(tuple(p.shape))
            return t.detach().cpu().double().numpy()

        w1 = np.concatenate([get(self.hidden.weight).T, get(self.hidden.bias)[None]])
        rows = [get(self.out.weight).T]
        if self.skip is not None:
            rows.append(get(self.skip.weight).T)
        rows.append(get(self.out.bias)[None])
        wo = np.concatenate(rows)
        return np.concatenate([w1.ravel(), wo.ravel()])


def _buffer(a: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=float).copy(), dtype=dtype)


class ForwardModel(nn.Module):
    """The forward model ``y_hat[n] = F(y[n-1], u_m[n-1], u_v[n-1])`` as a PyTorch module.

    Parameters
    ----------
    spec : NetworkSpec, optional
        Architecture (default ``NetworkSpec()``: the paper's 6-15-3).
    scaling : Scaling, optional
        Physical units to network units (default: identity scaling).
    dtype : torch.dtype, optional
        Parameter dtype (default ``torch.float64``).

    Notes
    -----
    ``forward`` works in physical units and is differentiable in its inputs
    and weights; :meth:`core` is the bare network in scaled units (what the
    trainer optimises). The weights are the trainer's, laid out as in
    :class:`~mentaltrack.learners.networks.Layout` (:meth:`flat_weights`).
    """

    # buffers (register_buffer): tensors, not the Tensor | Module of nn.Module.__getattr__
    input_offset: torch.Tensor
    input_scale: torch.Tensor
    output_offset: torch.Tensor
    output_scale: torch.Tensor

    def __init__(self, spec: NetworkSpec | None = None, scaling: Scaling | None = None,
                 dtype: Any = None) -> None:
        super().__init__()
        self.spec = NetworkSpec() if spec is None else spec
        if not isinstance(self.spec, NetworkSpec):
            raise TypeError(f"spec must be a NetworkSpec, got {type(self.spec).__name__}")
        m = self.spec.n_cups
        scaling = scaling or Scaling(np.zeros(m + 3), np.ones(m + 3), np.zeros(m), np.ones(m))
        if not isinstance(scaling, Scaling) or scaling.n_cups != m:
            raise ValueError(f"scaling must be a Scaling for {m} cups, got {scaling!r}")
        dtype = torch.float64 if dtype is None else dtype
        self.net = _Perceptron(self.spec.forward_layout, self.spec.activation, dtype)
        self.register_buffer("input_offset", _buffer(scaling.input_offset, dtype))
        self.register_buffer("input_scale", _buffer(scaling.input_scale, dtype))
        self.register_buffer("output_offset", _buffer(scaling.output_offset, dtype))
        self.register_buffer("output_scale", _buffer(scaling.output_scale, dtype))

    @classmethod
    def from_pair(cls, pair: Any, dtype: Any = None) -> ForwardModel:
        """The forward model of a :class:`~mentaltrack.learners.LearnedPair`.

        Parameters
        ----------
        pair : LearnedPair
            Trained networks.
        dtype : torch.dtype, optional
            Parameter dtype (default ``torch.float64``).

        Returns
        -------
        ForwardModel
        """
        module = cls(pair.spec, pair.scaling, dtype)
        module.net.load_flat(pair.forward_weights)
        return module

    def core(self, x: torch.Tensor) -> torch.Tensor:
        """The network in scaled units.

        Parameters
        ----------
        x : torch.Tensor, shape (..., m + 3)
            Scaled inputs.

        Returns
        -------
        torch.Tensor, shape (..., m)
            Scaled outputs.
        """
        return self.net(x)

    def forward(self, y_prev: torch.Tensor, u_m: torch.Tensor, u_v: torch.Tensor
                ) -> torch.Tensor:
        """Predicted bearings, physical units.

        Parameters
        ----------
        y_prev : torch.Tensor, shape (..., m)
            Bearings, rad.
        u_m : torch.Tensor, shape (..., 2)
            Locomotion input, m/s and rad/s.
        u_v : torch.Tensor, shape (...)
            Gaze command, rad/s.

        Returns
        -------
        torch.Tensor, shape (..., m)
            ``y_hat``, rad, wrapped to ``[-pi, pi)`` as
            :meth:`LearnedPair.predict_bearings` wraps it (the wrap's
            derivative is 1 everywhere but at the jump, so it stays
            differentiable).
        """
        x = torch.cat([y_prev, u_m, u_v.unsqueeze(-1)], dim=-1)
        o = self.core((x - self.input_offset) / self.input_scale)
        base = y_prev if self.spec.residual else 0.0
        return wrap_angle(base + self.output_offset + self.output_scale * o)

    def flat_weights(self, grads: bool = False) -> np.ndarray:
        """The weights (or their gradients) in the trainer's flat layout.

        Parameters
        ----------
        grads : bool
            Return the ``.grad`` of each parameter instead (zeros where None).

        Returns
        -------
        numpy.ndarray, shape (P_f,)
        """
        return self.net.flat(grads)


class InverseModel(nn.Module):
    """The inverse model ``u_v[n-1] = I(y[n-1], u_m[n-1])`` as a PyTorch module.

    Parameters
    ----------
    spec : NetworkSpec, optional
        Architecture (default ``NetworkSpec()``: the paper's 5-15-1).
    scaling : Scaling, optional
        The forward model's scaling, whose first ``m + 2`` inputs and gaze
        command entries the inverse model uses (default: identity).
    dtype : torch.dtype, optional
        Parameter dtype (default ``torch.float64``).
    """

    # buffers (register_buffer): tensors, not the Tensor | Module of nn.Module.__getattr__
    input_offset: torch.Tensor
    input_scale: torch.Tensor
    command_offset: torch.Tensor
    command_scale: torch.Tensor

    def __init__(self, spec: NetworkSpec | None = None, scaling: Scaling | None = None,
                 dtype: Any = None) -> None:
        super().__init__()
        self.spec = NetworkSpec() if spec is None else spec
        if not isinstance(self.spec, NetworkSpec):
            raise TypeError(f"spec must be a NetworkSpec, got {type(self.spec).__name__}")
        m = self.spec.n_cups
        scaling = scaling or Scaling(np.zeros(m + 3), np.ones(m + 3), np.zeros(m), np.ones(m))
        if not isinstance(scaling, Scaling) or scaling.n_cups != m:
            raise ValueError(f"scaling must be a Scaling for {m} cups, got {scaling!r}")
        dtype = torch.float64 if dtype is None else dtype
        self.net = _Perceptron(self.spec.inverse_layout, self.spec.activation, dtype)
        k = m + 2
        self.register_buffer("input_offset", _buffer(scaling.input_offset[:k], dtype))
        self.register_buffer("input_scale", _buffer(scaling.input_scale[:k], dtype))
        self.register_buffer("command_offset", _buffer(scaling.input_offset[-1:], dtype))
        self.register_buffer("command_scale", _buffer(scaling.input_scale[-1:], dtype))

    @classmethod
    def from_pair(cls, pair: Any, dtype: Any = None) -> InverseModel:
        """The inverse model of a :class:`~mentaltrack.learners.LearnedPair`.

        Parameters
        ----------
        pair : LearnedPair
            Trained networks.
        dtype : torch.dtype, optional
            Parameter dtype (default ``torch.float64``).

        Returns
        -------
        InverseModel
        """
        module = cls(pair.spec, pair.scaling, dtype)
        module.net.load_flat(pair.inverse_weights)
        return module

    def core(self, x: torch.Tensor) -> torch.Tensor:
        """The network in scaled units.

        Parameters
        ----------
        x : torch.Tensor, shape (..., m + 2)
            Scaled inputs.

        Returns
        -------
        torch.Tensor, shape (..., 1)
            The gaze command in the forward model's scaled units.
        """
        return self.net(x)

    def forward(self, y_prev: torch.Tensor, u_m: torch.Tensor) -> torch.Tensor:
        """The gaze command, physical units.

        Parameters
        ----------
        y_prev : torch.Tensor, shape (..., m)
            Bearings, rad.
        u_m : torch.Tensor, shape (..., 2)
            Locomotion input, m/s and rad/s.

        Returns
        -------
        torch.Tensor, shape (...)
            ``u_v``, rad/s.
        """
        x = torch.cat([y_prev, u_m], dim=-1)
        o = self.core((x - self.input_offset) / self.input_scale)
        return (self.command_offset + self.command_scale * o)[..., 0]

    def flat_weights(self, grads: bool = False) -> np.ndarray:
        """The weights (or their gradients) in the trainer's flat layout.

        Parameters
        ----------
        grads : bool
            Return the ``.grad`` of each parameter instead (zeros where None).

        Returns
        -------
        numpy.ndarray, shape (P_i,)
        """
        return self.net.flat(grads)
