"""Distal-teacher training of the forward and inverse models (Jordan & Rumelhart 1992).

:class:`DistalTeacher` is a scikit-learn-style estimator: hyperparameters in
``__init__`` (stored as given, checked by :meth:`DistalTeacher.fit` before any
work), :meth:`DistalTeacher.fit` returns ``self``, and the learned state ends
in ``_`` (``pairs_``, ``result_``, ...). It learns in one of two loops:

online (``fit(world)``, a :class:`~mentaltrack.learners.online.World`)
    The robot learns from the stream of its own behaviour, one step at a
    time: phase 1 the forward model while the gaze babbles, phase 2 the
    inverse model driving the gaze through the frozen forward model
    (:mod:`mentaltrack.learners.online`, DESIGN section 7).
scripted (``fit(experience)``, an :class:`~mentaltrack.learners.experience.Experience`)
    Offline, from experience recorded beforehand with a scripted servo
    (:func:`~mentaltrack.learners.generate_experience`), in the paper's order
    (section 3.2):

    1. **Forward model** on its prediction error. One training step draws a
       minibatch of ``batch_size`` samples ``(y[n], u_m[n], u_v[n]) -> y[n+1]``
       (frames where all cups are seen) and takes one optimiser step on the mean
       squared prediction error in the networks' scaled units,
       :math:`\\frac{1}{B m}\\sum \\|(\\hat y - y)/s\\|^2` (``s`` the output
       scale of :class:`~mentaltrack.learners.networks.Scaling`).
    2. **Inverse model** through the frozen forward model. One step draws
       ``batch_size`` frames ``(y[n], u_m[n])``, computes the command
       ``u_v = I(y, u_m)``, and the distal error on the target's slot,
       :math:`e = (\\hat y_t - y^*_t)/s_t`, where :math:`\\hat y_t` is

       - ``distal_error="predicted"``: the forward model's prediction
         :math:`F(y, u_m, u_v)_t` -- Jordan & Rumelhart's *predicted
         performance error*;
       - ``distal_error="performance"``: the real outcome -- the command is
         executed on the simulated robot from the recorded state, with the
         recorded locomotion, and the noise-free bearing of the target is read
         (*performance error*, the world in the loop).

       The error is back-propagated through the frozen forward model's
       Jacobian :math:`J = \\partial F_t/\\partial u_v` into the inverse model's
       weights (loss :math:`\\overline{e^2}`).

    All runs of the experience -- seeds and stages alike -- are trained
    together by hand-fused batched steps, each run with its own stop; a run's
    weights are bit-identical whether it is trained alone or in any batch.

Stop rule (the paper's section 4.1, :class:`StopRule`): a run stops when its
step error has been below ``threshold`` (0.0005) for ``patience`` (50)
consecutive steps, or after ``max_steps`` (50 000). The error is measured in
the paper's units, ``units="rad2"``: the squared bearing error, rad² (forward
model: the mean over the cups seen; inverse model: the target's). With
``units="scaled"`` -- the library's first choice, kept in the ``"library"``
preset so that its results stay comparable -- it is the mean squared error in
the networks' scaled units (forward), and the command error
:math:`\\overline{(J e)^2}` in scaled units (inverse). Measured on the
scripted experience, predicting no change errs by about 1.2e-3 rad² and the
camera noise alone gives 2.4e-5 rad², so 0.0005 rad² needs real learning;
in scaled units the forward model's error cannot fall below its noise floor
(about 0.02) and training always runs its whole budget.

:data:`PRESETS` names two sets of choices: ``"paper"`` (the plain 6-15-3 and
5-15-1 networks, plain SGD, one sample a step, the performance error) and
``"library"`` (shortcut and residual networks, Adam on minibatches of 32, the
predicted performance error, the stop rule in scaled units).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import (
    check_finite_scalar,
    check_int,
    check_interval,
    check_nonnegative,
    check_positive,
)
from mentaltrack.dynamics.model import wrap_angle
from mentaltrack.learners import _fused
from mentaltrack.learners.experience import Experience, derived_seed
from mentaltrack.learners.models import LearnedPair, rescale_weights
from mentaltrack.learners.networks import NetworkSpec, Scaling

__all__ = ["StopRule", "PhaseResult", "TrainingResult", "DistalTeacher", "DISTAL_ERRORS",
           "OPTIMIZERS", "SCHEDULES", "PHASES", "STOP_UNITS", "PRESETS"]

#: Values of ``DistalTeacher(distal_error=...)``.
DISTAL_ERRORS: tuple[str, ...] = ("predicted", "performance")
#: Values of ``DistalTeacher(optimizer=...)``.
OPTIMIZERS: tuple[str, ...] = ("adam", "sgd")
#: Values of ``DistalTeacher(lr_schedule=...)``.
SCHEDULES: tuple[str, ...] = ("cosine", "constant")
#: Values of ``DistalTeacher(phases=...)`` (online learning).
PHASES: tuple[str, ...] = ("sequential", "concurrent")
#: Values of ``StopRule(units=...)``.
STOP_UNITS: tuple[str, ...] = ("rad2", "scaled")

_DTYPES = {"float32": np.float32, "float64": np.float64}
#: Largest work array a fit may allocate for its minibatch indices, bytes.
_MAX_INDEX_BYTES = 1 << 30


@dataclass(frozen=True)
class StopRule:
    """The paper's stopping criterion for one network.

    Parameters
    ----------
    threshold : float
        A step counts when its error is below this (> 0); the paper's 0.0005.
    patience : int
        Consecutive counting steps that stop training (>= 1); the paper's 50.
    max_steps : int
        Step budget (>= 1); the paper's 50 000.
    units : {"rad2", "scaled"}
        What the threshold is compared with: the squared bearing error in rad²
        (the paper's units, default), or the networks' scaled units (the
        ``"library"`` preset's; see the module notes).
    """

    threshold: float = 5e-4
    patience: int = 50
    max_steps: int = 50_000
    units: str = "rad2"

    def __post_init__(self) -> None:
        object.__setattr__(self, "threshold", check_positive("threshold", self.threshold))
        object.__setattr__(self, "patience", check_int("patience", self.patience, minimum=1))
        object.__setattr__(self, "max_steps", check_int("max_steps", self.max_steps, minimum=1))
        if self.units not in STOP_UNITS:
            raise ValueError(f"units must be one of {STOP_UNITS}, got {self.units!r}")

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"threshold": self.threshold, "patience": self.patience,
                "max_steps": self.max_steps, "units": self.units}


_LIBRARY_STOP = StopRule(units="scaled")

#: The two named sets of hyperparameters (``DistalTeacher.preset(name)``); see the module notes.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "residual": False, "shortcut": False, "scaling": "limits", "optimizer": "sgd",
        "forward_lr": 0.05, "inverse_lr": 0.05, "lr_schedule": "constant", "momentum": 0.0,
        "batch_size": 1, "distal_error": "performance", "warm_start": 1.0, "dtype": "float64",
        "forward_stop": StopRule(), "inverse_stop": StopRule(),
    },
    "library": {
        "residual": True, "shortcut": True, "scaling": "auto", "optimizer": "adam",
        "forward_lr": 3e-3, "inverse_lr": 3e-3, "lr_schedule": "cosine", "momentum": 0.9,
        "batch_size": 32, "distal_error": "predicted", "warm_start": 0.5, "dtype": "float32",
        "forward_stop": _LIBRARY_STOP, "inverse_stop": _LIBRARY_STOP,
    },
}


@dataclass(frozen=True)
class PhaseResult:
    """How training one network went, for every run.

    Attributes
    ----------
    steps : numpy.ndarray of int, shape (R,)
        Training steps taken by each run.
    converged : numpy.ndarray of bool, shape (R,)
        Whether each run met the stop criterion (else it used the budget).
    final_error : numpy.ndarray, shape (R,)
        Mean step error over each run's last ``patience`` steps.
    curve : numpy.ndarray, shape (R, ceil(max_steps / record_every))
        Mean step error over consecutive blocks of ``record_every`` steps
        (the last block of a run may be partial); NaN after the run stopped.
    record_every : int
        Steps per block of ``curve``.
    wall_time : float
        Seconds this phase took for the whole batch.
    """

    steps: np.ndarray
    converged: np.ndarray
    final_error: np.ndarray
    curve: np.ndarray
    record_every: int
    wall_time: float

    def select(self, runs: Sequence[int]) -> PhaseResult:
        """The result of some runs.

        Parameters
        ----------
        runs : sequence of int
            Run indices.

        Returns
        -------
        PhaseResult
        """
        idx = list(runs)
        return PhaseResult(self.steps[idx], self.converged[idx], self.final_error[idx],
                           self.curve[idx], self.record_every, self.wall_time)


@dataclass(frozen=True)
class TrainingResult:
    """The forward and inverse phases of one :meth:`DistalTeacher.fit`.

    Attributes
    ----------
    forward : PhaseResult
        Forward-model training.
    inverse : PhaseResult
        Inverse-model training.
    n_samples : numpy.ndarray of int, shape (R, 2)
        Training samples available to each run (forward, inverse).
    """

    forward: PhaseResult
    inverse: PhaseResult
    n_samples: np.ndarray

    @property
    def steps(self) -> np.ndarray:
        """Steps taken per run and network, shape (R, 2) (forward, inverse)."""
        return np.stack([self.forward.steps, self.inverse.steps], axis=-1)

    def select(self, runs: Sequence[int]) -> TrainingResult:
        """The result of some runs.

        Parameters
        ----------
        runs : sequence of int
            Run indices.

        Returns
        -------
        TrainingResult
        """
        idx = list(runs)
        return TrainingResult(self.forward.select(idx), self.inverse.select(idx),
                              self.n_samples[idx])


@dataclass(frozen=True)
class _Resolved:
    """A teacher's hyperparameters, checked (what a fit uses)."""

    spec: NetworkSpec
    scaling: Any
    optimizer: str
    forward_lr: float
    inverse_lr: float
    lr_schedule: str
    momentum: float
    betas: tuple[float, float]
    eps: float
    batch_size: int
    forward_stop: StopRule
    inverse_stop: StopRule
    distal_error: str
    warm_start: float
    target: int
    desired_bearing: float
    dtype: str
    record_every: int
    progress: bool
    phases: str
    babble_std: float
    babble_tau: float
    explore_std: float
    replay: int
    range_gate: float | None


class DistalTeacher:
    """Jordan--Rumelhart forward and inverse models, trained for a batch of runs.

    The defaults are the ``"library"`` preset (:data:`PRESETS`);
    :meth:`preset` gives either preset. Hyperparameters are stored as given
    and checked by :meth:`fit`, before any work (scikit-learn's convention).

    Parameters
    ----------
    hidden : int
        Hidden units of the forward model (the paper's 15).
    inverse_hidden : int
        Hidden units of the inverse model (the paper's 15).
    activation : {"tanh", "logistic"}
        Hidden activation (see :class:`~mentaltrack.learners.networks.NetworkSpec`).
    residual : bool
        Forward model predicts the change of the bearings (library).
    shortcut : bool
        Direct input-to-output connections in both networks (library).
    scaling : "auto", "standardize", "limits" or Scaling
        Input and output scaling: ``"standardize"`` from each run's recorded
        experience (scripted only), ``"limits"`` from the robot's own limits
        (:meth:`Scaling.from_limits`), ``"auto"`` (default) the first for the
        scripted loop and the second online, or one fixed
        :class:`~mentaltrack.learners.networks.Scaling` for all runs.
    optimizer : {"adam", "sgd"}
        Step rule (both as PyTorch computes them). The library's Adam: the
        forward model must learn the effect of locomotion to a fraction of a
        percent, on top of the much larger effect of the gaze command, and
        within the step budget.
    forward_lr, inverse_lr : float
        Learning rates of the two networks (> 0).
    lr_schedule : {"cosine", "constant"}
        Cosine annealing to 0 over the step budget (library), or constant.
    momentum : float
        Momentum of SGD, in [0, 1).
    betas : tuple of float
        Adam's moment decay rates.
    eps : float
        Adam's denominator guard (> 0).
    batch_size : int
        Samples per training step (>= 1); the paper's online learning is 1.
        The library's 32 averages the camera noise of the targets enough for
        the forward model to learn the locomotion's effect to a fraction of a
        percent within the budget. Online, a minibatch is this step's sample
        and ``batch_size - 1`` drawn from the replay memory of past steps.
        Refused by :meth:`fit` when larger than the data (scripted) or the
        replay memory (online), or when its index arrays would exceed 1 GiB.
    forward_stop, inverse_stop : StopRule
        Stop rules of the two networks (library: the paper's numbers in
        scaled units, ``StopRule(units="scaled")``).
    distal_error : {"predicted", "performance"}
        Which distal error trains the inverse model (see the module notes).
    warm_start : float
        When fitting from ``init`` (a curriculum), the fraction ``lambda`` of
        the previous networks kept: the starting weights are ``lambda *
        previous + (1 - lambda) * fresh`` ("shrink and perturb", Ash & Adams
        2020), in [0, 1]. 1 starts exactly from the previous weights; the
        library's 0.5 is needed by its scripted loop: a forward model started
        exactly from stage 2's networks stays, for the whole budget, on a
        plateau where it ignores the new efference copy, while from 0.5 it
        learns as well as from scratch.
    target : int or None
        Slot of the target (default: the experience's or world's target).
    desired_bearing : float
        Desired target bearing ``y*``, rad (0: the centre of view).
    dtype : {"float32", "float64"}
        Arithmetic of the scripted loop's training steps (float32 is about
        twice as fast; the learned pairs are stored in float64). The online
        loop computes in float64.
    record_every : int
        Steps per point of the loss curves.
    progress : bool
        Show a tqdm progress bar on stderr (per phase in the scripted loop,
        over world steps online).
    phases : {"sequential", "concurrent"}
        Online: the paper's two phases (forward model under gaze babbling,
        then the inverse model through the frozen forward model), or both
        networks learning from the first step.
    babble_std : float
        Online, phase 1: standard deviation of the babbling gaze command,
        rad/s (>= 0).
    babble_tau : float
        Online, phase 1: time constant with which the babbling gaze returns to
        the episode's resting posture (proprioception), s (> 0).
    explore_std : float
        Online, phase 2: standard deviation of the exploration noise added to
        the inverse model's command, rad/s (>= 0).
    replay : int
        Online: capacity of the replay memory the minibatches are drawn from,
        samples (>= 1); unused when ``batch_size`` is 1.
    range_gate : float or None
        Online: the largest range error, m, at which the robot's association
        lets a detection continue a cup's track (None: bearings only).

    Attributes
    ----------
    pairs_ : tuple of LearnedPair
        The trained networks, one pair per run.
    result_ : TrainingResult
        Steps, convergence and loss curves.
    forward_weights_ : numpy.ndarray, shape (R, P_f)
        All runs' forward-model weights.
    inverse_weights_ : numpy.ndarray, shape (R, P_i)
        All runs' inverse-model weights.
    n_runs_ : int
        Number of runs trained.
    fit_time_ : float
        Seconds the fit took.
    reference_errors_ : dict
        Online: ``"identity"`` (R,), the forward model's error had it
        predicted no change, and ``"noise_floor"``, the camera noise of two
        frames, both rad² (beside the 0.0005 of the stop rule).

    Notes
    -----
    Per-run streams: the forward model's initial weights, the inverse
    model's, and (scripted) the two minibatch sequences come from
    :func:`~mentaltrack.learners.experience.derived_seed` of the run's seed
    with purposes 1-4; online, the world's and the robot's draws come from
    purposes 10 and 11, per episode; nothing else is random.

    Examples
    --------
    >>> from mentaltrack.tasks import ThreeCupsScene
    >>> from mentaltrack.learners import (DistalTeacher, ExperienceConfig, StopRule,
    ...                                   generate_experience)
    >>> model = ThreeCupsScene().robot_model()
    >>> exp = generate_experience(model, 3, [0, 1], ExperienceConfig(n_episodes=2, n_steps=50))
    >>> teacher = DistalTeacher(forward_stop=StopRule(max_steps=20),
    ...                         inverse_stop=StopRule(max_steps=20)).fit(exp)
    >>> len(teacher.pairs_)
    2
    """

    def __init__(
        self,
        hidden: int = 15,
        inverse_hidden: int = 15,
        activation: str = "tanh",
        residual: bool = True,
        shortcut: bool = True,
        scaling: Any = "auto",
        optimizer: str = "adam",
        forward_lr: float = 3e-3,
        inverse_lr: float = 3e-3,
        lr_schedule: str = "cosine",
        momentum: float = 0.9,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        batch_size: int = 32,
        forward_stop: StopRule = _LIBRARY_STOP,
        inverse_stop: StopRule = _LIBRARY_STOP,
        distal_error: str = "predicted",
        warm_start: float = 0.5,
        target: int | None = None,
        desired_bearing: float = 0.0,
        dtype: str = "float32",
        record_every: int = 500,
        progress: bool = False,
        phases: str = "sequential",
        babble_std: float = 0.3,
        babble_tau: float = 2.0,
        explore_std: float = 0.05,
        replay: int = 32_000,
        range_gate: float | None = 0.25,
    ) -> None:
        self.hidden = hidden
        self.inverse_hidden = inverse_hidden
        self.activation = activation
        self.residual = residual
        self.shortcut = shortcut
        self.scaling = scaling
        self.optimizer = optimizer
        self.forward_lr = forward_lr
        self.inverse_lr = inverse_lr
        self.lr_schedule = lr_schedule
        self.momentum = momentum
        self.betas = betas
        self.eps = eps
        self.batch_size = batch_size
        self.forward_stop = forward_stop
        self.inverse_stop = inverse_stop
        self.distal_error = distal_error
        self.warm_start = warm_start
        self.target = target
        self.desired_bearing = desired_bearing
        self.dtype = dtype
        self.record_every = record_every
        self.progress = progress
        self.phases = phases
        self.babble_std = babble_std
        self.babble_tau = babble_tau
        self.explore_std = explore_std
        self.replay = replay
        self.range_gate = range_gate

    @classmethod
    def preset(cls, name: str, **params: Any) -> DistalTeacher:
        """A teacher with one of the :data:`PRESETS`, and some hyperparameters changed.

        Parameters
        ----------
        name : {"paper", "library"}
            The preset.
        **params
            Hyperparameters to set on top of it.

        Returns
        -------
        DistalTeacher
        """
        if name not in PRESETS:
            raise ValueError(f"name must be one of {tuple(PRESETS)}, got {name!r}")
        return cls(**{**PRESETS[name], **params})

    @classmethod
    def quick(cls, **params: Any) -> DistalTeacher:
        """A reduced step budget (15 000 / 7 500 steps), for smoke tests and CI.

        With :meth:`ExperienceConfig.quick` it trains the three stages of a run
        in about a second; the default budget is what results should use.

        Parameters
        ----------
        **params
            Hyperparameters to set on top of the quick preset (the library's
            choices otherwise).

        Returns
        -------
        DistalTeacher
        """
        base: dict[str, Any] = dict(forward_stop=StopRule(max_steps=15_000, units="scaled"),
                                    inverse_stop=StopRule(max_steps=7_500, units="scaled"))
        base.update(params)
        return cls(**base)

    # ------------------------------------------------------------ sklearn API
    _PARAMS = ("hidden", "inverse_hidden", "activation", "residual", "shortcut", "scaling",
               "optimizer", "forward_lr", "inverse_lr", "lr_schedule", "momentum", "betas",
               "eps", "batch_size", "forward_stop", "inverse_stop", "distal_error", "warm_start",
               "target", "desired_bearing", "dtype", "record_every", "progress", "phases",
               "babble_std", "babble_tau", "explore_std", "replay", "range_gate")

    def get_params(self, deep: bool = True) -> dict:
        """The hyperparameters (scikit-learn's ``get_params``).

        Parameters
        ----------
        deep : bool
            Ignored (no nested estimators); kept for scikit-learn.

        Returns
        -------
        dict
        """
        return {k: getattr(self, k) for k in self._PARAMS}

    def set_params(self, **params: Any) -> DistalTeacher:
        """Set some hyperparameters (scikit-learn's ``set_params``; checked by :meth:`fit`).

        Parameters
        ----------
        **params
            New hyperparameter values.

        Returns
        -------
        DistalTeacher
            ``self``.
        """
        unknown = sorted(set(params) - set(self._PARAMS))
        if unknown:
            raise ValueError(f"DistalTeacher has no hyperparameter(s) {unknown}; valid: "
                             f"{list(self._PARAMS)}")
        for k, v in params.items():
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        import inspect

        defaults = {k: p.default for k, p in inspect.signature(type(self)).parameters.items()}
        changed = [f"{k}={getattr(self, k)!r}" for k in self._PARAMS
                   if not _same(getattr(self, k), defaults[k])]
        return f"DistalTeacher({', '.join(changed)})"

    def _repr_html_(self) -> str:
        """HTML repr in notebooks: scikit-learn's estimator diagram when it is installed."""
        try:
            from sklearn.utils import estimator_html_repr
        except ImportError:
            import html

            return f"<pre>{html.escape(repr(self))}</pre>"
        return estimator_html_repr(self)

    def __sklearn_tags__(self) -> Any:
        """scikit-learn's estimator tags (imported only when scikit-learn asks for them).

        Returns
        -------
        sklearn.utils.Tags
            No target (the robot's experience is its own teacher), no
            scikit-learn input validation (fit takes a World or an Experience).
        """
        from sklearn.utils import Tags, TargetTags

        return Tags(estimator_type=None, target_tags=TargetTags(required=False),
                    no_validation=True)

    def __sklearn_is_fitted__(self) -> bool:
        """Whether :meth:`fit` has run (for ``sklearn.utils.validation.check_is_fitted``)."""
        return hasattr(self, "pairs_")

    def spec(self, n_cups: int = 3) -> NetworkSpec:
        """The architecture these hyperparameters give (checked).

        Parameters
        ----------
        n_cups : int
            Number of cups.

        Returns
        -------
        NetworkSpec
        """
        return NetworkSpec(n_cups, self.hidden, self.inverse_hidden, self.activation,
                           self.residual, self.shortcut)

    def hyperparameters(self) -> dict:
        """JSON-ready hyperparameters (saved with the weights).

        Returns
        -------
        dict
        """
        d = {k: getattr(self, k) for k in self._PARAMS if k not in
             ("scaling", "forward_stop", "inverse_stop", "betas", "progress")}
        d["scaling"] = (self.scaling if isinstance(self.scaling, str)
                        else self.scaling.to_dict())
        d["forward_stop"] = self.forward_stop.to_dict()
        d["inverse_stop"] = self.inverse_stop.to_dict()
        d["betas"] = [float(b) for b in self.betas]
        return d

    def _resolve(self, n_cups: int, default_target: int, *, online: bool) -> _Resolved:
        """Check every hyperparameter (before any work) and resolve the defaults."""
        spec = NetworkSpec(n_cups, self.hidden, self.inverse_hidden, self.activation,
                           self.residual, self.shortcut)
        scaling = self.scaling
        if isinstance(scaling, str):
            if scaling not in ("auto", "standardize", "limits"):
                raise ValueError(f"scaling must be 'auto', 'standardize', 'limits' or a Scaling, "
                                 f"got {scaling!r}")
            if scaling == "auto":
                scaling = "limits" if online else "standardize"
            if online and scaling == "standardize":
                raise ValueError("scaling='standardize' needs recorded experience; online "
                                 "learning uses scaling='limits' (or 'auto', or a Scaling)")
        elif isinstance(scaling, Scaling):
            if scaling.n_cups != n_cups:
                raise ValueError(f"scaling is for {scaling.n_cups} cups, the data has {n_cups}")
        else:
            raise ValueError(f"scaling must be 'auto', 'standardize', 'limits' or a Scaling, got "
                             f"{scaling!r}")
        for name, allowed in (("optimizer", OPTIMIZERS), ("lr_schedule", SCHEDULES),
                              ("distal_error", DISTAL_ERRORS), ("phases", PHASES),
                              ("dtype", tuple(_DTYPES))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        try:
            b1, b2 = (float(b) for b in self.betas)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"betas must be a pair of floats, got {self.betas!r}") from exc
        check_interval("betas[0]", b1, 0.0, 1.0, closed=(True, False))
        check_interval("betas[1]", b2, 0.0, 1.0, closed=(True, False))
        for name in ("forward_stop", "inverse_stop"):
            if not isinstance(getattr(self, name), StopRule):
                raise TypeError(f"{name} must be a StopRule, got {getattr(self, name)!r}")
        target = default_target if self.target is None else check_int("target", self.target,
                                                                       minimum=0)
        if target >= n_cups:
            raise ValueError(f"target must be < the number of cups {n_cups}, got {target}")
        if not isinstance(self.progress, (bool, np.bool_)):
            raise TypeError(f"progress must be a bool, got {self.progress!r}")
        range_gate = None if self.range_gate is None else check_positive("range_gate",
                                                                         self.range_gate)
        batch_size = check_int("batch_size", self.batch_size, minimum=1)
        replay = check_int("replay", self.replay, minimum=1)
        if online and batch_size > 1 and replay < batch_size:
            raise ValueError(f"replay must hold at least batch_size = {batch_size} samples "
                             f"online, got {replay}")
        return _Resolved(
            spec=spec, scaling=scaling, optimizer=self.optimizer,
            forward_lr=check_positive("forward_lr", self.forward_lr),
            inverse_lr=check_positive("inverse_lr", self.inverse_lr),
            lr_schedule=self.lr_schedule,
            momentum=check_interval("momentum", self.momentum, 0.0, 1.0, closed=(True, False)),
            betas=(b1, b2), eps=check_positive("eps", self.eps),
            batch_size=batch_size,
            forward_stop=self.forward_stop, inverse_stop=self.inverse_stop,
            distal_error=self.distal_error,
            warm_start=check_interval("warm_start", self.warm_start, 0.0, 1.0,
                                      closed=(True, True)),
            target=target, desired_bearing=check_finite_scalar("desired_bearing",
                                                               self.desired_bearing),
            dtype=self.dtype, record_every=check_int("record_every", self.record_every, minimum=1),
            progress=bool(self.progress), phases=self.phases,
            babble_std=check_nonnegative("babble_std", self.babble_std),
            babble_tau=check_positive("babble_tau", self.babble_tau),
            explore_std=check_nonnegative("explore_std", self.explore_std),
            replay=replay, range_gate=range_gate,
        )

    # ---------------------------------------------------------------- fit
    def fit(self, experience: Any, init: Sequence[LearnedPair] | None = None) -> DistalTeacher:
        """Train both networks of every run: online in a world, or on recorded experience.

        Parameters
        ----------
        experience : World or Experience
            A :class:`~mentaltrack.learners.online.World` of ``R`` runs to act
            and learn in (online, :class:`~mentaltrack.learners.online.OnlineLearning`),
            or a recorded :class:`~mentaltrack.learners.experience.Experience`
            of ``R`` runs (the scripted loop, any mix of seeds and abilities).
        init : sequence of LearnedPair, optional
            Each run's starting networks (a curriculum's previous stage), with
            the same architecture; their weights are re-expressed in this
            fit's scaling (:func:`~mentaltrack.learners.models.rescale_weights`,
            which keeps their function) and mixed with fresh weights by
            ``warm_start``. Default: fresh random weights.

        Returns
        -------
        DistalTeacher
            ``self``, fitted.
        """
        from mentaltrack.learners.online import OnlineLearning, World

        if isinstance(experience, World):
            t0 = time.perf_counter()
            loop = OnlineLearning(self, experience, init)
            h = loop.h
            if h.batch_size > 1:
                _check_index_bytes(experience.n_runs * min(h.replay, h.forward_stop.max_steps
                                                           + h.inverse_stop.max_steps)
                                   * (3 * experience.n_cups + 4) * 8, "replay")
            state = loop.advance(loop.start())
            return self._fitted(loop.pairs(state), loop.result(state), t0,
                                loop.reference_errors(state))
        if not isinstance(experience, Experience):
            raise TypeError(f"experience must be a World (online) or an Experience (scripted), "
                            f"got {type(experience).__name__}")
        return self._fit_scripted(experience, init)

    def _fitted(self, pairs: tuple[LearnedPair, ...], result: TrainingResult, t0: float,
                reference: dict | None) -> DistalTeacher:
        wf = np.stack([p.forward_weights for p in pairs])
        wi = np.stack([p.inverse_weights for p in pairs])
        if not (np.isfinite(wf).all() and np.isfinite(wi).all()):
            raise FloatingPointError("training produced non-finite weights; lower the learning "
                                     "rates")
        self.pairs_ = pairs
        self.forward_weights_ = _readonly(wf)
        self.inverse_weights_ = _readonly(wi)
        self.result_ = result
        self.n_runs_ = len(pairs)
        self.reference_errors_ = reference
        self.fit_time_ = time.perf_counter() - t0
        return self

    def _fit_scripted(self, experience: Experience, init: Sequence[LearnedPair] | None
                      ) -> DistalTeacher:
        m = experience.n_cups
        h = self._resolve(m, experience.config.target, online=False)
        spec, target = h.spec, h.target
        R = experience.n_runs
        if init is not None:
            init = tuple(init)
            if len(init) != R or not all(isinstance(p, LearnedPair) for p in init):
                raise TypeError(f"init must be {R} LearnedPair (one per run), got {init!r:.200}")
            for i, p in enumerate(init):
                if p.spec != spec:
                    raise ValueError(f"init[{i}] has architecture {p.spec}, expected {spec}")
                if p.target != target:
                    raise ValueError(f"init[{i}] was trained for target {p.target}, expected "
                                     f"{target}")
        frames = experience.bearings.shape[1] * (experience.bearings.shape[2] - 1)
        if h.batch_size > frames:
            raise ValueError(f"batch_size must be <= the {frames} frames of a run's experience, "
                             f"got {h.batch_size}")
        _check_index_bytes(R * _fused._CHUNK * h.batch_size * 8, "batch_size")
        dtype = np.dtype(_DTYPES[h.dtype])
        f_stop, i_stop = h.forward_stop, h.inverse_stop
        t0 = time.perf_counter()

        # ---------------------------------------------------------- data
        fwd_x, fwd_t, inv_x, inv_e0, inv_rows, scalings = [], [], [], [], [], []
        y_star = h.desired_bearing
        if h.scaling == "limits":
            scaling = Scaling.from_limits(m, experience.model.params,
                                          _field_of_view(experience), residual=spec.residual)
        else:
            scaling = h.scaling
        for r in range(R):
            x, tg, xi, e0, rows, sc = _run_data(experience, r, spec, scaling, target, y_star)
            fwd_x.append(x)
            fwd_t.append(tg)
            inv_x.append(xi)
            inv_e0.append(e0)
            inv_rows.append(rows)
            scalings.append(sc)
        n_f = np.array([len(a) for a in fwd_x])
        n_i = np.array([len(a) for a in inv_x])
        for name, n in (("forward", n_f), ("inverse", n_i)):
            if (n < 1).any():
                raise ValueError(
                    f"experience gives run(s) {np.flatnonzero(n < 1).tolist()} no {name}-model "
                    "sample (no frame with every cup seen); generate more experience"
                )
        if h.batch_size > min(n_f.min(), n_i.min()):
            raise ValueError(f"batch_size must be <= the fewest training samples of a run "
                             f"({min(n_f.min(), n_i.min())}), got {h.batch_size}")
        X = _stack(fwd_x, dtype, ones=True)
        T = _stack(fwd_t, dtype)
        XI = _stack(inv_x, dtype, ones=True)
        E0 = _stack([e[:, None] for e in inv_e0], dtype)[..., 0]

        lay_f, lay_i = spec.forward_layout, spec.inverse_layout
        theta_f = np.empty((R, lay_f.size))
        theta_i = np.empty((R, lay_i.size))
        lam = float(h.warm_start)
        for r in range(R):
            theta_f[r] = lay_f.init(_gen(experience, r, 1))
            theta_i[r] = lay_i.init(_gen(experience, r, 2))
            if init is not None:
                wf, wi = rescale_weights(spec, init[r].forward_weights, init[r].inverse_weights,
                                         init[r].scaling, scalings[r])
                if lam < 1.0:
                    wf = lam * wf + (1.0 - lam) * theta_f[r]
                    wi = lam * wi + (1.0 - lam) * theta_i[r]
                theta_f[r], theta_i[r] = wf, wi
        out_scale = np.stack([s.output_scale for s in scalings])

        # ---------------------------------------------------- forward phase
        def optimizer(shape: tuple[int, int], dt: np.dtype) -> _fused.Optimizer:
            if h.optimizer == "adam":
                return _fused.Adam(shape, dt, h.betas, h.eps)
            return _fused.SGD(shape, dt, h.momentum)

        common: _fused.PhaseOptions = dict(batch_size=h.batch_size, make_optimizer=optimizer,
                                           schedule=h.lr_schedule, record_every=h.record_every,
                                           progress=h.progress)
        fk = _fused.ForwardKernel(lay_f, spec.activation, X, T,
                                  out_scale if f_stop.units == "rad2" else None)
        fwd = _fused.run_phase(
            fk, theta_f.astype(dtype), n_f, [_gen(experience, r, 3) for r in range(R)],
            max_steps=f_stop.max_steps, threshold=f_stop.threshold, patience=f_stop.patience,
            lr=h.forward_lr, label="forward model", **common)

        # ---------------------------------------------------- inverse phase
        world = None
        if h.distal_error == "performance":
            world = _World(experience, inv_rows, scalings, target, y_star)
        ik = _fused.InverseKernel(lay_i, lay_f, spec.activation, target, XI, E0, fwd.theta,
                                  h.distal_error, world,
                                  out_scale[:, target] if i_stop.units == "rad2" else None)
        inv = _fused.run_phase(
            ik, theta_i.astype(dtype), n_i, [_gen(experience, r, 4) for r in range(R)],
            max_steps=i_stop.max_steps, threshold=i_stop.threshold, patience=i_stop.patience,
            lr=h.inverse_lr, label="inverse model", **common)

        # ---------------------------------------------------------- results
        wf = fwd.theta.astype(np.float64)
        wi = inv.theta.astype(np.float64)
        pairs = tuple(
            LearnedPair(spec, wf[r], wi[r], scalings[r], experience.abilities[r], target, y_star)
            for r in range(R)
        )
        result = TrainingResult(
            _phase_result(fwd, h.record_every), _phase_result(inv, h.record_every),
            _readonly(np.stack([n_f, n_i], axis=-1)),
        )
        return self._fitted(pairs, result, t0, None)

    def _check_fitted(self) -> None:
        if not hasattr(self, "pairs_"):
            raise AttributeError("this DistalTeacher is not fitted yet; call fit(experience)")

    def save(self, path: Any) -> None:
        """Write the fitted pairs and these hyperparameters to one file, atomically.

        Parameters
        ----------
        path : str or path-like
            Destination (``.npz``).
        """
        from mentaltrack.learners.io import save_pairs

        self._check_fitted()
        save_pairs(path, self.pairs_, hyperparameters=self.hyperparameters())


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b) and type(a) is type(b)
    except (TypeError, ValueError):
        return a is b


def _check_index_bytes(n_bytes: int, name: str) -> None:
    if n_bytes > _MAX_INDEX_BYTES:
        raise ValueError(f"{name} is too large: its arrays would take {n_bytes / 2**30:.1f} GiB "
                         f"(at most {_MAX_INDEX_BYTES / 2**30:.0f} GiB); lower it")


def _field_of_view(experience: Experience) -> float:
    """The field of view the experience was seen with (the default camera's if unknown)."""
    from mentaltrack.sensors import Camera

    return float(getattr(experience, "field_of_view", Camera(experience.model).field_of_view))


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def _gen(experience: Experience, run: int, purpose: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(derived_seed(experience.seeds[run], purpose)))


def _stack(arrays: list[np.ndarray], dtype: np.dtype, ones: bool = False) -> np.ndarray:
    n = max(len(a) for a in arrays)
    k = arrays[0].shape[1]
    out = np.zeros((len(arrays), n, k + (1 if ones else 0)), dtype=dtype)
    for r, a in enumerate(arrays):
        out[r, : len(a), :k] = a
    if ones:
        out[..., k] = 1.0
    return out


def _run_data(experience: Experience, r: int, spec: NetworkSpec, scaling: Any, target: int,
              y_star: float) -> tuple:
    """One run's training samples, in network units, and its scaling."""
    m = spec.n_cups
    y = experience.bearings[r]  # (E, T + 1, m)
    vis = experience.visible[r]
    own = experience.abilities[r].self_locomotion
    u_m = experience.locomotion[r] if own else np.zeros_like(experience.locomotion[r])
    u_v = experience.gaze_rate[r]
    seen_now = vis[:, :-1].all(axis=-1)
    pair_ok = seen_now & vis[:, 1:].all(axis=-1)
    x_raw = np.concatenate([y[:, :-1], u_m, u_v[..., None]], axis=-1)
    if spec.residual:
        t_raw = wrap_angle(y[:, 1:] - y[:, :-1])
    else:
        t_raw = y[:, 1:]
    xf, tf = x_raw[pair_ok], t_raw[pair_ok]
    if isinstance(scaling, Scaling):
        sc = scaling
    else:
        if len(xf) < 2:
            raise ValueError(f"experience gives run {r} fewer than 2 forward-model samples")
        sc = Scaling.standardize(xf, tf, residual=spec.residual)
    x_f = (xf - sc.input_offset) / sc.input_scale
    t_f = (tf - sc.output_offset) / sc.output_scale
    k = m + 2
    xi_raw = x_raw[..., :k][seen_now]
    x_i = (xi_raw - sc.input_offset[:k]) / sc.input_scale[:k]
    base = y[:, :-1, target][seen_now] if spec.residual else 0.0
    e0 = (base + sc.output_offset[target] - y_star) / sc.output_scale[target]
    e0 = np.broadcast_to(e0, (len(x_i),)).copy()
    rows = np.argwhere(seen_now)  # (N_i, 2): episode, step
    return x_f, t_f, x_i, e0, rows, sc


class _World:
    """The simulated robot for the performance error: executes the inverse model's command."""

    def __init__(self, experience: Experience, rows: list[np.ndarray], scalings: list[Scaling],
                 target: int, y_star: float) -> None:
        n = max(len(a) for a in rows)
        R = experience.n_runs
        self.n = n
        self.x = np.zeros((R * n, 6))
        self.move = np.zeros((R * n, 2))
        for r, rw in enumerate(rows):
            self.x[r * n : r * n + len(rw)] = experience.states[r][rw[:, 0], rw[:, 1]]
            self.move[r * n : r * n + len(rw)] = experience.executed[r][rw[:, 0], rw[:, 1]]
        self.model = experience.model
        self.share = np.array([a.body_share if a.body_rotation else 0.0
                               for a in experience.abilities])
        self.u_off = np.array([s.input_offset[-1] for s in scalings])
        self.u_scale = np.array([s.input_scale[-1] for s in scalings])
        self.o_off = np.array([s.output_offset[target] for s in scalings])
        self.o_scale = np.array([s.output_scale[target] for s in scalings])
        self.target, self.y_star = target, y_star

    def __call__(self, runs: np.ndarray, flat: np.ndarray, u: np.ndarray) -> np.ndarray:
        r_of = np.repeat(runs, u.shape[1])
        u_v = self.u_off[r_of] + self.u_scale[r_of] * u.reshape(-1).astype(np.float64)
        turret = self.share[r_of] * u_v
        cmd = np.concatenate([self.move[flat], turret[:, None], (u_v - turret)[:, None],
                              np.zeros((len(flat), 1))], axis=-1)
        b_next = self.model.bearing(self.model.f(self.x[flat], cmd))[:, self.target]
        return (b_next - self.y_star) / self.o_scale[r_of]


def _phase_result(out: _fused.PhaseOutcome, record_every: int) -> PhaseResult:
    return PhaseResult(_readonly(out.steps), _readonly(out.converged),
                       _readonly(out.final_error), _readonly(out.curve), int(record_every),
                       float(out.wall_time))

