"""An Elman recurrent forward model: the memory of the cups in its hidden state.

The paper's forward model sees the last frame and nothing before it; without
vision the learned tracker feeds it its own belief. Its future work proposes
instead "recurrent connections ... (Elman 1990)" whose state remembers where
the cups are, learnt with "special learning techniques (e.g., incremental
learning, Elman 1993)". This module is that network (DESIGN section 8).

The input is only what the camera and the body give at step ``n``: the
bearings of the cups in view (zero elsewhere), the visibility mask, the
efference copy ``u_m`` and the gaze command ``u_v``; the context units (the
previous hidden state, Elman's copy-back) carry the rest::

    x[n]   = (b[n] * v[n], v[n], u_m[n], u_v[n])            (2 m + 3 inputs)
    h[n+1] = act(W_x^T x[n] + W_h^T h[n] + b_h)             (H hidden units)
    y[n+1] = c + s * (W_o^T h[n+1] + W_s^T x[n] + b_o)      (m predicted bearings)

with ``W_s`` the optional shortcut and the bearings and commands scaled as
the feed-forward model's (:class:`~mentaltrack.learners.networks.Scaling`,
non-residual: the network predicts the bearings themselves, since without
vision there are none in its input to add a change to). With ``W_h = 0``
and the mask all ones it *is* a feed-forward forward model of ``(b, u_m,
u_v)`` (:meth:`ElmanNetwork.from_forward_model` builds that one exactly).

:class:`ElmanTeacher` trains it with back-propagation through time (PyTorch
autograd) on windows of the robot's own stream
(:class:`~mentaltrack.learners.Sequences`) that begin with a few frames in
view and continue blind, "starting small": the windows grow from a few steps
to the longest blind stretch trained, as Elman (1993) let the network's memory
grow; or on windows of full length from the start, for comparison.
:class:`ElmanModel` is one run's result with the one-step networks whose
inverse model drives the gaze (what the ``elman`` tracker stores).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import wrap_angle
from mentaltrack.dynamics._validation import (
    check_array,
    check_int,
    check_positive,
)
from mentaltrack.learners import _fused
from mentaltrack.learners.experience import as_seed_sequences, derived_seed
from mentaltrack.learners.models import LearnedPair
from mentaltrack.learners.networks import ACTIVATIONS, Scaling, _activate
from mentaltrack.learners.rollout import (
    _clipped,
    _Hyperparameters,
    _runwise_matmul,
    check_schedule,
    learning_rate,
)
from mentaltrack.learners.sequences import Sequences

__all__ = ["ELMAN_SCHEDULES", "ElmanSpec", "ElmanNetwork", "ElmanModel", "ElmanResult",
           "ElmanTeacher", "length_schedule"]

#: Values of ``ElmanTeacher(schedule=...)``.
ELMAN_SCHEDULES: tuple[str, ...] = ("starting_small", "full")
#: Streams of a run's seed (derived_seed purposes): initial weights, windows.
_INIT_STREAM, _WINDOW_STREAM = 30, 31


@dataclass(frozen=True)
class ElmanSpec:
    """Architecture of an Elman forward model.

    Parameters
    ----------
    n_cups : int
        Number of cups ``m`` (>= 1).
    hidden : int
        Hidden (and context) units ``H`` (>= 1).
    activation : {"tanh", "logistic"}
        Hidden activation.
    shortcut : bool
        Direct input-to-output weights ``W_s``.

    Notes
    -----
    The flat weight vector is ``[W_x.ravel(), W_h.ravel(), W_o.ravel()]``:
    ``W_x`` (I + 1, H) the input weights with the hidden biases last
    (``I = 2 m + 3``), ``W_h`` (H, H) the context weights, ``W_o`` (H + S +
    1, m) the output weights, then the shortcut (``S = I`` with it, else 0),
    then the output biases.
    """

    n_cups: int = 3
    hidden: int = 20
    activation: str = "tanh"
    shortcut: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_cups", check_int("n_cups", self.n_cups, minimum=1))
        object.__setattr__(self, "hidden", check_int("hidden", self.hidden, minimum=1))
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if not isinstance(self.shortcut, (bool, np.bool_)):
            raise TypeError(f"shortcut must be a bool, got {self.shortcut!r}")
        object.__setattr__(self, "shortcut", bool(self.shortcut))

    @property
    def n_in(self) -> int:
        """Inputs ``I = 2 m + 3``: masked bearings, mask, ``v``, ``omega``, ``u_v``."""
        return 2 * self.n_cups + 3

    @property
    def sizes(self) -> tuple[int, int, int]:
        """Sizes of the three blocks ``(W_x, W_h, W_o)`` of the flat weights."""
        h, n = self.hidden, self.n_in
        return ((n + 1) * h, h * h, (h + (n if self.shortcut else 0) + 1) * self.n_cups)

    @property
    def size(self) -> int:
        """Number of weights ``P``."""
        return sum(self.sizes)

    def views(self, theta: Any) -> tuple[Any, Any, Any]:
        """``(W_x, W_h, W_o)`` as views of flat weights with any leading axes.

        Parameters
        ----------
        theta : numpy.ndarray or torch.Tensor, shape (..., P)
            Flat weights.

        Returns
        -------
        W_x : shape (..., I + 1, H)
        W_h : shape (..., H, H)
        W_o : shape (..., H + S + 1, m)
        """
        a, b, _ = self.sizes
        lead = tuple(theta.shape[:-1])
        h, n = self.hidden, self.n_in
        return (theta[..., :a].reshape(lead + (n + 1, h)),
                theta[..., a : a + b].reshape(lead + (h, h)),
                theta[..., a + b :].reshape(lead + (-1, self.n_cups)))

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
        PyTorch's defaults for ``nn.RNN`` and ``nn.Linear``: the input and
        context weights and the hidden biases uniform in :math:`\\pm
        1/\\sqrt H`, the output weights and biases in :math:`\\pm 1/\\sqrt H`;
        the shortcut starts at zero.
        """
        h, n, m = self.hidden, self.n_in, self.n_cups
        k = 1.0 / math.sqrt(h)
        w_x = rng.uniform(-k, k, size=(n + 1, h))
        w_h = rng.uniform(-k, k, size=(h, h))
        rows = [rng.uniform(-k, k, size=(h, m))]
        if self.shortcut:
            rows.append(np.zeros((n, m)))
        rows.append(rng.uniform(-k, k, size=(1, m)))
        return np.concatenate([w_x.ravel(), w_h.ravel(), np.concatenate(rows).ravel()])

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"n_cups": self.n_cups, "hidden": self.hidden, "activation": self.activation,
                "shortcut": self.shortcut}


def _inputs(scaling: Scaling, bearing: Any, visible: Any, u_m: Any, u_v: Any, xp: Any) -> Any:
    """``x = (b * v, v, u_m, u_v)`` in the networks' units (NumPy or torch ``xp``)."""
    m = scaling.n_cups
    off, sc = scaling.input_offset, scaling.input_scale
    if xp is not np:
        off, sc = (xp.tensor(a, dtype=bearing.dtype) for a in (off, sc))
    b = (bearing - off[:m]) / sc[:m] * visible
    u = (u_m - off[m : m + 2]) / sc[m : m + 2]
    g = ((u_v - off[-1]) / sc[-1])[..., None]
    return xp.cat([b, visible, u, g], dim=-1) if xp is not np else np.concatenate(
        [b, visible, u, g], axis=-1)


@dataclass(frozen=True, eq=False)
class ElmanNetwork:
    """A trained Elman forward model (frozen weights, NumPy evaluation).

    Parameters
    ----------
    spec : ElmanSpec
        Architecture.
    weights : array_like, shape (P,)
        Flat weights (:class:`ElmanSpec` Notes).
    scaling : Scaling
        Bearings and commands in the networks' units and the output's scale
        (non-residual: ``y = output_offset + output_scale * o``).

    Notes
    -----
    :meth:`step` is one step of the recurrence of the module docstring, pure:
    the hidden state goes in and comes out.
    """

    spec: ElmanSpec
    weights: Any
    scaling: Scaling

    def __post_init__(self) -> None:
        if not isinstance(self.spec, ElmanSpec):
            raise TypeError(f"spec must be an ElmanSpec, got {type(self.spec).__name__}")
        if not isinstance(self.scaling, Scaling):
            raise TypeError(f"scaling must be a Scaling, got {type(self.scaling).__name__}")
        if self.scaling.n_cups != self.spec.n_cups:
            raise ValueError(f"scaling is for {self.scaling.n_cups} cups, spec.n_cups is "
                             f"{self.spec.n_cups}")
        w = check_array("weights", self.weights, ndim=1).copy()
        if w.shape != (self.spec.size,):
            raise ValueError(f"weights must have shape ({self.spec.size},), got {w.shape}")
        w.setflags(write=False)
        object.__setattr__(self, "weights", w)

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return self.spec.n_cups

    def initial_hidden(self) -> np.ndarray:
        """The context units before the first step: zeros, shape (H,).

        Returns
        -------
        numpy.ndarray, shape (H,)
        """
        return np.zeros(self.spec.hidden)

    def step(self, hidden: Any, bearing: Any, visible: Any, u_m: Any, u_v: Any
             ) -> tuple[np.ndarray, np.ndarray]:
        """One step: the new hidden state and the predicted bearings of the next frame.

        Parameters
        ----------
        hidden : array_like, shape (..., H)
            Context units ``h[n]``.
        bearing : array_like, shape (..., m)
            Bearings of the frame ``y[n]``, rad; only those in view are read.
        visible : array_like of bool, shape (..., m)
            Which cups are in view (all false without vision).
        u_m : array_like, shape (..., 2)
            Locomotion input ``(v, omega)`` (efference copy or zeros), m/s
            and rad/s.
        u_v : array_like, shape (...)
            Gaze command of the step, rad/s.

        Returns
        -------
        hidden : numpy.ndarray, shape (..., H)
            ``h[n + 1]``.
        predicted : numpy.ndarray, shape (..., m)
            ``y_hat[n + 1]``, rad, wrapped to ``[-pi, pi)``.
        """
        spec = self.spec
        m, h = spec.n_cups, spec.hidden
        hid = check_array("hidden", hidden, last=(h,))
        b = check_array("bearing", bearing, last=(m,))
        vis = np.asarray(visible)
        if vis.dtype != np.bool_ or vis.shape != b.shape:
            raise ValueError(f"visible must be a bool array of the shape of bearing {b.shape}, "
                             f"got {vis.dtype} {vis.shape}")
        u = check_array("u_m", u_m, last=(2,))
        g = check_array("u_v", u_v)
        x = _inputs(self.scaling, np.where(vis, b, 0.0), vis.astype(float), u, g, np)
        w_x, w_h, w_o = spec.views(self.weights)
        n = spec.n_in
        hid = _activate(spec.activation, x @ w_x[:n] + w_x[n] + hid @ w_h)
        o = hid @ w_o[:h] + w_o[-1]
        if spec.shortcut:
            o = o + x @ w_o[h : h + n]
        sc = self.scaling
        return hid, wrap_angle(sc.output_offset + sc.output_scale * o)

    @classmethod
    def from_forward_model(cls, pair: LearnedPair) -> ElmanNetwork:
        """The Elman network that computes a feed-forward forward model exactly.

        The context weights are zero (the hidden state is unused) and the
        mask's weights are zero, so with every cup in view the network is
        the pair's forward model on the same inputs.

        Parameters
        ----------
        pair : LearnedPair
            A pair whose forward model is not residual.

        Returns
        -------
        ElmanNetwork
            Of ``ElmanSpec(m, pair.spec.hidden, activation, shortcut)`` and
            the pair's scaling: ``step(h, b, all true, u_m, u_v)[1]`` equals
            ``pair.predict_bearings(b, u_m, u_v)`` for every ``h``.
        """
        if not isinstance(pair, LearnedPair):
            raise TypeError(f"pair must be a LearnedPair, got {type(pair).__name__}")
        ps = pair.spec
        if ps.residual:
            raise ValueError("pair must have a non-residual forward model (an Elman network "
                             "predicts the bearings, not their change)")
        spec = ElmanSpec(ps.n_cups, ps.hidden, ps.activation, ps.shortcut)
        m, h, n = spec.n_cups, spec.hidden, spec.n_in
        w1, wo = ps.forward_layout.views(np.asarray(pair.forward_weights))
        theta = np.zeros(spec.size)
        w_x, w_h, w_o = spec.views(theta)  # views: filled in place
        w_x[:m] = w1[:m]              # bearings
        w_x[2 * m : 2 * m + 3] = w1[m : m + 3]  # v, omega, u_v; the mask's rows stay 0
        w_x[n] = w1[m + 3]            # hidden biases
        w_o[:h] = wo[:h]
        if spec.shortcut:
            w_o[h : h + m] = wo[h : h + m]
            w_o[h + 2 * m : h + n] = wo[h + m : h + m + 3]
        w_o[-1] = wo[-1]
        return cls(spec, theta, pair.scaling)


@dataclass(frozen=True, eq=False)
class ElmanModel:
    """One run's Elman forward model with the one-step networks it was trained beside.

    Parameters
    ----------
    base : LearnedPair
        The distal teacher's networks of the same run: the inverse model
        drives the gaze (on the Elman network's belief); a staged curriculum
        continues the next stage from them.
    network : ElmanNetwork
        The trained Elman forward model, for the same cups.
    """

    base: LearnedPair
    network: ElmanNetwork

    def __post_init__(self) -> None:
        if not isinstance(self.base, LearnedPair):
            raise TypeError(f"base must be a LearnedPair, got {type(self.base).__name__}")
        if not isinstance(self.network, ElmanNetwork):
            raise TypeError(f"network must be an ElmanNetwork, got "
                            f"{type(self.network).__name__}")
        if self.network.n_cups != self.base.n_cups:
            raise ValueError(f"network is for {self.network.n_cups} cups, base for "
                             f"{self.base.n_cups}")


@dataclass(frozen=True)
class ElmanResult:
    """How Elman training went, for every run.

    Attributes
    ----------
    curve : numpy.ndarray, shape (R, ceil(steps / record_every))
        Mean loss per block of ``record_every`` optimiser steps, rad² (mean
        squared error of the predicted bearings of the cups in view, over the
        windows' frames).
    lengths : numpy.ndarray of int, shape (ceil(steps / record_every),)
        The longest window (steps) of each block.
    final_loss : numpy.ndarray, shape (R,)
        Mean loss of the last block, rad².
    steps : int
        Optimiser steps taken.
    schedule : str
        ``"starting_small"`` or ``"full"``.
    record_every : int
        Optimiser steps per point of ``curve``.
    wall_time : float
        Seconds for the whole batch.
    """

    curve: np.ndarray
    lengths: np.ndarray
    final_loss: np.ndarray
    steps: int
    schedule: str
    record_every: int
    wall_time: float


def length_schedule(steps: int, start: int, end: int, schedule: str = "starting_small"
                    ) -> np.ndarray:
    """The window length of each optimiser step.

    Parameters
    ----------
    steps : int
        Optimiser steps (>= 1).
    start, end : int
        Shortest and longest windows, steps (``1 <= start <= end``).
    schedule : {"starting_small", "full"}
        ``"full"``: every window is ``end`` steps long. ``"starting_small"``:
        the length doubles from ``start`` up to ``end`` in equal phases
        (``start, 2 start, 4 start, ..., end``), the last phase at ``end``.

    Returns
    -------
    numpy.ndarray of int, shape (steps,)
    """
    n = check_int("steps", steps, minimum=1)
    lo = check_int("start", start, minimum=1)
    hi = check_int("end", end, minimum=1)
    if lo > hi:
        raise ValueError(f"start must be <= end = {hi}, got {lo}")
    if schedule not in ELMAN_SCHEDULES:
        raise ValueError(f"schedule must be one of {ELMAN_SCHEDULES}, got {schedule!r}")
    if schedule == "full":
        return np.full(n, hi, dtype=np.int64)
    levels = []
    k = lo
    while k < hi:
        levels.append(k)
        k *= 2
    levels.append(hi)
    phase = np.minimum(np.arange(n) * len(levels) // n, len(levels) - 1)
    return np.asarray(levels, dtype=np.int64)[phase]


class ElmanTeacher(_Hyperparameters):
    """Train Elman forward models by back-propagation through time, starting small or not.

    Parameters
    ----------
    hidden : int
        Hidden (context) units (>= 1).
    activation : {"tanh", "logistic"}
        Hidden activation.
    shortcut : bool
        Direct input-to-output weights.
    schedule : {"starting_small", "full"}
        Window lengths over training (:func:`length_schedule`): growing from
        ``start_length`` to ``max_length`` (Elman 1993), or ``max_length``
        from the start.
    start_length : int
        Shortest windows of ``"starting_small"``, steps (>= 1).
    max_length : int
        Longest windows, steps (>= ``start_length``); capped at the longest
        stretch of the stream in one episode.
    vision_steps : tuple of int
        ``(low, high)``: each window sees the cups (its inputs are the frames'
        bearings and mask) for a number of first frames drawn uniformly in
        ``[low, high]`` (>= 1), then goes blind (bearings and mask zero) to its
        end -- what a test trip does after the first frame.
    steps : int
        Optimiser steps (>= 1).
    equal_frames : bool
        With ``schedule="full"``: take instead as many optimiser steps (of
        ``max_length`` each) as give the frames ``"starting_small"`` trains
        on in ``steps`` steps -- the same experience and nearly the same
        cost, all of it at full length (Elman 1993 compared the two on the
        same corpus).
    batch_size : int
        Windows per optimiser step and run (>= 1).
    lr : float
        Adam's learning rate (> 0).
    lr_schedule : {"cosine", "constant"}
        The learning rate over the steps (see
        :func:`~mentaltrack.learners.rollout.learning_rate`).
    max_grad_norm : float or None
        Each run's gradient is scaled down to this norm when longer; None:
        no clipping.
    record_every : int
        Optimiser steps per point of the loss curve.
    progress : bool
        Show a tqdm progress bar on stderr.

    Attributes
    ----------
    networks_ : tuple of ElmanNetwork
        One per run.
    result_ : ElmanResult
        Loss curves.
    n_runs_ : int
        Runs trained.

    Notes
    -----
    Loss of a window of length :math:`L`: the mean over its :math:`L`
    predicted frames of the mean squared error of the bearings of the cups in
    view (:math:`\\operatorname{wrap}(\\hat y - y)`), in the networks' output
    units, whether or not the network saw them; the hidden state starts at
    zero at each window, as at a test trip's reset. Initial weights and
    windows come from each run's own streams
    (:func:`~mentaltrack.learners.experience.derived_seed` purposes 30, 31), or
    the weights from ``init``; PyTorch runs single-threaded in float64 during
    the fit (Adam as ``torch.optim.Adam`` computes it, with the library's own
    optimiser step), and a run's weights do not depend on the other runs of
    its batch.
    """

    _PARAMS = ("hidden", "activation", "shortcut", "schedule", "start_length", "max_length",
               "vision_steps", "steps", "equal_frames", "batch_size", "lr", "lr_schedule",
               "max_grad_norm",
               "record_every", "progress")

    def __init__(self, hidden: int = 20, activation: str = "tanh", shortcut: bool = True,
                 schedule: str = "starting_small", start_length: int = 8,
                 max_length: int = 256, vision_steps: tuple[int, int] = (1, 8),
                 steps: int = 300, equal_frames: bool = False, batch_size: int = 16,
                 lr: float = 3e-3, lr_schedule: str = "cosine",
                 max_grad_norm: float | None = 1.0, record_every: int = 25,
                 progress: bool = False) -> None:
        self.hidden = hidden
        self.activation = activation
        self.shortcut = shortcut
        self.schedule = schedule
        self.start_length = start_length
        self.max_length = max_length
        self.vision_steps = vision_steps
        self.steps = steps
        self.equal_frames = equal_frames
        self.batch_size = batch_size
        self.lr = lr
        self.lr_schedule = lr_schedule
        self.max_grad_norm = max_grad_norm
        self.record_every = record_every
        self.progress = progress

    def _check(self, n_cups: int) -> dict:
        spec = ElmanSpec(n_cups, self.hidden, self.activation, self.shortcut)
        if self.schedule not in ELMAN_SCHEDULES:
            raise ValueError(f"schedule must be one of {ELMAN_SCHEDULES}, got {self.schedule!r}")
        lo = check_int("start_length", self.start_length, minimum=1)
        hi = check_int("max_length", self.max_length, minimum=1)
        if lo > hi:
            raise ValueError(f"start_length must be <= max_length = {hi}, got {lo}")
        try:
            v_lo, v_hi = (int(v) for v in self.vision_steps)
        except (TypeError, ValueError):
            raise TypeError(f"vision_steps must be a pair of ints, got "
                            f"{self.vision_steps!r}") from None
        check_int("vision_steps[0]", v_lo, minimum=1)
        if v_hi < v_lo:
            raise ValueError(f"vision_steps must be (low, high) with low <= high, got "
                             f"{self.vision_steps!r}")
        for name in ("progress", "equal_frames"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        return {
            "spec": spec, "start": lo, "end": hi, "vision": (v_lo, v_hi),
            "steps": check_int("steps", self.steps, minimum=1),
            "batch_size": check_int("batch_size", self.batch_size, minimum=1),
            "lr": check_positive("lr", self.lr),
            "lr_schedule": check_schedule(self.lr_schedule),
            "max_grad_norm": (None if self.max_grad_norm is None
                              else check_positive("max_grad_norm", self.max_grad_norm)),
            "record_every": check_int("record_every", self.record_every, minimum=1),
        }

    def fit(self, sequences: Sequences, scaling: Scaling, seeds: Any,
            init: Sequence[ElmanNetwork] | None = None) -> ElmanTeacher:
        """Train one Elman network per run on its own stream.

        Parameters
        ----------
        sequences : Sequences
            The runs' streams (``R`` runs).
        scaling : Scaling
            The networks' units (non-residual; the same for every run), e.g.
            :meth:`Scaling.from_limits` with ``residual=False``.
        seeds : int, SeedSequence, or sequence of those
            One seed per run: initial weights and windows.
        init : sequence of ElmanNetwork, optional
            Each run's starting network (a curriculum's previous stage), of
            this architecture; default fresh weights.

        Returns
        -------
        ElmanTeacher
            ``self``, fitted.

        Raises
        ------
        ValueError
            Before any work, for a bad hyperparameter, seeds or ``init`` that
            do not match the runs, or a stream without a stretch of
            ``start_length`` steps in one episode.
        """
        import torch

        if not isinstance(sequences, Sequences):
            raise TypeError(f"sequences must be Sequences, got {type(sequences).__name__}")
        h = self._check(sequences.n_cups)
        spec = h["spec"]
        if not isinstance(scaling, Scaling) or scaling.n_cups != spec.n_cups:
            raise ValueError(f"scaling must be a Scaling for {spec.n_cups} cups, got "
                             f"{scaling!r:.80}")
        r = sequences.n_runs
        ss = as_seed_sequences(seeds)
        if len(ss) != r:
            raise ValueError(f"seeds must give one seed per run ({r}), got {len(ss)}")
        if init is not None:
            init = tuple(init)
            if len(init) != r or not all(isinstance(q, ElmanNetwork) and q.spec == spec
                                         for q in init):
                raise ValueError(f"init must be {r} ElmanNetwork of {spec}, got {init!r:.200}")
        # the longest window the stream holds in one episode
        run = np.diff(np.flatnonzero(np.concatenate([[True], ~sequences.link, [True]])))
        longest = int(run.max()) - 1
        if longest < h["start"]:
            raise ValueError(f"start_length must fit in an episode of the stream (at most "
                             f"{longest} steps), got {h['start']}")
        end = min(h["end"], longest)
        lengths = length_schedule(h["steps"], h["start"], end, self.schedule)
        if self.schedule == "full" and self.equal_frames:
            frames = int(length_schedule(h["steps"], h["start"], end).sum())
            lengths = length_schedule(max(1, round(frames / end)), end, end, "full")
        starts = {int(k): sequences.starts(int(k)) for k in np.unique(lengths)}
        theta = np.stack([spec.init(np.random.Generator(np.random.PCG64(
            derived_seed(s, _INIT_STREAM)))) for s in ss])
        if init is not None:
            theta = np.stack([q.weights for q in init])
        gens = [np.random.Generator(np.random.PCG64(derived_seed(s, _WINDOW_STREAM)))
                for s in ss]
        t0 = time.perf_counter()
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            theta = np.array(theta, dtype=np.float64)
            opt = _fused.Adam(theta.shape, np.float64, (0.9, 0.999), 1e-8)
            blocks = -(-len(lengths) // h["record_every"])
            curve, counts = np.zeros((r, blocks)), np.zeros(blocks)
            bar = None
            if self.progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=len(lengths), desc="Elman training", unit="step", leave=False)
            v_lo, v_hi = h["vision"]
            for step, length in enumerate(lengths.tolist()):
                ok = starts[length]
                pick = np.stack([ok[g.integers(0, ok.size, h["batch_size"])] for g in gens])
                see = np.stack([g.integers(v_lo, v_hi + 1, h["batch_size"]) for g in gens])
                windows = sequences.windows(pick, length)
                w = torch.from_numpy(theta).requires_grad_()
                loss = _window_loss(spec, scaling, w, windows, see)
                (loss / float(np.mean(scaling.output_scale)) ** 2).sum().backward()
                if w.grad is None:
                    raise RuntimeError("Elman training: backward() gave the weights no gradient")
                opt.update(theta, _clipped(w.grad.numpy(), h["max_grad_norm"]), step,
                           learning_rate(h["lr"], h["lr_schedule"], step, len(lengths)))
                curve[:, step // h["record_every"]] += loss.detach().numpy()
                counts[step // h["record_every"]] += 1
                if bar is not None:
                    bar.update(1)
            if bar is not None:
                bar.close()
            final = theta
        finally:
            torch.set_num_threads(threads)
        if not np.isfinite(final).all():
            raise FloatingPointError("Elman training gave non-finite weights; lower lr")
        curve /= counts
        self.networks_ = tuple(ElmanNetwork(spec, final[i], scaling) for i in range(r))
        blocks_at = np.arange(0, len(lengths), h["record_every"])
        self.result_ = ElmanResult(curve, np.maximum.reduceat(lengths, blocks_at),
                                   curve[:, -1].copy(), len(lengths), self.schedule,
                                   h["record_every"], time.perf_counter() - t0)
        self.n_runs_ = r
        return self


def _window_loss(spec: ElmanSpec, scaling: Scaling, weights: Any, windows: dict,
                 see: np.ndarray) -> Any:
    """Mean squared bearing error of each run over a batch of windows, rad², torch (R,).

    Each window sees its first ``see`` frames (per window) and is blind after;
    the hidden state starts at zero.
    """
    import torch

    dt = weights.dtype
    y_seen = torch.as_tensor(windows["bearing"], dtype=dt)       # (R, B, L + 1, m)
    vis = torch.as_tensor(windows["visible"], dtype=dt)
    r, b, length = windows["gaze_rate"].shape
    shown = torch.as_tensor(np.arange(length)[None, None, :] < see[..., None], dtype=dt)
    mask = vis[:, :, :-1] * shown[..., None]                      # what the network sees
    x = _inputs(scaling, y_seen[:, :, :-1], mask,
                torch.as_tensor(windows["efference_copy"], dtype=dt),
                torch.as_tensor(windows["gaze_rate"], dtype=dt), torch)  # (R, B, L, I)
    w_x, w_h, w_o = spec.views(weights)
    n, hid = spec.n_in, spec.hidden
    act = torch.tanh if spec.activation == "tanh" else torch.sigmoid
    drive = (w_x[:, n : n + 1] + _runwise_matmul(x.reshape(r, b * length, n),
                                                w_x[:, :n])).reshape(r, b, length, hid)
    hs = []
    state = torch.zeros(r, b, hid, dtype=dt)
    for d_k in drive.unbind(dim=2):  # the recurrence: context units copied back each step
        state = act(d_k + _runwise_matmul(state, w_h))
        hs.append(state)
    hidden = torch.stack(hs, dim=2).reshape(r, b * length, hid)
    o = w_o[:, -1:] + _runwise_matmul(hidden, w_o[:, :hid])
    if spec.shortcut:
        o = o + _runwise_matmul(x.reshape(r, b * length, n), w_o[:, hid : hid + n])
    off = torch.tensor(scaling.output_offset, dtype=dt)
    sc = torch.tensor(scaling.output_scale, dtype=dt)
    pred = (off + sc * o).reshape(r, b, length, -1)
    e = wrap_angle(pred - y_seen[:, :, 1:])
    v = vis[:, :, 1:]
    per_frame = (v * e * e).sum(-1) / v.sum(-1).clamp(min=1.0)
    return per_frame.mean(dim=(1, 2))
