"""Oracle tests of ``RobotModel.casadi_functions``: names, the optional saturation, C code.

The CasADi functions are checked against the NumPy model (``f`` with its
saturations; a copy of the robot whose limits are out of reach for
``saturate=False``), their Jacobians against the analytic ``Fx``/``Fu``, and the C
code generated for two models in one file against both, after compiling it with
the system's C compiler (the test is skipped when there is none).
"""

from __future__ import annotations

import math
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from mentaltrack.dynamics import PAN, PAN_RATE, TILT, TURRET_RATE, RobotModel
from mentaltrack.tasks import ThreeCupsScene

SCENE = ThreeCupsScene()
MODEL = SCENE.robot_model()
PARAMS = MODEL.params
#: The same robot with every limit out of reach: what ``saturate=False`` must equal.
UNLIMITED = RobotModel(
    PARAMS.replace(v_max=1e9, omega_max=1e9, turret_rate_max=1e9, pan_rate_max=1e9,
                   tilt_rate_max=1e9, turret_limits=(-math.inf, math.inf),
                   pan_limits=(-math.inf, math.inf), tilt_limits=(-math.inf, math.inf)),
    SCENE.cups, MODEL.landmark_height,
)


def _samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States and inputs, half of the inputs beyond their limits, joints near their stops."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, size=(n, 6))
    x[:, PAN] = rng.uniform(-1.8, 1.8, n)
    u = rng.uniform(-2.0, 2.0, size=(n, 5)) * PARAMS.rate_limits
    return x, u


def test_functions_are_named_after_the_model() -> None:
    f, g = MODEL.casadi_functions(name="nomad")
    assert (f.name(), g.name()) == ("nomad_f", "nomad_g")
    assert (f.name_in(), f.name_out(), g.name_in(), g.name_out()) == (
        ["x", "u"], ["x_next"], ["x"], ["y"])
    f0, g0 = MODEL.casadi_functions()
    assert (f0.name(), g0.name()) == ("robot_f", "robot_g")


@pytest.mark.parametrize("symbolic", ["SX", "MX"])
def test_saturated_and_unsaturated_functions_against_the_numpy_model(symbolic: str) -> None:
    x, u = _samples(64, 0)
    f_sat, _ = MODEL.casadi_functions(symbolic, saturate=True)
    f_free, g_free = MODEL.casadi_functions(symbolic, saturate=False)
    sat = np.array(f_sat.map(64)(x.T, u.T)).T
    free = np.array(f_free.map(64)(x.T, u.T)).T
    np.testing.assert_allclose(sat, MODEL.f(x, u), atol=1e-12, rtol=0)
    np.testing.assert_allclose(free, UNLIMITED.f(x, u), atol=1e-12, rtol=0)
    # the saturations do act on these samples, and only the saturated function has them
    assert np.abs(free - sat).max() > 0.1
    assert np.abs(free[:, PAN] - (x[:, PAN] + PARAMS.dt * u[:, PAN_RATE])).max() < 1e-12
    np.testing.assert_allclose(np.array(g_free.map(64)(x.T)).T, MODEL.g(x), atol=1e-12)


def test_unsaturated_jacobians_are_the_analytic_ones_inside_the_limits() -> None:
    f, _ = MODEL.casadi_functions(saturate=False)
    xs, us = ca.SX.sym("x", 6), ca.SX.sym("u", 5)
    x_next = f(xs, us)
    jac = ca.Function("jacobians", [xs, us], [ca.jacobian(x_next, xs), ca.jacobian(x_next, us)])
    x, u = _samples(16, 1)
    u = np.clip(u, -0.9 * PARAMS.rate_limits, 0.9 * PARAMS.rate_limits)
    x[:, PAN] = np.clip(x[:, PAN], -1.4, 1.4)  # inside the stops, and a step away from them
    x[:, TILT] = np.clip(x[:, TILT], -0.3, 0.3)
    for xi, ui in zip(x, u, strict=True):
        Fx, Fu = (np.array(m) for m in jac(xi, ui))
        np.testing.assert_allclose(Fx, MODEL.Fx(xi, ui), atol=1e-12)
        np.testing.assert_allclose(Fu, MODEL.Fu(xi, ui), atol=1e-12)
    # beyond a rate limit, the saturated model's input has no effect; the unsaturated one's has
    ui = np.array([0.1, 0.2, 0.0, 3.0 * PARAMS.pan_rate_max, 0.0])
    Fu_free = np.array(jac(np.zeros(6), ui)[1])
    assert Fu_free[PAN, PAN_RATE] == PARAMS.dt and MODEL.Fu(np.zeros(6), ui)[PAN, PAN_RATE] == 0.0
    assert Fu_free[PAN, TURRET_RATE] == 0.0


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler (gcc) on this machine")
def test_two_models_generated_into_one_c_file_compile_and_agree(tmp_path) -> None:  # noqa: ANN001
    slow = RobotModel(PARAMS.replace(dt=0.25, pan_rate_max=0.5), SCENE.cups, 0.2)
    gen = ca.CodeGenerator("robots.c")
    models = {"nomad": MODEL, "slow": slow}
    for name, model in models.items():
        for fun in model.casadi_functions(name=name, saturate=True):
            gen.add(fun)
    gen.generate(str(tmp_path) + "/")
    source = (tmp_path / "robots.c").read_text()
    for name in models:
        assert f"int {name}_f(" in source and f"int {name}_g(" in source
    lib = tmp_path / "robots.so"
    subprocess.run(["gcc", "-fPIC", "-shared", "-O1", str(tmp_path / "robots.c"), "-o", str(lib)],
                   check=True, capture_output=True)
    x, u = _samples(8, 2)
    for name, model in models.items():
        f_c, g_c = (ca.external(f"{name}_{k}", str(lib)) for k in ("f", "g"))
        for xi, ui in zip(x, u, strict=True):
            np.testing.assert_allclose(np.array(f_c(xi, ui)).ravel(), model.f(xi, ui), atol=1e-12)
            np.testing.assert_allclose(np.array(g_c(xi)).ravel(), model.g(xi), atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, exc, words",
    [({"name": "2robots"}, ValueError, "name must be a C identifier"),
     ({"name": "robot-1"}, ValueError, "name"),
     ({"name": "_robot"}, ValueError, "name"),
     ({"name": "my__robot"}, ValueError, "name"),
     ({"name": 3}, ValueError, "name"),
     ({"saturate": "yes"}, TypeError, "saturate must be a bool")],
)
def test_bad_arguments_raise_naming_the_parameter(kwargs: dict, exc: type, words: str) -> None:
    with pytest.raises(exc, match=words):
        MODEL.casadi_functions(**kwargs)
