"""Hand-fused, batched training steps for many runs at once (private).

The weights of ``R`` independent runs are stacked, shape ``(R, P)``, and one
step updates all of them with a few NumPy operations on stacked arrays:
``matmul`` over the run axis (one BLAS call per run, the same call whatever
``R``), elementwise ufuncs, and reductions over per-run axes only. Nothing
mixes runs, so a run's arithmetic -- and its weights, bit for bit -- does not
depend on which other runs share the batch. Runs that meet the stop rule leave
the batch (the arrays are compacted), the others go on.

The kernels compute the gradients by hand; ``tests/test_learners_gradients.py``
checks them against PyTorch autograd of the ``nn.Module`` networks and against
finite differences.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypedDict

import numpy as np

from mentaltrack.learners.networks import Layout, _activate

if TYPE_CHECKING:
    import numpy.typing as npt

#: Steps of minibatch indices drawn at a time per run.
_CHUNK = 1024


class _Buffers:
    """Work arrays of the current batch size, reallocated when runs leave."""

    def __init__(self) -> None:
        self._store: dict = {}

    def get(self, key: str, shape: tuple[int, ...], dtype: np.dtype, ones_from: int | None = None
            ) -> np.ndarray:
        buf = self._store.get(key)
        if buf is None or buf.shape != shape or buf.dtype != dtype:
            buf = np.zeros(shape, dtype=dtype)
            if ones_from is not None:
                buf[..., ones_from:] = 1.0
            self._store[key] = buf
        return buf


def _views(layout: Layout, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w1, wo = layout.views(theta)
    if not (np.shares_memory(w1, theta) and np.shares_memory(wo, theta)):
        raise RuntimeError("internal error: weight views must share memory with the flat array")
    return w1, wo


class _ViewCache:
    """``(W1a, Wo)`` views of the current flat array (recomputed when the array changes)."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self._array: np.ndarray | None = None
        self._views: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        views = self._views
        if theta is not self._array or views is None:
            views = self._views = _views(self.layout, theta)
            self._array = theta  # holding the array keeps its identity meaningful
        return views


def _slope_into(act: str, a: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Activation derivative from the activation's output, into ``out``.

    tanh: ``1 - a**2``; logistic: ``a (1 - a)``.
    """
    if act == "tanh":
        np.multiply(a, a, out=out)
        np.subtract(1.0, out, out=out)
    else:
        np.subtract(1.0, a, out=out)
        out *= a
    return out


def mlp_forward(layout: Layout, act: str, views: tuple[np.ndarray, np.ndarray],
                x_aug: np.ndarray, a: np.ndarray, out_cols: slice | None = None) -> np.ndarray:
    """Batched forward pass; fills the hidden activations ``a`` and returns the output.

    ``views`` the ``(W1a, Wo)`` of the stacked weights (R, ...); ``x_aug`` (R, B,
    I + 1) with a last column of ones; ``a`` (R, B, H), contiguous. The output is
    ``a @ W2 + x_aug @ [Ws; b2]`` (shortcut) or ``a @ W2 + b2``.
    """
    w1, wo = views
    h = layout.n_hidden
    np.matmul(x_aug, w1, out=a)
    if act == "tanh":
        np.tanh(a, out=a)
    else:
        _activate(act, a, out=a)
    if out_cols is not None:
        wo = wo[..., out_cols]
    out = np.matmul(a, wo[:, :h])
    if layout.shortcut:
        out += np.matmul(x_aug, wo[:, h:])
    else:
        out += wo[:, h:]
    return out


def mlp_backward(layout: Layout, act: str, views: tuple[np.ndarray, np.ndarray],
                 grad_views: tuple[np.ndarray, np.ndarray], x_aug: np.ndarray, a: np.ndarray,
                 g_out: np.ndarray, work: np.ndarray) -> None:
    """Batched backward pass: writes dLoss/dtheta into the gradient views given dLoss/dout.

    ``work`` is a scratch array shaped like the hidden activations (R, B, H).
    """
    _, wo = views
    g1, go = grad_views
    h = layout.n_hidden
    np.matmul(a.transpose(0, 2, 1), g_out, out=go[:, :h])
    if layout.shortcut:
        np.matmul(x_aug.transpose(0, 2, 1), g_out, out=go[:, h:])
    else:
        np.sum(g_out, axis=1, keepdims=True, out=go[:, h:])
    g_a = np.matmul(g_out, wo[:, :h, :].transpose(0, 2, 1))
    g_a *= _slope_into(act, a, work)
    np.matmul(x_aug.transpose(0, 2, 1), g_a, out=g1)


class ForwardKernel:
    """One forward-model step: minibatch prediction error and its gradient.

    The step's error is the mean squared error in scaled units, or -- given
    each run's output scales ``out_scale`` (R, O) -- the mean squared bearing
    error in rad².
    """

    def __init__(self, layout: Layout, act: str, x: np.ndarray, t: np.ndarray,
                 out_scale: np.ndarray | None = None) -> None:
        # x (R, N, I + 1) scaled inputs with a column of ones; t (R, N, O) scaled targets
        self.weights = None if out_scale is None else np.asarray(out_scale, x.dtype) ** 2
        self.layout, self.act = layout, act
        self.n = x.shape[1]
        self.k = x.shape[-1]
        self.data = np.concatenate([x, t], axis=-1).reshape(-1, self.k + t.shape[-1])
        self.dtype = x.dtype
        self.buf = _Buffers()
        self.views = _ViewCache(layout)
        self.grad_views = _ViewCache(layout)

    def __call__(self, theta: np.ndarray, grad: np.ndarray, runs: np.ndarray,
                 idx: np.ndarray) -> np.ndarray:
        lay = self.layout
        ra, b = idx.shape
        flat = (runs[:, None] * self.n + idx).ravel()
        d = self.buf.get("d", (ra, b, self.data.shape[-1]), self.dtype)
        np.take(self.data, flat, axis=0, out=d.reshape(ra * b, -1))
        x = self.buf.get("x", (ra, b, self.k), self.dtype)
        x[...] = d[..., : self.k]
        t = d[..., self.k :]
        a = self.buf.get("a", (ra, b, lay.n_hidden), self.dtype)
        work = self.buf.get("work", (ra, b, lay.n_hidden), self.dtype)
        views = self.views(theta)
        e = mlp_forward(lay, self.act, views, x, a)
        e -= t
        if self.weights is None:
            err = np.einsum("rbo,rbo->r", e, e)
        else:
            err = np.einsum("rbo,rbo,ro->r", e, e, self.weights[runs])
        err *= self.dtype.type(1.0 / (b * lay.n_out))
        e *= self.dtype.type(2.0 / (b * lay.n_out))
        mlp_backward(lay, self.act, views, self.grad_views(grad), x, a, e, work)
        return err


class InverseKernel:
    """One inverse-model step through the frozen forward model (distal teacher).

    ``mode`` "predicted": the distal error is the forward model's predicted
    performance error; "performance": the command is executed by ``world`` and
    the real outcome gives the error, back-propagated through the forward
    model's Jacobian.
    """

    def __init__(self, inv: Layout, fwd: Layout, act: str, target: int, x: np.ndarray,
                 e0: np.ndarray, fwd_theta: np.ndarray, mode: str,
                 world: Callable | None = None, target_scale: np.ndarray | None = None
                 ) -> None:
        # target_scale (R,): each run's output scale of the target; given, the step's error
        # is the target's squared bearing error in rad², else the command error (J e)^2
        self.weights = (None if target_scale is None
                        else np.asarray(target_scale, x.dtype) ** 2)
        # x (R, N, k + 1): scaled (y, u_m) and a column of ones; e0 (R, N): the part of the
        # scaled distal error that does not depend on the network; fwd_theta (R, P_f)
        self.inv, self.fwd, self.act, self.target = inv, fwd, act, target
        self.n = x.shape[1]
        self.k1 = x.shape[-1]
        self.data = np.concatenate([x, e0[..., None]], axis=-1).reshape(-1, self.k1 + 1)
        self.fwd_theta = fwd_theta
        self.mode, self.world = mode, world
        self.dtype = x.dtype
        self.buf = _Buffers()
        self.views = _ViewCache(inv)
        self.grad_views = _ViewCache(inv)
        self.fwd_views = _ViewCache(fwd)
        self._runs_key: tuple | None = None
        self._fwd_active: np.ndarray | None = None

    def _frozen(self, runs: np.ndarray) -> np.ndarray:
        key = tuple(runs.tolist())
        active = self._fwd_active
        if key != self._runs_key or active is None:
            active = self._fwd_active = np.ascontiguousarray(self.fwd_theta[runs])
            self._runs_key = key
        return active

    def __call__(self, theta: np.ndarray, grad: np.ndarray, runs: np.ndarray,
                 idx: np.ndarray) -> np.ndarray:
        inv, fwd, dt = self.inv, self.fwd, self.dtype
        ra, b = idx.shape
        k = inv.n_in
        flat = (runs[:, None] * self.n + idx).ravel()
        d = self.buf.get("d", (ra, b, self.k1 + 1), dt)
        np.take(self.data, flat, axis=0, out=d.reshape(ra * b, -1))
        xi = self.buf.get("xi", (ra, b, self.k1), dt)
        xi[...] = d[..., : self.k1]
        e0 = d[..., self.k1 :]
        ai = self.buf.get("ai", (ra, b, inv.n_hidden), dt)
        views = self.views(theta)
        u = mlp_forward(inv, self.act, views, xi, ai)  # (ra, b, 1): scaled gaze command
        # frozen forward model at (y, u_m, u)
        w1f, wof = fviews = self.fwd_views(self._frozen(runs))
        xf = self.buf.get("xf", (ra, b, fwd.n_in + 1), dt, ones_from=fwd.n_in)
        xf[..., :k] = xi[..., :k]
        xf[..., k : k + 1] = u
        t, h = self.target, fwd.n_hidden
        af = self.buf.get("af", (ra, b, h), dt)
        o_t = mlp_forward(fwd, self.act, fviews, xf, af, out_cols=slice(t, t + 1))
        # J = d o_t / d u (the forward model's Jacobian on the command input)
        slope = _slope_into(self.act, af, self.buf.get("sf", (ra, b, h), dt))
        slope *= w1f[:, None, k, :]
        jac = np.matmul(slope, wof[:, :h, t : t + 1])
        if fwd.shortcut:
            jac += wof[:, None, h + k, t : t + 1]
        if self.mode == "predicted":
            e = o_t
            e += e0
        else:
            if self.world is None:
                raise ValueError(f"the {self.mode!r} distal error needs a world (got None)")
            e = self.world(runs, flat, u).reshape(ra, b, 1).astype(dt)
        if self.weights is None:
            du = jac * e  # the command error, scaled units
            err = np.einsum("rbo,rbo->r", du, du)
        else:
            err = np.einsum("rbo,rbo->r", e, e) * self.weights[runs]
        err *= dt.type(1.0 / b)
        jac *= e
        jac *= dt.type(2.0 / b)
        mlp_backward(inv, self.act, views, self.grad_views(grad), xi, ai, jac,
                     self.buf.get("work", (ra, b, inv.n_hidden), dt))
        return err


# ------------------------------------------------------------------ optimisers
class Optimizer(Protocol):
    """What :func:`run_phase` needs of an optimiser (:class:`Adam`, :class:`SGD`)."""

    def update(self, theta: np.ndarray, grad: np.ndarray, step: int, lr: float) -> None:
        """Take one step on the stacked weights ``theta`` in place."""
        ...

    def keep(self, rows: np.ndarray) -> None:
        """Keep the state of these rows (runs) only."""
        ...


class PhaseOptions(TypedDict):
    """The :func:`run_phase` keywords common to both phases of a fit."""

    batch_size: int
    make_optimizer: Callable[[tuple[int, int], np.dtype], Optimizer]
    schedule: str
    record_every: int
    progress: bool


class Adam:
    """Adam, written as ``torch.optim.Adam`` computes it (per run, elementwise)."""

    def __init__(self, shape: tuple[int, int], dtype: npt.DTypeLike, betas: tuple[float, float],
                 eps: float) -> None:
        self.m = np.zeros(shape, dtype)
        self.v = np.zeros(shape, dtype)
        self.b1, self.b2, self.eps = betas[0], betas[1], eps
        self.dtype: np.dtype[Any] = np.dtype(dtype)
        self.tmp = np.empty(shape, dtype)

    def update(self, theta: np.ndarray, grad: np.ndarray, step: int, lr: float) -> None:
        ty = self.dtype.type
        b1, b2 = self.b1, self.b2
        tmp = self.tmp if self.tmp.shape == theta.shape else np.empty_like(theta)
        self.tmp = tmp
        np.multiply(grad, ty(1.0 - b1), out=tmp)
        self.m *= ty(b1)
        self.m += tmp
        grad *= grad
        grad *= ty(1.0 - b2)
        self.v *= ty(b2)
        self.v += grad
        bc1 = 1.0 - b1 ** (step + 1)
        bc2 = 1.0 - b2 ** (step + 1)
        np.sqrt(self.v, out=tmp)
        tmp *= ty(1.0 / math.sqrt(bc2))
        tmp += ty(self.eps)
        np.divide(self.m, tmp, out=tmp)
        tmp *= ty(lr / bc1)
        theta -= tmp

    def keep(self, rows: np.ndarray) -> None:
        self.m, self.v = self.m[rows], self.v[rows]


class SGD:
    """SGD with momentum, written as ``torch.optim.SGD`` computes it."""

    def __init__(self, shape: tuple[int, int], dtype: npt.DTypeLike, momentum: float) -> None:
        self.buf = np.zeros(shape, dtype)
        self.mu = momentum
        self.dtype: np.dtype[Any] = np.dtype(dtype)

    def update(self, theta: np.ndarray, grad: np.ndarray, step: int, lr: float) -> None:
        ty = self.dtype.type
        if self.mu:
            if step == 0:
                self.buf[...] = grad
            else:
                self.buf *= ty(self.mu)
                self.buf += grad
            grad = self.buf
        theta -= ty(lr) * grad

    def keep(self, rows: np.ndarray) -> None:
        self.buf = self.buf[rows]


def masked_step(kind: str, theta: np.ndarray, grad: np.ndarray, moments: tuple[np.ndarray, ...],
                steps: np.ndarray, lr: np.ndarray, learn: np.ndarray, *, momentum: float = 0.0,
                betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
                ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """One optimiser step of the runs that learn, each at its own step count (online loop).

    ``theta``, ``grad`` (R, P); ``moments`` the optimiser's state (SGD: the
    momentum buffer; Adam: first and second moments), (R, P) each; ``steps``
    (R,) the updates each run made before this one; ``lr`` (R,); ``learn``
    (R,) bool. Returns the new weights and moments (new arrays); runs that do
    not learn keep theirs exactly. The arithmetic of a run is that of
    :class:`SGD` / :class:`Adam` (``torch.optim``), elementwise per run.
    """
    keep = learn[:, None]
    if kind == "sgd":
        (buf,) = moments
        if momentum:
            buf = np.where(keep, np.where((steps == 0)[:, None], grad, buf * momentum + grad), buf)
            grad = buf
        return np.where(keep, theta - lr[:, None] * grad, theta), (buf,)
    m, v = moments
    b1, b2 = betas
    m = np.where(keep, m * b1 + grad * (1.0 - b1), m)
    v = np.where(keep, v * b2 + grad * grad * (1.0 - b2), v)
    bc1 = 1.0 - b1 ** (steps + 1.0)
    bc2 = 1.0 - b2 ** (steps + 1.0)
    denom = np.sqrt(v) / np.sqrt(bc2)[:, None] + eps
    return np.where(keep, theta - (lr / bc1)[:, None] * (m / denom), theta), (m, v)


# ------------------------------------------------------------------ the loop
@dataclass
class PhaseOutcome:
    """What one training phase returns (internal)."""

    theta: np.ndarray
    steps: np.ndarray
    converged: np.ndarray
    final_error: np.ndarray
    curve: np.ndarray
    wall_time: float


def learning_rate(base: float, schedule: str, step: int, max_steps: int) -> float:
    """The learning rate of a step: constant, or cosine-annealed to 0 over the budget."""
    if schedule == "constant":
        return base
    return base * 0.5 * (1.0 + math.cos(math.pi * step / max_steps))


def run_phase(
    kernel: Callable,
    theta0: np.ndarray,
    n_valid: np.ndarray,
    generators: list[np.random.Generator],
    *,
    batch_size: int,
    max_steps: int,
    threshold: float,
    patience: int,
    make_optimizer: Callable[[tuple[int, int], np.dtype], Optimizer],
    lr: float,
    schedule: str,
    record_every: int,
    progress: bool,
    label: str,
) -> PhaseOutcome:
    """Train the stacked runs until each meets the stop rule or the step budget."""
    t_start = time.perf_counter()
    n_runs, _ = theta0.shape
    dtype = theta0.dtype
    theta_all = theta0.copy()
    active = np.arange(n_runs)
    theta = theta_all.copy()
    grad = np.zeros_like(theta)
    opt = make_optimizer(theta.shape, dtype)
    count = np.zeros(n_runs, dtype=np.int64)
    ring = np.zeros((n_runs, patience), dtype=np.float64)
    n_blocks = -(-max_steps // record_every)
    curve_sum = np.zeros((n_runs, n_blocks))
    curve_n = np.zeros((n_runs, n_blocks))
    block_sum = np.zeros(n_runs)
    steps = np.full(n_runs, max_steps, dtype=np.int64)
    converged = np.zeros(n_runs, dtype=bool)
    final_error = np.full(n_runs, np.nan)
    chunk = np.zeros((n_runs, _CHUNK, batch_size), dtype=np.int64)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, desc=label, unit="step", leave=False)
    lrs = [learning_rate(lr, schedule, s, max_steps) for s in range(max_steps)]
    try:
        for step in range(max_steps):
            j = step % _CHUNK
            if j == 0:
                for i, r in enumerate(active):
                    chunk[i] = generators[r].integers(0, n_valid[r], size=(_CHUNK, batch_size))
            err = kernel(theta, grad, active, chunk[:, j]).astype(np.float64)
            opt.update(theta, grad, step, lrs[step])
            count += 1
            count *= err < threshold
            ring[:, step % patience] = err
            block_sum += err
            last = step + 1 == max_steps
            last_of_block = last or (step + 1) % record_every == 0
            done_any = bool(count.max() >= patience)
            if not (last_of_block or done_any):
                continue
            if not np.isfinite(err).all():
                bad = active[~np.isfinite(err)].tolist()
                raise FloatingPointError(
                    f"{label}: the error of run(s) {bad} became {err[~np.isfinite(err)][0]} "
                    f"at step {step + 1}; lower the learning rate"
                )
            blk = step // record_every
            n_in = (step % record_every) + 1
            curve_sum[active, blk] = block_sum
            curve_n[active, blk] = n_in
            if last_of_block:
                block_sum[:] = 0.0
                if bar is not None:
                    bar.update(n_in)
                    bar.set_postfix(active=len(active))
            done = count >= patience
            finish = done | last
            if finish.any():
                rows = np.flatnonzero(finish)
                ids = active[rows]
                theta_all[ids] = theta[rows]
                steps[ids] = step + 1
                converged[ids] = done[rows]
                filled = min(step + 1, patience)
                final_error[ids] = ring[rows, :filled].mean(axis=1)
                keep = np.flatnonzero(~finish)
                if keep.size == 0:
                    break
                active, theta, grad = active[keep], theta[keep], grad[keep]
                opt.keep(keep)
                count, ring, block_sum = count[keep], ring[keep], block_sum[keep]
                chunk = chunk[keep]
    finally:
        if bar is not None:
            bar.close()
    with np.errstate(invalid="ignore", divide="ignore"):
        curve = np.where(curve_n > 0, curve_sum / np.maximum(curve_n, 1), np.nan)
    return PhaseOutcome(theta_all, steps, converged, final_error, curve,
                        time.perf_counter() - t_start)
