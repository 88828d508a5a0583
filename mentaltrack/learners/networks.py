"""Architecture, weight layout and input/output scaling of the Jordan--Rumelhart networks.

The paper's two networks (Hiraki, Sashima & Phillips, section 3.2):

- the **forward model** (default 6-15-3) maps the three cup bearings
  ``y[n-1]``, the locomotion input ``u_m[n-1] = (v, omega)`` and the gaze
  command ``u_v[n-1]`` to the predicted bearings ``y_hat[n]``;
- the **inverse model** (default 5-15-1) maps ``y[n-1]`` and ``u_m[n-1]`` to
  the gaze command ``u_v[n-1]`` that brings the target to the centre of view.

Both are one-hidden-layer perceptrons. This module fixes how their weights are
laid out in one flat vector (the form the batched trainer of
:mod:`mentaltrack.learners.training` and the files of
:mod:`mentaltrack.learners.io` use), evaluates them with NumPy, and holds the
affine scaling between physical units and the networks' units
(:class:`Scaling`). The PyTorch modules with the same weights are
:class:`mentaltrack.learners.ForwardModel` and
:class:`mentaltrack.learners.InverseModel`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_int

__all__ = ["ACTIVATIONS", "NetworkSpec", "Layout", "Scaling"]

#: Hidden-unit activation functions the networks support.
ACTIVATIONS: tuple[str, ...] = ("tanh", "logistic")


def _activate(name: str, z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Hidden activation ``a = act(z)`` (private helper shared with the trainer)."""
    if name == "tanh":
        return np.tanh(z, out=out)
    # logistic, written through tanh: exact identity, no overflow for large |z|
    a = np.tanh(z * 0.5, out=out)
    a *= 0.5
    a += 0.5
    return a


def _activation_slope(name: str, a: np.ndarray) -> np.ndarray:
    """Derivative of the activation expressed in its output ``a``."""
    if name == "tanh":
        return 1.0 - a * a
    return a * (1.0 - a)


@dataclass(frozen=True)
class NetworkSpec:
    """Architecture of the forward and inverse networks.

    Parameters
    ----------
    n_cups : int
        Number of cups ``m`` (bearings in and out); the paper's 3.
    hidden : int
        Hidden units of the forward model; the paper's 15.
    inverse_hidden : int
        Hidden units of the inverse model; the paper's 15.
    activation : {"tanh", "logistic"}
        Hidden-unit activation of both networks. The paper does not say;
        ``tanh`` is the default (zero-centred, the usual choice for
        regression), ``logistic`` the classic sigmoid.
    residual : bool
        Whether the forward model predicts the *change* of the bearings,
        ``y_hat[n] = y[n-1] + Delta`` (default), instead of the bearings
        themselves. A choice on top of the paper's sizes: the change per
        step is small (a degree or less) and the identity is exact, so the
        network spends its precision on what moves.
    shortcut : bool
        Whether each network also has direct (linear) input-to-output
        connections besides its hidden layer (default). Another choice on top
        of the paper's sizes: the effect of the gaze command on every bearing
        is linear, and with the shortcut it is learnt exactly instead of
        through the curvature of the hidden units, which keeps the many steps
        of mental tracking from drifting.

    Notes
    -----
    Forward model: ``n_in = m + 3`` inputs (bearings, ``v``, ``omega``,
    ``u_v``), ``m`` outputs. Inverse model: ``m + 2`` inputs (bearings, ``v``,
    ``omega``), 1 output. With the defaults these are the paper's 6-15-3 and
    5-15-1. In the networks' (scaled) units a layer computes

    .. math::

        a = \\sigma(W_1^T x + b_1),\\qquad
        o = W_2^T a + W_s^T x + b_2,

    with :math:`W_s = 0` (absent) without the shortcut.
    """

    n_cups: int = 3
    hidden: int = 15
    inverse_hidden: int = 15
    activation: str = "tanh"
    residual: bool = True
    shortcut: bool = True

    def __post_init__(self) -> None:
        for name in ("n_cups", "hidden", "inverse_hidden"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), minimum=1))
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        for name in ("residual", "shortcut"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {value!r}")
            object.__setattr__(self, name, bool(value))

    @property
    def forward_layout(self) -> Layout:
        """Weight layout of the forward model (``m + 3`` in, ``m`` out)."""
        return Layout(self.n_cups + 3, self.hidden, self.n_cups, self.shortcut)

    @property
    def inverse_layout(self) -> Layout:
        """Weight layout of the inverse model (``m + 2`` in, 1 out)."""
        return Layout(self.n_cups + 2, self.inverse_hidden, 1, self.shortcut)

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {
            "n_cups": self.n_cups,
            "hidden": self.hidden,
            "inverse_hidden": self.inverse_hidden,
            "activation": self.activation,
            "residual": self.residual,
            "shortcut": self.shortcut,
        }


@dataclass(frozen=True)
class Layout:
    """Where each weight of a one-hidden-layer network lives in its flat vector.

    Parameters
    ----------
    n_in : int
        Inputs ``I``.
    n_hidden : int
        Hidden units ``H``.
    n_out : int
        Outputs ``O``.
    shortcut : bool
        Whether the network has direct input-to-output weights.

    Notes
    -----
    The flat vector is ``[W1a.ravel(), Wo.ravel()]`` with

    - ``W1a``, shape ``(I + 1, H)``: rows ``0..I-1`` the input-to-hidden
      weights, row ``I`` the hidden biases (the input is augmented with a 1);
    - ``Wo``, shape ``(H + S + 1, O)`` with ``S = I`` (shortcut) or 0: rows
      ``0..H-1`` the hidden-to-output weights, then the shortcut weights, then
      the output biases.
    """

    n_in: int
    n_hidden: int
    n_out: int
    shortcut: bool

    @property
    def n_first(self) -> int:
        """Size of the first block ``(I + 1) H``."""
        return (self.n_in + 1) * self.n_hidden

    @property
    def n_rows_out(self) -> int:
        """Rows of the output block, ``H + S + 1``."""
        return self.n_hidden + (self.n_in if self.shortcut else 0) + 1

    @property
    def size(self) -> int:
        """Number of weights ``P``."""
        return self.n_first + self.n_rows_out * self.n_out

    def views(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(W1a, Wo)`` as views of a flat vector (any leading batch axes).

        Parameters
        ----------
        theta : numpy.ndarray, shape (..., P)
            Flat weights.

        Returns
        -------
        W1a : numpy.ndarray, shape (..., I + 1, H)
        Wo : numpy.ndarray, shape (..., H + S + 1, O)
        """
        lead = theta.shape[:-1]
        w1 = theta[..., : self.n_first].reshape(lead + (self.n_in + 1, self.n_hidden))
        wo = theta[..., self.n_first :].reshape(lead + (self.n_rows_out, self.n_out))
        return w1, wo

    def init(self, rng: np.random.Generator) -> np.ndarray:
        """Random initial weights, shape (P,).

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the draws.

        Returns
        -------
        numpy.ndarray, shape (P,)

        Notes
        -----
        PyTorch's default for ``nn.Linear``: weights and biases of a layer
        uniform in :math:`\\pm 1/\\sqrt{\\text{fan-in}}`; the shortcut starts
        at zero (the network starts as a plain perceptron).
        """
        k1 = 1.0 / math.sqrt(self.n_in)
        k2 = 1.0 / math.sqrt(self.n_hidden)
        w1 = rng.uniform(-k1, k1, size=(self.n_in + 1, self.n_hidden))
        w2 = rng.uniform(-k2, k2, size=(self.n_hidden, self.n_out))
        b2 = rng.uniform(-k2, k2, size=(1, self.n_out))
        rows = [w2]
        if self.shortcut:
            rows.append(np.zeros((self.n_in, self.n_out)))
        rows.append(b2)
        return np.concatenate([w1.ravel(), np.concatenate(rows).ravel()])

    def evaluate(self, theta: np.ndarray, x: np.ndarray, activation: str) -> np.ndarray:
        """Network output in scaled units (NumPy, float64).

        Parameters
        ----------
        theta : numpy.ndarray, shape (P,)
            Flat weights.
        x : numpy.ndarray, shape (..., I)
            Scaled inputs.
        activation : str
            One of :data:`ACTIVATIONS`.

        Returns
        -------
        numpy.ndarray, shape (..., O)
        """
        w1, wo = self.views(theta)
        h = self.n_hidden
        a = _activate(activation, x @ w1[:-1] + w1[-1])
        o = a @ wo[:h] + wo[-1]
        if self.shortcut:
            o = o + x @ wo[h : h + self.n_in]
        return o


@dataclass(frozen=True, eq=False)
class Scaling:
    """Affine map between physical units and the networks' units, for one run.

    Parameters
    ----------
    input_offset, input_scale : array_like, shape (m + 3,)
        Forward-model input ``(bearings (rad), v (m/s), omega (rad/s), u_v
        (rad/s))`` in network units is ``(input - offset) / scale``. The
        inverse model uses the first ``m + 2`` entries for its inputs, and its
        output is the gaze command in the forward model's units:
        ``u_v = input_offset[-1] + input_scale[-1] * output``.
    output_offset, output_scale : array_like, shape (m,)
        Forward-model output: ``y_hat = base + output_offset + output_scale *
        output``, rad, where ``base`` is ``y[n-1]`` for a residual network and
        0 otherwise.
    constant : array_like of bool, shape (m + 3,), optional
        Which inputs never varied in the data the scaling was made from (the
        locomotion input without an efference copy); default none. A
        curriculum's next stage gives such inputs fresh weights
        (:func:`~mentaltrack.learners.rescale_weights`).

    Notes
    -----
    :meth:`standardize` (the default of the trainer) takes the offsets and
    scales from the training experience: mean and standard deviation of each
    input, standard deviation of each target (and its mean, without
    residual). Standardising matters here: the target's bearing varies a few
    degrees in training while the other cups' vary tens of degrees. An input
    that never varies (the locomotion input without an efference copy) gets
    its value as offset and scale 1 (it is 0 in network units) and is marked
    ``constant``.
    """

    input_offset: Any
    input_scale: Any
    output_offset: Any
    output_scale: Any
    constant: Any = None

    def __post_init__(self) -> None:
        io = check_array("input_offset", self.input_offset, ndim=1)
        n = io.shape[0]
        if n < 4:
            raise ValueError(f"input_offset must have shape (m + 3,) with m >= 1, got {io.shape}")
        m = n - 3
        arrays = {
            "input_offset": io,
            "input_scale": check_array("input_scale", self.input_scale, ndim=1),
            "output_offset": check_array("output_offset", self.output_offset, ndim=1),
            "output_scale": check_array("output_scale", self.output_scale, ndim=1),
        }
        for name, want in (("input_scale", n), ("output_offset", m), ("output_scale", m)):
            if arrays[name].shape != (want,):
                raise ValueError(f"{name} must have shape ({want},), got {arrays[name].shape}")
        for name in ("input_scale", "output_scale"):
            if not (arrays[name] > 0).all():
                raise ValueError(f"{name} must be > 0 everywhere, got {arrays[name]!r}")
        if self.constant is None:
            const = np.zeros(n, dtype=bool)
        else:
            const = np.asarray(self.constant)
            if const.shape != (n,) or const.dtype != np.bool_:
                raise ValueError(f"constant must be a bool array of shape ({n},), got "
                                 f"{self.constant!r}")
        arrays["constant"] = const
        for name, arr in arrays.items():
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return int(self.output_scale.shape[0])

    @classmethod
    def standardize(cls, inputs: Any, targets: Any, *, residual: bool) -> Scaling:
        """Scaling from data: each input standardised, each target scaled.

        Parameters
        ----------
        inputs : array_like, shape (N, m + 3)
            Forward-model inputs in physical units.
        targets : array_like, shape (N, m)
            What the forward model's output stands for: the change of the
            bearings (``residual``) or the next bearings, rad.
        residual : bool
            Whether the targets are changes (their offset is then 0, so that
            "no change" is the network's zero).

        Returns
        -------
        Scaling
        """
        x = check_array("inputs", inputs, ndim=2)
        t = check_array("targets", targets, ndim=2)
        if x.shape[0] < 2 or t.shape[0] != x.shape[0] or x.shape[1] != t.shape[1] + 3:
            raise ValueError(
                "inputs and targets must have shapes (N, m + 3) and (N, m) with N >= 2, got "
                f"{x.shape} and {t.shape}"
            )
        mean, std = x.mean(axis=0), x.std(axis=0)
        still = std <= 1e-12 * np.maximum(1.0, np.abs(mean))
        scale = np.where(still, 1.0, std)
        t_std = t.std(axis=0)
        t_std = np.where(t_std > 0, t_std, 1.0)
        t_off = np.zeros(t.shape[1]) if residual else t.mean(axis=0)
        return cls(mean, scale, t_off, t_std, still)

    @classmethod
    def from_limits(cls, n_cups: int, params: Any, field_of_view: float, *,
                    residual: bool) -> Scaling:
        """Scaling fixed in advance from what the robot knows of itself.

        Online learning cannot standardise on its experience before it has
        had it; the robot's own limits give the scales instead, the same for
        every stage (so a curriculum needs no rescaling between stages).

        Parameters
        ----------
        n_cups : int
            Number of cups ``m``.
        params : RobotParams
            The robot's limits (``v_max``, ``omega_max``, ``pan_rate_max``,
            ``dt``).
        field_of_view : float
            Horizontal field of view of the camera, rad.
        residual : bool
            Whether the forward model predicts the change of the bearings.

        Returns
        -------
        Scaling
            Offsets 0. Input scales: half the field of view for the bearings
            (rad), ``v_max`` (m/s), ``omega_max`` (rad/s) and ``pan_rate_max``
            for the gaze command (rad/s). Output scales: ``pan_rate_max * dt``
            (the largest change of bearing the head alone makes in one step)
            for a residual network, half the field of view otherwise.
        """
        from mentaltrack.dynamics import RobotParams
        from mentaltrack.dynamics._validation import check_interval

        m = check_int("n_cups", n_cups, minimum=1)
        if not isinstance(params, RobotParams):
            raise TypeError(f"params must be a RobotParams, got {type(params).__name__}")
        half = 0.5 * check_interval("field_of_view", field_of_view, 0.0, 2 * math.pi)
        if not isinstance(residual, (bool, np.bool_)):
            raise TypeError(f"residual must be a bool, got {residual!r}")
        scale = np.array([half] * m + [params.v_max, params.omega_max, params.pan_rate_max])
        out = params.pan_rate_max * params.dt if residual else half
        return cls(np.zeros(m + 3), scale, np.zeros(m), np.full(m, out))

    def to_dict(self) -> dict:
        """The five arrays as lists (JSON-ready).

        Returns
        -------
        dict
        """
        return {k: getattr(self, k).tolist() for k in
                ("input_offset", "input_scale", "output_offset", "output_scale", "constant")}

    def same_as(self, other: Scaling) -> bool:
        """Whether two scalings are bit-identical.

        Parameters
        ----------
        other : Scaling
            The other scaling.

        Returns
        -------
        bool
        """
        return isinstance(other, Scaling) and all(
            np.array_equal(getattr(self, k), getattr(other, k))
            for k in ("input_offset", "input_scale", "output_offset", "output_scale",
                      "constant")
        )
