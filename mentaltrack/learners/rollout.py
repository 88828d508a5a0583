"""The forward model trained on K-step rollouts of itself: back-propagation through time.

Mental tracking runs the forward model on its own belief for hundreds of
steps without vision (:class:`~mentaltrack.trackers.LearnedTracker`), but the
distal teacher trains it on one-step errors only: a bias too small to see
under the camera's noise in one step adds up over a blind trip. The paper's
future work names the remedy of learning over time (DESIGN section 8); this
module is its simplest form. From a stretch of the robot's own stream
(:class:`~mentaltrack.learners.Sequences`), the forward model is run from the
first frame on its own predictions under the commands the robot issued,

.. math::

    \\hat y_0 = y_n, \\qquad
    \\hat y_{k+1} = F_\\theta(\\hat y_k,\\; u_m[n + k],\\; u_v[n + k]),
    \\qquad k = 0 \\dots K - 1,

and trained on the error of every predicted frame against the frame seen,
on the cups in view (:func:`rollout_loss`). The gradient flows back through
every step of the rollout (PyTorch autograd: back-propagation through time,
Werbos 1990), so the network learns what its own errors do to its next
predictions. The inverse model is not changed.

:class:`RolloutTeacher` is the scikit-learn-style trainer (hyperparameters in
``__init__``, :meth:`RolloutTeacher.fit` returns ``self``, learned state in
``pairs_`` and ``result_``); :class:`RolloutModel` is what it gives per run
-- the one-step networks it started from and the rollout-trained ones -- and
what ``learned-rollout`` stores.

PyTorch is imported inside the functions that use it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_int, check_interval, check_positive
from mentaltrack.learners import _fused
from mentaltrack.learners.experience import as_seed_sequences, derived_seed
from mentaltrack.learners.models import LearnedPair
from mentaltrack.learners.sequences import Sequences

__all__ = ["RolloutModel", "RolloutResult", "RolloutTeacher", "rollout_loss"]

#: Stream of a run's seed from which the rollout windows are drawn (derived_seed purpose).
_WINDOW_STREAM = 20


@dataclass(frozen=True, eq=False)
class RolloutModel:
    """One run's networks: the one-step pair and the same pair after rollout training.

    Parameters
    ----------
    base : LearnedPair
        The networks as the distal teacher trained them (one-step errors); a
        staged curriculum continues the next stage from these.
    pair : LearnedPair
        The same networks with the forward model trained on K-step rollouts
        of itself (same architecture, scaling, abilities and inverse model):
        what the ``learned-rollout`` tracker runs.
    """

    base: LearnedPair
    pair: LearnedPair

    def __post_init__(self) -> None:
        for name in ("base", "pair"):
            if not isinstance(getattr(self, name), LearnedPair):
                raise TypeError(f"{name} must be a LearnedPair, got "
                                f"{type(getattr(self, name)).__name__}")
        b, p = self.base, self.pair
        if p.spec != b.spec or not p.scaling.same_as(b.scaling) or p.target != b.target:
            raise ValueError("pair must have the architecture, scaling and target of base")
        if not np.array_equal(p.inverse_weights, b.inverse_weights):
            raise ValueError("pair must keep the inverse model of base (rollout training "
                             "changes the forward model only)")


@dataclass(frozen=True)
class RolloutResult:
    """How rollout training went, for every run.

    Attributes
    ----------
    curve : numpy.ndarray, shape (R, ceil(steps / record_every))
        Mean rollout loss per block of ``record_every`` optimiser steps, rad²
        (the mean squared error of the predicted bearings of the cups in
        view over the K predicted frames).
    initial_loss : numpy.ndarray, shape (R,)
        The loss of the first step (the one-step networks), rad².
    final_loss : numpy.ndarray, shape (R,)
        The mean loss of the last block, rad².
    steps : int
        Optimiser steps taken.
    horizon : int
        Steps ``K`` of each rollout.
    record_every : int
        Optimiser steps per point of ``curve``.
    wall_time : float
        Seconds for the whole batch.
    """

    curve: np.ndarray
    initial_loss: np.ndarray
    final_loss: np.ndarray
    steps: int
    horizon: int
    record_every: int
    wall_time: float


# ------------------------------------------------------------------ the network
def _runwise_matmul(a: Any, b: Any) -> Any:
    """Each run's matrix product, ``a[r] @ b[r]``, torch, differentiable.

    Parameters
    ----------
    a : torch.Tensor
        Shape (R, M, K).
    b : torch.Tensor
        Shape (R, K, N).

    Returns
    -------
    torch.Tensor
        Shape (R, M, N).

    Notes
    -----
    The product is an elementwise product summed over ``K``, not
    :func:`torch.bmm`: on the CPU PyTorch's batched product (MKL) rounds a
    run's result differently with other runs beside it, and with another
    memory alignment of its operands, so a run trained in a batch would not
    get its weights alone, bit for bit. The sum over ``K`` is the same
    reduction whatever the number of runs, in the forward pass and in the
    gradients.
    """
    return (a[..., :, :, None] * b[..., None, :, :]).sum(dim=-2)


def _torch_scaling(pairs: Sequence[LearnedPair], dtype: Any) -> dict:
    """The runs' scalings as tensors (R, 1, k), for the batched network."""
    import torch

    def stack(name: str) -> Any:
        return torch.tensor(np.stack([getattr(p.scaling, name) for p in pairs])[:, None, :],
                            dtype=dtype)

    return {k: stack(k) for k in ("input_offset", "input_scale", "output_offset",
                                  "output_scale")}


def _forward(pairs: Sequence[LearnedPair], weights: Any, sc: dict, y: Any, u_m: Any,
             u_v: Any) -> Any:
    """The forward models of all runs at once: ``F(y, u_m, u_v)``, torch, shape (R, B, m).

    ``weights`` (R, P_f) in the flat layout of :class:`~mentaltrack.learners.networks.Layout`;
    the same arithmetic as :meth:`LearnedPair.predict_bearings`.
    """
    import torch

    from mentaltrack.dynamics import wrap_angle

    spec = pairs[0].spec
    lay = spec.forward_layout
    r = weights.shape[0]
    n, h = lay.n_in, lay.n_hidden
    w1 = weights[:, : lay.n_first].reshape(r, n + 1, h)
    wo = weights[:, lay.n_first :].reshape(r, lay.n_rows_out, lay.n_out)
    x = (torch.cat([y, u_m, u_v[..., None]], dim=-1) - sc["input_offset"]) / sc["input_scale"]
    a = w1[:, n : n + 1] + _runwise_matmul(x, w1[:, :n])
    a = torch.tanh(a) if spec.activation == "tanh" else torch.sigmoid(a)
    o = wo[:, -1:] + _runwise_matmul(a, wo[:, :h])
    if lay.shortcut:
        o = o + _runwise_matmul(x, wo[:, h : h + n])
    base = y if spec.residual else 0.0
    return wrap_angle(base + sc["output_offset"] + sc["output_scale"] * o)


def rollout_loss(pairs: Sequence[LearnedPair], weights: Any, windows: dict) -> Any:
    """The K-step rollout loss of every run (PyTorch, differentiable in ``weights``).

    Parameters
    ----------
    pairs : sequence of LearnedPair
        The runs' networks (architecture, scaling); their own forward weights
        are not used.
    weights : torch.Tensor, shape (R, P_f)
        Forward-model weights of every run.
    windows : dict
        From :meth:`Sequences.windows`: ``bearing``, ``visible`` (R, B, K + 1,
        m), ``efference_copy`` (R, B, K, 2), ``gaze_rate`` (R, B, K).

    Returns
    -------
    torch.Tensor, shape (R,)
        Per run, the mean over windows and predicted frames of the mean
        squared bearing error of the cups in view, rad².

    Notes
    -----
    With :math:`v_{k,j}` whether cup :math:`j` is in view in frame
    :math:`n + k`, the loss of a window is

    .. math::

        \\frac{1}{K}\\sum_{k=1}^{K}
        \\frac{\\sum_j v_{k,j}\\,\\operatorname{wrap}(\\hat y_{k,j} - y_{n+k,j})^2}
        {\\max(1, \\sum_j v_{k,j})}.

    Each run's loss depends on its own weights only, so the gradient of
    their sum gives every run its own gradient.
    """
    import torch

    from mentaltrack.dynamics import wrap_angle

    dt = weights.dtype
    sc = _torch_scaling(pairs, dt)
    y_seen = torch.as_tensor(windows["bearing"], dtype=dt)
    vis = torch.as_tensor(windows["visible"], dtype=dt)
    u_m = torch.as_tensor(windows["efference_copy"], dtype=dt)
    u_v = torch.as_tensor(windows["gaze_rate"], dtype=dt)
    r, b, horizon = u_v.shape
    spec = pairs[0].spec
    lay = spec.forward_layout
    m, n, h = spec.n_cups, lay.n_in, lay.n_hidden
    w1 = weights[:, : lay.n_first].reshape(r, n + 1, h)
    wo = weights[:, lay.n_first :].reshape(r, lay.n_rows_out, lay.n_out)
    act = torch.tanh if spec.activation == "tanh" else torch.sigmoid
    # the commands do not depend on the rollout: their part of every step at once
    u = ((torch.cat([u_m, u_v[..., None]], dim=-1) - sc["input_offset"][:, :, None, m:])
         / sc["input_scale"][:, :, None, m:]).reshape(r, b * horizon, n - m)
    drive = (w1[:, n : n + 1] + _runwise_matmul(u, w1[:, m:n])).reshape(r, b, horizon, h)
    direct = wo[:, -1:, None].expand(r, b, horizon, m)
    if lay.shortcut:
        direct = direct + _runwise_matmul(u, wo[:, h + m : h + n]).reshape(r, b, horizon, m)
    y_off, y_scale = sc["input_offset"][..., :m], sc["input_scale"][..., :m]
    y = y_seen[:, :, 0]
    predicted = []
    for d_k, c_k in zip(drive.unbind(2), direct.unbind(2), strict=True):
        x = (y - y_off) / y_scale  # F(y, u_m, u_v), as _forward computes it
        o = c_k + _runwise_matmul(act(d_k + _runwise_matmul(x, w1[:, :m])), wo[:, :h])
        if lay.shortcut:
            o = o + _runwise_matmul(x, wo[:, h : h + m])
        y = wrap_angle((y if spec.residual else 0.0) + sc["output_offset"]
                       + sc["output_scale"] * o)
        predicted.append(y)
    e = wrap_angle(torch.stack(predicted, dim=2) - y_seen[:, :, 1:])  # (R, B, K, m)
    v = vis[:, :, 1:]
    per_frame = (v * e * e).sum(-1) / v.sum(-1).clamp(min=1.0)
    return per_frame.mean(dim=(1, 2))


#: Values of ``lr_schedule`` of the memory trainers.
LR_SCHEDULES: tuple[str, ...] = ("cosine", "constant")


def check_schedule(value: Any) -> str:
    """``value`` if it is one of :data:`LR_SCHEDULES`, else a ``ValueError`` naming it.

    Parameters
    ----------
    value : object
        The ``lr_schedule`` given.

    Returns
    -------
    str
    """
    if value not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {value!r}")
    return value


def learning_rate(base: float, schedule: str, step: int, steps: int) -> float:
    """The learning rate of optimiser step ``step`` (from 0) of ``steps``.

    Parameters
    ----------
    base : float
        The initial learning rate.
    schedule : {"cosine", "constant"}
        ``"cosine"``: :math:`\\eta_0 (1 + \\cos(\\pi s / S)) / 2`.
    step, steps : int
        The step and the number of steps.

    Returns
    -------
    float
    """
    if schedule == "constant":
        return float(base)
    return float(base) * 0.5 * (1.0 + np.cos(np.pi * step / steps))


def _clipped(grad: np.ndarray, max_norm: float | None) -> np.ndarray:
    """Each run's gradient (a row) scaled down to ``max_norm`` when longer (a new array)."""
    grad = np.array(grad, dtype=np.float64)
    if max_norm is not None:
        norm = np.sqrt((grad * grad).sum(axis=1, keepdims=True))
        grad *= np.minimum(1.0, max_norm / np.maximum(norm, 1e-300))
    return grad


# ------------------------------------------------------------------ the teacher
class _Hyperparameters:
    """scikit-learn's ``get_params``/``set_params`` over the names in ``_PARAMS``."""

    _PARAMS: tuple[str, ...] = ()

    def get_params(self, deep: bool = True) -> dict:
        """The hyperparameters (scikit-learn's ``get_params``).

        Parameters
        ----------
        deep : bool
            Ignored (no nested estimators).

        Returns
        -------
        dict
        """
        return {k: getattr(self, k) for k in self._PARAMS}

    def set_params(self, **params: Any) -> Any:
        """Set hyperparameters (checked by ``fit``).

        Parameters
        ----------
        **params
            New values.

        Returns
        -------
        object
            ``self``.
        """
        unknown = sorted(set(params) - set(self._PARAMS))
        if unknown:
            raise ValueError(f"{type(self).__name__} has no hyperparameter(s) {unknown}; "
                             f"valid: {list(self._PARAMS)}")
        for k, v in params.items():
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={getattr(self, k)!r}" for k in self._PARAMS)
        return f"{type(self).__name__}({params})"


class RolloutTeacher(_Hyperparameters):
    """Train forward models on K-step rollouts of themselves (BPTT, PyTorch autograd).

    Parameters
    ----------
    horizon : int
        Steps ``K`` of each rollout (>= 1; 1 is the one-step error again).
        The default, half a test trip, was chosen on held-out stretches of
        the training experience (the last fifth of each run's episodes),
        never on the test trip: with the library's scripted networks (10
        runs), the error of 285-step rollouts there was 1.43 deg rms before
        training and 1.16 after the defaults; with a constant learning rate
        (400 steps) K = 10 made it worse (2.61), K = 50 left it (1.47) and
        K = 150 gave 1.22.
    steps : int
        Optimiser steps (>= 1).
    batch_size : int
        Windows per optimiser step and run (>= 1).
    lr : float
        Adam's learning rate (> 0).
    lr_schedule : {"cosine", "constant"}
        The learning rate over the steps: annealed to 0 on a half cosine
        (default: the noisy gradients of single windows settle), or constant.
    betas : tuple of float
        Adam's moment decay rates, each in [0, 1).
    max_grad_norm : float or None
        Each run's gradient is scaled down to this norm when longer (> 0);
        None: no clipping. Back-propagation through many steps can give rare
        huge gradients.
    record_every : int
        Optimiser steps per point of the loss curve (>= 1).
    progress : bool
        Show a tqdm progress bar on stderr.

    Attributes
    ----------
    pairs_ : tuple of LearnedPair
        Each run's networks with the rollout-trained forward model.
    result_ : RolloutResult
        The loss curves.
    n_runs_ : int
        Number of runs trained.

    Notes
    -----
    Each optimiser step draws ``batch_size`` windows of ``horizon`` steps
    per run, uniformly among the stretches of its stream that stay in one
    episode, from the run's own stream
    (:func:`~mentaltrack.learners.experience.derived_seed` purpose 20), and
    takes one Adam step (as ``torch.optim.Adam`` computes it) on
    :func:`rollout_loss`, divided by the
    square of the run's mean output scale (the networks' units). PyTorch runs
    single-threaded in float64 during the fit (restored afterwards): a run's
    weights are the same, bit for bit, alone or in any batch of runs.
    """

    _PARAMS = ("horizon", "steps", "batch_size", "lr", "lr_schedule", "betas",
               "max_grad_norm", "record_every", "progress")

    def __init__(self, horizon: int = 150, steps: int = 300, batch_size: int = 16,
                 lr: float = 1e-3, lr_schedule: str = "cosine",
                 betas: tuple[float, float] = (0.9, 0.999),
                 max_grad_norm: float | None = 1.0, record_every: int = 50,
                 progress: bool = False) -> None:
        self.horizon = horizon
        self.steps = steps
        self.batch_size = batch_size
        self.lr = lr
        self.lr_schedule = lr_schedule
        self.betas = betas
        self.max_grad_norm = max_grad_norm
        self.record_every = record_every
        self.progress = progress

    def _check(self) -> dict:
        h = {
            "horizon": check_int("horizon", self.horizon, minimum=1),
            "steps": check_int("steps", self.steps, minimum=1),
            "batch_size": check_int("batch_size", self.batch_size, minimum=1),
            "lr": check_positive("lr", self.lr),
            "lr_schedule": check_schedule(self.lr_schedule),
            "record_every": check_int("record_every", self.record_every, minimum=1),
        }
        try:
            b1, b2 = (float(b) for b in self.betas)
        except (TypeError, ValueError):
            raise TypeError(f"betas must be a pair of floats, got {self.betas!r}") from None
        h["betas"] = (check_interval("betas[0]", b1, 0.0, 1.0, closed=(True, False)),
                      check_interval("betas[1]", b2, 0.0, 1.0, closed=(True, False)))
        h["max_grad_norm"] = (None if self.max_grad_norm is None
                              else check_positive("max_grad_norm", self.max_grad_norm))
        if not isinstance(self.progress, (bool, np.bool_)):
            raise TypeError(f"progress must be a bool, got {self.progress!r}")
        return h

    def fit(self, sequences: Sequences, pairs: Sequence[LearnedPair], seeds: Any
            ) -> RolloutTeacher:
        """Train every run's forward model on rollouts of its own stream.

        Parameters
        ----------
        sequences : Sequences
            The runs' streams (``R`` runs).
        pairs : sequence of LearnedPair
            Each run's starting networks (``R``, one architecture).
        seeds : int, SeedSequence, or sequence of those
            One seed per run: the windows drawn.

        Returns
        -------
        RolloutTeacher
            ``self``, fitted.

        Raises
        ------
        ValueError
            Before any work, for a bad hyperparameter, a number of pairs or
            seeds other than the runs of ``sequences``, or a stream with no
            stretch of ``horizon`` steps in one episode.
        """
        import torch

        h = self._check()
        if not isinstance(sequences, Sequences):
            raise TypeError(f"sequences must be Sequences, got {type(sequences).__name__}")
        pairs = tuple(pairs) if isinstance(pairs, Sequence) else ()
        r = sequences.n_runs
        if len(pairs) != r or not all(isinstance(p, LearnedPair) for p in pairs):
            raise TypeError(f"pairs must be {r} LearnedPair (one per run), got {pairs!r:.200}")
        if any(p.spec != pairs[0].spec for p in pairs) or pairs[0].n_cups != sequences.n_cups:
            raise ValueError(f"pairs must share one architecture for {sequences.n_cups} cups")
        ss = as_seed_sequences(seeds)
        if len(ss) != r:
            raise ValueError(f"seeds must give one seed per run ({r}), got {len(ss)}")
        starts = sequences.starts(h["horizon"])
        if starts.size == 0:
            raise ValueError(f"horizon must fit in an episode of the stream: no stretch of "
                             f"{h['horizon']} steps in one episode, got horizon={self.horizon}")
        gens = [np.random.Generator(np.random.PCG64(derived_seed(s, _WINDOW_STREAM)))
                for s in ss]
        t0 = time.perf_counter()
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            theta = np.stack([p.forward_weights for p in pairs]).astype(np.float64)
            opt = _fused.Adam(theta.shape, np.float64, h["betas"], 1e-8)
            # the loss in the networks' output units (mean output scale of each run)
            unit2 = torch.tensor(np.stack([p.scaling.output_scale for p in pairs]).mean(-1) ** 2)
            n_blocks = -(-h["steps"] // h["record_every"])
            curve = np.zeros((r, n_blocks))
            counts = np.zeros(n_blocks)
            first = None
            bar = None
            if self.progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=h["steps"], desc="rollout training", unit="step", leave=False)
            for step in range(h["steps"]):
                pick = np.stack([starts[g.integers(0, starts.size, h["batch_size"])]
                                 for g in gens])
                windows = sequences.windows(pick, h["horizon"])
                w = torch.from_numpy(theta).requires_grad_()
                loss = rollout_loss(pairs, w, windows)
                (loss / unit2).sum().backward()
                if w.grad is None:
                    raise RuntimeError("rollout training: backward() gave the weights no gradient")
                opt.update(theta, _clipped(w.grad.numpy(), h["max_grad_norm"]), step,
                           learning_rate(h["lr"], h["lr_schedule"], step, h["steps"]))
                rad2 = loss.detach().numpy()
                if first is None:
                    first = rad2.copy()
                curve[:, step // h["record_every"]] += rad2
                counts[step // h["record_every"]] += 1
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
            wf = theta
        finally:
            torch.set_num_threads(threads)
        if not np.isfinite(wf).all():
            raise FloatingPointError("rollout training gave non-finite weights; lower lr")
        curve /= counts
        if first is None:
            raise ValueError("rollout training took no step (steps must be >= 1)")
        self.pairs_ = tuple(p.with_weights(wf[i], p.inverse_weights) for i, p in enumerate(pairs))
        self.result_ = RolloutResult(curve, first, curve[:, -1].copy(), h["steps"],
                                     h["horizon"], h["record_every"],
                                     time.perf_counter() - t0)
        self.n_runs_ = r
        return self
