"""Distal-teacher training of the forward and inverse models (Jordan & Rumelhart 1992).

:class:`DistalTeacher` is a scikit-learn-style estimator: hyperparameters in
``__init__``, :meth:`DistalTeacher.fit` on an
:class:`~mentaltrack.learners.experience.Experience` of ``R`` runs returns
``self``, and the learned state ends in ``_`` (``pairs_``, ``result_``, ...).
All runs of the experience -- seeds and stages alike -- are trained together
by hand-fused batched steps, each run with its own stop; a run's weights are
bit-identical whether it is trained alone or in any batch.

Training, in the paper's order (section 3.2):

1. **Forward model** on its prediction error. One training step draws a
   minibatch of ``batch_size`` samples ``(y[n], u_m[n], u_v[n]) -> y[n+1]``
   (frames where all cups are seen) and takes one optimiser step on the mean
   squared prediction error in the networks' scaled units,
   :math:`\\frac{1}{B m}\\sum \\|(\\hat y - y)/s\\|^2` (``s`` the output
   scale of :class:`~mentaltrack.learners.networks.Scaling`). That number,
   before the step, is the step's *error* in the stop rule.
2. **Inverse model** through the frozen forward model. One step draws
   ``batch_size`` frames ``(y[n], u_m[n])``, computes the command
   ``u_v = I(y, u_m)``, and the distal error on the target's slot,
   :math:`e = (\\hat y_t - y^*_t)/s_t`, where :math:`\\hat y_t` is

   - ``distal_error="predicted"`` (default): the forward model's prediction
     :math:`F(y, u_m, u_v)_t` -- Jordan & Rumelhart's *predicted performance
     error*;
   - ``distal_error="performance"``: the real outcome -- the command is
     executed on the simulated robot from the recorded state, with the
     recorded locomotion, and the noise-free bearing of the target is read
     (*performance error*, the world in the loop).

   The error is back-propagated through the frozen forward model's Jacobian
   :math:`J = \\partial F_t/\\partial u_v` into the inverse model's weights
   (loss :math:`\\overline{e^2}`). The step's error in the stop rule is the
   paper's command error :math:`u_v^* - u_v`, i.e. the mean of
   :math:`(J e)^2` over the minibatch in scaled units.

Stop rule (the paper's section 4.1, :class:`StopRule`): a run stops when its
step error has been below ``threshold`` (0.0005) for ``patience`` (50)
consecutive steps, or after ``max_steps`` (50 000).

The default is the predicted performance error: mental tracking runs the
inverse model *through the forward model's own predictions* (the paper's
figure 4), so what matters is that the command centres the target in the
forward model's view; it is also deterministic given the forward model, which
lets the stop rule work. The performance-error variant is there to compare.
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
    check_positive,
)
from mentaltrack.dynamics.model import wrap_angle
from mentaltrack.learners import _fused
from mentaltrack.learners.experience import Experience, derived_seed
from mentaltrack.learners.models import LearnedPair, rescale_weights
from mentaltrack.learners.networks import NetworkSpec, Scaling

__all__ = ["StopRule", "PhaseResult", "TrainingResult", "DistalTeacher", "DISTAL_ERRORS",
           "OPTIMIZERS", "SCHEDULES"]

#: Values of ``DistalTeacher(distal_error=...)``.
DISTAL_ERRORS: tuple[str, ...] = ("predicted", "performance")
#: Values of ``DistalTeacher(optimizer=...)``.
OPTIMIZERS: tuple[str, ...] = ("adam", "sgd")
#: Values of ``DistalTeacher(lr_schedule=...)``.
SCHEDULES: tuple[str, ...] = ("cosine", "constant")

_DTYPES = {"float32": np.float32, "float64": np.float64}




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
    """

    threshold: float = 5e-4
    patience: int = 50
    max_steps: int = 50_000

    def __post_init__(self) -> None:
        object.__setattr__(self, "threshold", check_positive("threshold", self.threshold))
        object.__setattr__(self, "patience", check_int("patience", self.patience, minimum=1))
        object.__setattr__(self, "max_steps", check_int("max_steps", self.max_steps, minimum=1))

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"threshold": self.threshold, "patience": self.patience,
                "max_steps": self.max_steps}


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


class DistalTeacher:
    """Jordan--Rumelhart forward and inverse models, trained for a batch of runs.

    Parameters
    ----------
    hidden : int
        Hidden units of the forward model (the paper's 15).
    inverse_hidden : int
        Hidden units of the inverse model (the paper's 15).
    activation : {"tanh", "logistic"}
        Hidden activation (see :class:`~mentaltrack.learners.networks.NetworkSpec`).
    residual : bool
        Forward model predicts the change of the bearings (default).
    shortcut : bool
        Direct input-to-output connections in both networks (default).
    scaling : "standardize" or Scaling
        Input and output scaling: from each run's experience (default), or
        one fixed :class:`~mentaltrack.learners.networks.Scaling` for all runs.
    optimizer : {"adam", "sgd"}
        Step rule (both as PyTorch computes them). Default Adam: the
        forward model must learn the effect of locomotion to a fraction of a
        percent, on top of the much larger effect of the gaze command, and
        within the step budget.
    forward_lr, inverse_lr : float
        Learning rates of the two networks (> 0).
    lr_schedule : {"cosine", "constant"}
        Cosine annealing to 0 over the step budget (default), or constant.
    momentum : float
        Momentum of SGD, in [0, 1).
    betas : tuple of float
        Adam's moment decay rates.
    eps : float
        Adam's denominator guard (> 0).
    batch_size : int
        Samples per training step (>= 1); the paper's online learning is 1.
        The default 32 averages the camera noise of the targets enough for the
        forward model to learn the locomotion's effect to a fraction of a
        percent within the budget (64 scored about the same on the three-cups
        test and cost twice the time: ``benchmarks/bench_training.py``).
    forward_stop, inverse_stop : StopRule
        Stop rules of the two networks (the paper's numbers by default).
    distal_error : {"predicted", "performance"}
        Which distal error trains the inverse model (see the module notes).
    warm_start : float
        When fitting from ``init`` (a curriculum), the fraction ``lambda`` of
        the previous networks kept: the starting weights are ``lambda *
        previous + (1 - lambda) * fresh`` ("shrink and perturb", Ash & Adams
        2020), in [0, 1]. 1 starts exactly from the previous weights; the
        default 0.5 is needed in practice: a forward model started exactly
        from stage 2's networks stays, for the whole budget, on a plateau
        where it ignores the new efference copy (its one-step error stays at
        stage 2's level), while from 0.5 it learns as well as from scratch.
    target : int or None
        Slot of the target (default: the experience's target).
    desired_bearing : float
        Desired target bearing ``y*``, rad (0: the centre of view).
    dtype : {"float32", "float64"}
        Arithmetic of the training steps (float32 is about twice as fast; the
        learned pairs are stored in float64).
    record_every : int
        Steps per point of the loss curves.
    progress : bool
        Show a tqdm progress bar per phase on stderr.

    Attributes
    ----------
    pairs_ : tuple of LearnedPair
        The trained networks, one pair per run of the experience.
    result_ : TrainingResult
        Steps, convergence and loss curves.
    forward_weights_ : numpy.ndarray, shape (R, P_f)
        All runs' forward-model weights.
    inverse_weights_ : numpy.ndarray, shape (R, P_i)
        All runs' inverse-model weights.
    n_runs_ : int
        Number of runs trained.

    Notes
    -----
    Per-run streams: the forward model's initial weights, the inverse
    model's, and the two minibatch sequences come from
    :func:`~mentaltrack.learners.experience.derived_seed` of the run's seed
    with purposes 1-4; nothing else is random.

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
        scaling: Any = "standardize",
        optimizer: str = "adam",
        forward_lr: float = 3e-3,
        inverse_lr: float = 3e-3,
        lr_schedule: str = "cosine",
        momentum: float = 0.9,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        batch_size: int = 32,
        forward_stop: StopRule | None = None,
        inverse_stop: StopRule | None = None,
        distal_error: str = "predicted",
        warm_start: float = 0.5,
        target: int | None = None,
        desired_bearing: float = 0.0,
        dtype: str = "float32",
        record_every: int = 500,
        progress: bool = False,
    ) -> None:
        # validate everything now (fail before any work); store as given
        NetworkSpec(3, hidden, inverse_hidden, activation, residual, shortcut)
        if not (isinstance(scaling, Scaling) or scaling == "standardize"):
            raise ValueError(f"scaling must be 'standardize' or a Scaling, got {scaling!r}")
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
        check_positive("forward_lr", forward_lr)
        check_positive("inverse_lr", inverse_lr)
        if lr_schedule not in SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {SCHEDULES}, got {lr_schedule!r}")
        check_interval("momentum", momentum, 0.0, 1.0, closed=(True, False))
        try:
            b1, b2 = (float(b) for b in betas)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"betas must be a pair of floats, got {betas!r}") from exc
        check_interval("betas[0]", b1, 0.0, 1.0, closed=(True, False))
        check_interval("betas[1]", b2, 0.0, 1.0, closed=(True, False))
        check_positive("eps", eps)
        check_int("batch_size", batch_size, minimum=1)
        for name, rule in (("forward_stop", forward_stop), ("inverse_stop", inverse_stop)):
            if rule is not None and not isinstance(rule, StopRule):
                raise TypeError(f"{name} must be a StopRule or None, got {rule!r}")
        if distal_error not in DISTAL_ERRORS:
            raise ValueError(f"distal_error must be one of {DISTAL_ERRORS}, got {distal_error!r}")
        check_interval("warm_start", warm_start, 0.0, 1.0, closed=(True, True))
        if target is not None:
            check_int("target", target, minimum=0)
        check_finite_scalar("desired_bearing", desired_bearing)
        if dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {tuple(_DTYPES)}, got {dtype!r}")
        check_int("record_every", record_every, minimum=1)
        if not isinstance(progress, (bool, np.bool_)):
            raise TypeError(f"progress must be a bool, got {progress!r}")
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

    @classmethod
    def quick(cls, **params: Any) -> DistalTeacher:
        """A reduced step budget (15 000 / 7 500 steps), for smoke tests and CI.

        With :meth:`ExperienceConfig.quick` it trains the three stages of a run
        in about a second; the default budget is what results should use.

        Parameters
        ----------
        **params
            Hyperparameters to set on top of the quick preset.

        Returns
        -------
        DistalTeacher
        """
        base: dict[str, Any] = dict(forward_stop=StopRule(max_steps=15_000),
                                    inverse_stop=StopRule(max_steps=7_500))
        base.update(params)
        return cls(**base)

    # ------------------------------------------------------------ sklearn API
    _PARAMS = ("hidden", "inverse_hidden", "activation", "residual", "shortcut", "scaling",
               "optimizer", "forward_lr", "inverse_lr", "lr_schedule", "momentum", "betas",
               "eps", "batch_size", "forward_stop", "inverse_stop", "distal_error", "warm_start",
               "target", "desired_bearing", "dtype", "record_every", "progress")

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
        """A teacher with some hyperparameters changed, validated (returns ``self``).

        Parameters
        ----------
        **params
            New hyperparameter values.

        Returns
        -------
        DistalTeacher
        """
        unknown = set(params) - set(self._PARAMS)
        if unknown:
            raise ValueError(f"DistalTeacher has no hyperparameter(s) {sorted(unknown)}")
        values = self.get_params()
        values.update(params)
        self.__init__(**values)  # type: ignore[misc]
        return self

    def __repr__(self) -> str:
        return f"DistalTeacher(hidden={self.hidden}, optimizer={self.optimizer!r}, ...)"

    def spec(self, n_cups: int = 3) -> NetworkSpec:
        """The architecture these hyperparameters give.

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
        d["forward_stop"] = (self.forward_stop or StopRule()).to_dict()
        d["inverse_stop"] = (self.inverse_stop or StopRule()).to_dict()
        d["betas"] = [float(b) for b in self.betas]
        return d

    # ---------------------------------------------------------------- fit
    def fit(self, experience: Experience, init: Sequence[LearnedPair] | None = None
            ) -> DistalTeacher:
        """Train both networks of every run of the experience.

        Parameters
        ----------
        experience : Experience
            ``R`` runs (any mix of seeds and abilities).
        init : sequence of LearnedPair, optional
            Each run's starting networks (a curriculum's previous stage), with
            the same architecture; their weights are re-expressed in this
            experience's scaling (:func:`~mentaltrack.learners.models.rescale_weights`,
            which keeps their function) and mixed with fresh weights by
            ``warm_start``. Default: fresh random weights.

        Returns
        -------
        DistalTeacher
            ``self``, fitted.
        """
        if not isinstance(experience, Experience):
            raise TypeError(f"experience must be an Experience, got {type(experience).__name__}")
        m = experience.n_cups
        spec = self.spec(m)
        target = experience.config.target if self.target is None else int(self.target)
        if target >= m:
            raise ValueError(f"target must be < the number of cups {m}, got {target}")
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
        if isinstance(self.scaling, Scaling) and self.scaling.n_cups != m:
            raise ValueError(f"scaling is for {self.scaling.n_cups} cups, the experience has {m}")
        dtype = np.dtype(_DTYPES[self.dtype])
        f_stop = self.forward_stop or StopRule()
        i_stop = self.inverse_stop or StopRule()
        t0 = time.perf_counter()

        # ---------------------------------------------------------- data
        fwd_x, fwd_t, inv_x, inv_e0, inv_rows, scalings = [], [], [], [], [], []
        y_star = float(self.desired_bearing)
        for r in range(R):
            x, tg, xi, e0, rows, sc = _run_data(experience, r, spec, self.scaling, target, y_star)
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
        X = _stack(fwd_x, dtype, ones=True)
        T = _stack(fwd_t, dtype)
        XI = _stack(inv_x, dtype, ones=True)
        E0 = _stack([e[:, None] for e in inv_e0], dtype)[..., 0]

        lay_f, lay_i = spec.forward_layout, spec.inverse_layout
        theta_f = np.empty((R, lay_f.size))
        theta_i = np.empty((R, lay_i.size))
        lam = float(self.warm_start)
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

        # ---------------------------------------------------- forward phase
        def optimizer(shape: tuple[int, int], dt: np.dtype) -> Any:
            if self.optimizer == "adam":
                return _fused.Adam(shape, dt, tuple(float(b) for b in self.betas), float(self.eps))
            return _fused.SGD(shape, dt, float(self.momentum))

        common = dict(batch_size=int(self.batch_size), make_optimizer=optimizer,
                      schedule=self.lr_schedule, record_every=int(self.record_every),
                      progress=bool(self.progress))
        fk = _fused.ForwardKernel(lay_f, spec.activation, X, T)
        fwd = _fused.run_phase(
            fk, theta_f.astype(dtype), n_f, [_gen(experience, r, 3) for r in range(R)],
            max_steps=f_stop.max_steps, threshold=f_stop.threshold, patience=f_stop.patience,
            lr=float(self.forward_lr), label="forward model", **common)

        # ---------------------------------------------------- inverse phase
        world = None
        if self.distal_error == "performance":
            world = _World(experience, inv_rows, scalings, target, y_star)
        ik = _fused.InverseKernel(lay_i, lay_f, spec.activation, target, XI, E0, fwd.theta,
                                  self.distal_error, world)
        inv = _fused.run_phase(
            ik, theta_i.astype(dtype), n_i, [_gen(experience, r, 4) for r in range(R)],
            max_steps=i_stop.max_steps, threshold=i_stop.threshold, patience=i_stop.patience,
            lr=float(self.inverse_lr), label="inverse model", **common)

        # ---------------------------------------------------------- results
        wf = fwd.theta.astype(np.float64)
        wi = inv.theta.astype(np.float64)
        if not (np.isfinite(wf).all() and np.isfinite(wi).all()):
            raise FloatingPointError("training produced non-finite weights; lower the learning "
                                     "rates")
        self.pairs_ = tuple(
            LearnedPair(spec, wf[r], wi[r], scalings[r], experience.abilities[r], target, y_star)
            for r in range(R)
        )
        self.forward_weights_ = _readonly(wf)
        self.inverse_weights_ = _readonly(wi)
        self.result_ = TrainingResult(
            _phase_result(fwd, self.record_every), _phase_result(inv, self.record_every),
            _readonly(np.stack([n_f, n_i], axis=-1)),
        )
        self.n_runs_ = R
        self.fit_time_ = time.perf_counter() - t0
        return self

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

