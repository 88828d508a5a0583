"""Hand-fused gradients and optimiser steps against PyTorch autograd and finite differences.

The batched trainer (:mod:`mentaltrack.learners._fused`) computes the
gradients of both networks by hand. Oracles:

- PyTorch autograd of the ``nn.Module`` networks (``ForwardModel.core``,
  ``InverseModel.core``) with the same weights, in float64;
- central finite differences of the loss the kernel reports;
- ``torch.optim.Adam`` / ``torch.optim.SGD`` trajectories for the fused
  optimiser steps.

The distal-teacher gradient of the inverse model (through the frozen forward
model) equals finite differences: the issue's first "must show".
"""

from __future__ import annotations

import numpy as np
import pytest

from mentaltrack.dynamics import stage
from mentaltrack.learners import LearnedPair, NetworkSpec, Scaling, _fused

torch = pytest.importorskip("torch")

SPECS = [
    NetworkSpec(),
    NetworkSpec(shortcut=False),
    NetworkSpec(activation="logistic", hidden=7, inverse_hidden=5),
    NetworkSpec(residual=False, shortcut=True, hidden=4, inverse_hidden=3),
]
SPEC_IDS = ["default", "no-shortcut", "logistic", "small"]


def _weights(rng, spec, R):
    f = np.stack([spec.forward_layout.init(rng) for _ in range(R)])
    i = np.stack([spec.inverse_layout.init(rng) for _ in range(R)])
    # make the shortcut non-zero so that its gradient path is exercised
    f += 0.1 * rng.standard_normal(f.shape)
    i += 0.1 * rng.standard_normal(i.shape)
    return f, i


def _identity_scaling(m=3):
    return Scaling(np.zeros(m + 3), np.ones(m + 3), np.zeros(m), np.ones(m))


def _fwd_data(rng, R, N, m=3):
    x = rng.standard_normal((R, N, m + 3))
    x_aug = np.concatenate([x, np.ones((R, N, 1))], axis=-1)
    t = rng.standard_normal((R, N, m))
    return x_aug, t


def _fwd_loss_torch(spec, theta, x, t):
    """Mean squared error of ForwardModel.core and its flat gradient, via autograd."""
    pair = LearnedPair(spec, theta, np.zeros(spec.inverse_layout.size), _identity_scaling(),
                       stage(3))
    mod = pair.forward_module()
    xt = torch.tensor(x[:, :-1])
    loss = ((mod.core(xt) - torch.tensor(t)) ** 2).mean()
    loss.backward()
    return float(loss.detach()), mod.flat_weights(grads=True)


@pytest.mark.parametrize("spec", SPECS, ids=SPEC_IDS)
def test_forward_kernel_matches_autograd(spec):
    rng = np.random.default_rng(1)
    R, N, B = 3, 40, 8
    theta, _ = _weights(rng, spec, R)
    x, t = _fwd_data(rng, R, N)
    idx = rng.integers(0, N, size=(R, B))
    kernel = _fused.ForwardKernel(spec.forward_layout, spec.activation, x, t)
    grad = np.zeros_like(theta)
    err = kernel(theta, grad, np.arange(R), idx)
    for r in range(R):
        loss, g = _fwd_loss_torch(spec, theta[r], x[r, idx[r]], t[r, idx[r]])
        np.testing.assert_allclose(err[r], loss, rtol=1e-12)
        np.testing.assert_allclose(grad[r], g, rtol=1e-10, atol=1e-13)


def test_forward_kernel_matches_finite_differences():
    spec = NetworkSpec(hidden=6)
    rng = np.random.default_rng(2)
    R, N, B = 2, 30, 5
    theta, _ = _weights(rng, spec, R)
    x, t = _fwd_data(rng, R, N)
    idx = rng.integers(0, N, size=(R, B))
    kernel = _fused.ForwardKernel(spec.forward_layout, spec.activation, x, t)
    grad = np.zeros_like(theta)
    kernel(theta, grad, np.arange(R), idx)
    h = 1e-6
    for k in rng.choice(theta.shape[1], size=25, replace=False):
        tp, tm = theta.copy(), theta.copy()
        tp[:, k] += h
        tm[:, k] -= h
        g = np.zeros_like(theta)
        fd = (kernel(tp, g, np.arange(R), idx) - kernel(tm, g, np.arange(R), idx)) / (2 * h)
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-6, atol=1e-9)


def _inverse_setup(spec, rng, R=3, N=50, B=7):
    theta_f, theta_i = _weights(rng, spec, R)
    k = spec.n_cups + 2
    xi = np.concatenate([rng.standard_normal((R, N, k)), np.ones((R, N, 1))], axis=-1)
    e0 = 0.3 * rng.standard_normal((R, N))
    idx = rng.integers(0, N, size=(R, B))
    return theta_f, theta_i, xi, e0, idx


def _distal_loss_torch(spec, theta_f, theta_i, xi, e0, target):
    """Predicted-performance loss through the frozen forward model, via autograd."""
    sc = _identity_scaling(spec.n_cups)
    pair = LearnedPair(spec, theta_f, theta_i, sc, stage(3), target)
    fwd, inv = pair.forward_module(), pair.inverse_module()
    for p in fwd.parameters():
        p.requires_grad_(False)
    x = torch.tensor(xi[:, :-1])
    u = inv.core(x)
    o = fwd.core(torch.cat([x, u], dim=-1))[:, target]
    e = torch.tensor(e0) + o
    loss = (e**2).mean()
    loss.backward()
    return float(loss.detach()), inv.flat_weights(grads=True), e.detach().numpy()


@pytest.mark.parametrize("spec", SPECS, ids=SPEC_IDS)
@pytest.mark.parametrize("target", [0, 2])
def test_inverse_kernel_matches_autograd_through_the_frozen_forward_model(spec, target):
    rng = np.random.default_rng(3 + target)
    theta_f, theta_i, xi, e0, idx = _inverse_setup(spec, rng)
    R = theta_f.shape[0]
    kernel = _fused.InverseKernel(spec.inverse_layout, spec.forward_layout, spec.activation,
                                  target, xi, e0, theta_f, "predicted")
    grad = np.zeros_like(theta_i)
    err = kernel(theta_i, grad, np.arange(R), idx)
    for r in range(R):
        _, g, e = _distal_loss_torch(spec, theta_f[r], theta_i[r], xi[r, idx[r]],
                                     e0[r, idx[r]], target)
        np.testing.assert_allclose(grad[r], g, rtol=1e-10, atol=1e-13)
        # the reported error is the paper's command error (J e)^2, J from autograd
        pair = LearnedPair(spec, theta_f[r], theta_i[r], _identity_scaling(), stage(3), target)
        fwd = pair.forward_module()
        x = torch.tensor(xi[r, idx[r], :-1])
        u = pair.inverse_module().core(x).detach().requires_grad_(True)
        fwd.core(torch.cat([x, u], dim=-1))[:, target].sum().backward()
        jac = u.grad.numpy()[:, 0]
        np.testing.assert_allclose(err[r], np.mean((jac * e) ** 2), rtol=1e-10)


def test_distal_teacher_gradient_equals_finite_differences_through_the_frozen_forward_model():
    """The issue's acceptance test: d(distal loss)/d(inverse weights) by hand == FD."""
    spec = NetworkSpec()
    rng = np.random.default_rng(4)
    theta_f, theta_i, xi, e0, idx = _inverse_setup(spec, rng, R=2, N=40, B=6)
    R = theta_f.shape[0]
    frozen = theta_f.copy()
    kernel = _fused.InverseKernel(spec.inverse_layout, spec.forward_layout, spec.activation,
                                  0, xi, e0, theta_f, "predicted")
    grad = np.zeros_like(theta_i)
    kernel(theta_i, grad, np.arange(R), idx)

    def loss(ti):
        # the distal loss mean(e^2), e = e0 + F_t(x, I(x)), evaluated with NumPy layouts
        out = np.empty(R)
        for r in range(R):
            x = xi[r, idx[r], :-1]
            u = spec.inverse_layout.evaluate(ti[r], x, spec.activation)
            o = spec.forward_layout.evaluate(frozen[r], np.concatenate([x, u], -1),
                                             spec.activation)[:, 0]
            out[r] = np.mean((e0[r, idx[r]] + o) ** 2)
        return out

    h = 1e-6
    for k in range(theta_i.shape[1]):
        tp, tm = theta_i.copy(), theta_i.copy()
        tp[:, k] += h
        tm[:, k] -= h
        fd = (loss(tp) - loss(tm)) / (2 * h)
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-5, atol=1e-9)
    assert np.array_equal(theta_f, frozen), "the forward model must stay frozen"


def test_performance_error_gradient_uses_the_world_error_and_the_model_jacobian():
    spec = NetworkSpec(hidden=5, inverse_hidden=4)
    rng = np.random.default_rng(5)
    theta_f, theta_i, xi, e0, idx = _inverse_setup(spec, rng, R=2, N=30, B=5)
    R, B = 2, idx.shape[1]
    world_e = rng.standard_normal((R, 30))

    def world(runs, flat, u):
        # a stand-in world whose error depends on the command (as the robot's does)
        return np.take(world_e.reshape(-1), flat) + 0.5 * u.reshape(-1)

    kernel = _fused.InverseKernel(spec.inverse_layout, spec.forward_layout, spec.activation,
                                  1, xi, e0, theta_f, "performance", world)
    grad = np.zeros_like(theta_i)
    kernel(theta_i, grad, np.arange(R), idx)
    for r in range(R):
        pair = LearnedPair(spec, theta_f[r], theta_i[r], _identity_scaling(), stage(3), 1)
        fwd, inv = pair.forward_module(), pair.inverse_module()
        for p in fwd.parameters():
            p.requires_grad_(False)
        x = torch.tensor(xi[r, idx[r], :-1])
        u = inv.core(x)
        e = torch.tensor(world_e[r, idx[r]]) + 0.5 * u[:, 0].detach()
        o = fwd.core(torch.cat([x, u], dim=-1))[:, 1]
        surrogate = (2.0 / B) * (e * o).sum()  # its gradient is 2 e J du/dtheta / B
        surrogate.backward()
        np.testing.assert_allclose(grad[r], inv.flat_weights(grads=True), rtol=1e-10,
                                   atol=1e-13)


def _optimizer_trajectory(kind, steps=6):
    spec = NetworkSpec(hidden=4)
    lay = spec.forward_layout
    rng = np.random.default_rng(6)
    R, N, B = 2, 20, 4
    theta, _ = _weights(rng, spec, R)
    x, t = _fwd_data(rng, R, N)
    idx = rng.integers(0, N, size=(steps, R, B))
    lrs = [0.05 * (1 + np.cos(np.pi * s / steps)) / 2 for s in range(steps)]
    kernel = _fused.ForwardKernel(lay, spec.activation, x, t)
    opt = (_fused.Adam(theta.shape, np.dtype(np.float64), (0.9, 0.99), 1e-8) if kind == "adam"
           else _fused.SGD(theta.shape, np.dtype(np.float64), 0.8))
    th = theta.copy()
    grad = np.zeros_like(th)
    for s in range(steps):
        kernel(th, grad, np.arange(R), idx[s])
        opt.update(th, grad, s, lrs[s])
    for r in range(R):
        pair = LearnedPair(spec, theta[r], np.zeros(spec.inverse_layout.size),
                           _identity_scaling(), stage(3))
        mod = pair.forward_module()
        params = list(mod.net.parameters())
        topt = (torch.optim.Adam(params, lr=lrs[0], betas=(0.9, 0.99), eps=1e-8)
                if kind == "adam" else torch.optim.SGD(params, lr=lrs[0], momentum=0.8))
        for s in range(steps):
            for g in topt.param_groups:
                g["lr"] = lrs[s]
            topt.zero_grad()
            xs = torch.tensor(x[r, idx[s, r], :-1])
            ((mod.core(xs) - torch.tensor(t[r, idx[s, r]])) ** 2).mean().backward()
            topt.step()
        np.testing.assert_allclose(th[r], mod.flat_weights(), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["adam", "sgd"])
def test_fused_optimizers_follow_torch_optim(kind):
    _optimizer_trajectory(kind)


def test_float32_kernel_agrees_with_float64():
    spec = NetworkSpec()
    rng = np.random.default_rng(7)
    R, N, B = 2, 30, 8
    theta, _ = _weights(rng, spec, R)
    x, t = _fwd_data(rng, R, N)
    idx = rng.integers(0, N, size=(R, B))
    g64, g32 = np.zeros_like(theta), np.zeros(theta.shape, np.float32)
    e64 = _fused.ForwardKernel(spec.forward_layout, "tanh", x, t)(theta, g64, np.arange(R), idx)
    k32 = _fused.ForwardKernel(spec.forward_layout, "tanh", x.astype(np.float32),
                               t.astype(np.float32))
    e32 = k32(theta.astype(np.float32), g32, np.arange(R), idx)
    assert g32.dtype == np.float32 and e32.dtype == np.float32
    np.testing.assert_allclose(e32, e64, rtol=1e-5)
    np.testing.assert_allclose(g32, g64, rtol=1e-3, atol=1e-5)
