"""Adversarial inputs to every public entry point: a clear error, naming the parameter, or nothing.

The table below lists, for each public class, function and method of every
subpackage's ``__all__``, a valid call and the *kind* of each parameter. Each
kind expands into bad values with the exception they must raise: a string, a
bool, ``None`` or a list where a number goes is a ``TypeError``; NaN, an
infinity, a negative or zero value outside the allowed range is a
``ValueError``; an array of the wrong trailing shape, with a NaN, of strings
or of bools, or ragged, likewise. Every case must raise exactly the listed
exception (``ValueError``, ``TypeError`` or ``FileNotFoundError``), and its
message must name the parameter. Each entry's valid call is run too, so that
a case cannot pass by failing for another reason. Hypothesis draws the shapes
and values where they vary (batch shapes that do not broadcast, the place of
a NaN). The count of cases is printed at the end of the run (``conftest.py``).

Cases whose fix belongs to another issue are ``xfail(strict=True)`` with the
owner in the reason, so that they turn into failures (to be un-marked) when
that fix lands.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

NAN, INF = float("nan"), float("inf")

HARNESS = "owned by the harness issue (tasks/protocol.py, scene.py, figures.py)"
EKF = "owned by the EKF issue (trackers/ekf.py)"
LEARNERS = "owned by the learners' issue (learners/)"
TRACKERS = "owned by the trackers' code (trackers/), not this issue"
CONTROLLERS = "owned by the controllers' code (controllers/), not this issue"


# ---------------------------------------------------------------- fixtures
@functools.cache
def fx() -> Any:
    """Valid objects to call the entry points with (built once)."""
    from types import SimpleNamespace

    from mentaltrack.dynamics import RobotParams, stage
    from mentaltrack.learners import LearnedPair, NetworkSpec, Scaling
    from mentaltrack.sensors import Camera, Odometry, label_initial
    from mentaltrack.tasks import ThreeCupsScene

    scene = ThreeCupsScene()
    model = scene.robot_model(RobotParams())
    x = scene.start_state()
    camera = Camera(model, scene.cup_radius)
    det = camera.observe(x, np.random.default_rng(0))
    obs = label_initial(det, model.bearing(x))
    spec = NetworkSpec()
    rng = np.random.default_rng(1)
    sc = Scaling(np.zeros(6), np.ones(6), np.zeros(3), np.ones(3),
                 np.array([0, 0, 0, 1, 1, 0], dtype=bool))
    pair = LearnedPair(spec, 0.1 * rng.standard_normal(spec.forward_layout.size),
                       0.1 * rng.standard_normal(spec.inverse_layout.size), sc, stage(3), 0, 0.0)
    return SimpleNamespace(scene=scene, model=model, x=x, u=np.zeros(5), camera=camera, det=det,
                           obs=obs, spec=spec, scaling=sc, pair=pair, odometry=Odometry(),
                           params=RobotParams(), stage3=stage(3), stage1=stage(1))


def _gen() -> np.random.Generator:
    return np.random.default_rng(0)


# ------------------------------------------------------------------ kinds
# (label, bad value, exception); ``None`` is left out for optional parameters.
_NUM_TYPE = [("str", "1.0", TypeError), ("bool", True, TypeError), ("list", [1.0], TypeError),
             ("none", None, TypeError)]
KINDS: dict[str, list] = {
    "positive": _NUM_TYPE + [("nan", NAN, ValueError), ("inf", INF, ValueError),
                             ("negative", -1.0, ValueError), ("zero", 0.0, ValueError)],
    "nonnegative": _NUM_TYPE + [("nan", NAN, ValueError), ("inf", INF, ValueError),
                                ("negative", -1.0, ValueError)],
    "finite": _NUM_TYPE + [("nan", NAN, ValueError), ("inf", INF, ValueError)],
    "unit": _NUM_TYPE + [("nan", NAN, ValueError), ("negative", -0.1, ValueError),
                         ("above", 1.5, ValueError)],
    "angle_open": _NUM_TYPE + [("nan", NAN, ValueError), ("zero", 0.0, ValueError),
                               ("too wide", 7.0, ValueError)],
    "int1": [("float", 1.5, TypeError), ("bool", True, TypeError), ("str", "2", TypeError),
             ("none", None, TypeError), ("zero", 0, ValueError)],
    "int0": [("float", 1.5, TypeError), ("bool", True, TypeError), ("str", "2", TypeError),
             ("none", None, TypeError), ("negative", -1, ValueError)],
    "cup": [("float", 0.5, TypeError), ("bool", True, TypeError), ("str", "0", TypeError),
            ("negative", -1, ValueError), ("too big", 3, ValueError)],
    "bool": [("str", "yes", TypeError), ("int", 1, TypeError), ("none", None, TypeError)],
    "rng": [("int", 42, TypeError), ("none", None, TypeError),
            ("legacy", np.random.RandomState(0), TypeError)],
    "limits": [("str", "ab", TypeError), ("bools", (True, False), TypeError),
               ("strs", ("0", "1"), TypeError), ("nan", (NAN, 1.0), ValueError),
               ("reversed", (1.0, -1.0), ValueError), ("none", None, TypeError),
               ("three", (1.0, 2.0, 3.0), TypeError)],
    "path": [("int", 3, TypeError), ("none", None, TypeError)],
    "object": [("object", object(), TypeError), ("none", None, TypeError)],
    "str_choice": [("unknown", "nope", ValueError), ("int", 3, (TypeError, ValueError))],
}


def _array_kinds(valid: np.ndarray, *, shape_fixed: bool = True, nan_ok: bool = False,
                 optional: bool = False) -> list:
    """Bad variants of a valid float array."""
    a = np.asarray(valid, dtype=float)
    bad = [("strings", a.astype(str), TypeError), ("bools", a != 0, TypeError),
           ("ragged", [[1.0, 2.0], [3.0]], TypeError),
           ("objects", np.array([object()] * max(a.size, 1), dtype=object), TypeError),
           ("complex", a + 1j, TypeError)]
    if not optional:
        bad.append(("none", None, TypeError))
    if a.size:
        with_inf = a.copy()
        with_inf.flat[-1] = INF
        bad.append(("inf", with_inf, ValueError))
        if not nan_ok:
            with_nan = a.copy()
            with_nan.flat[0] = NAN
            bad.append(("nan", with_nan, ValueError))
    if shape_fixed and a.ndim:
        bad.append(("short", a[..., :-1], ValueError))
        bad.append(("scalar", 0.5, ValueError))
    return bad


@dataclass(frozen=True)
class Entry:
    """One public entry point: how to call it, its valid arguments, its parameters' kinds."""

    name: str
    call: Callable[[dict], Any]
    valid: Callable[[], dict]
    kinds: dict  # parameter -> kind name, or a callable(valid value) -> list of bad variants
    optional: tuple = ()
    owners: dict = field(default_factory=dict)  # (parameter, label) or parameter -> reason
    message: dict = field(default_factory=dict)  # parameter -> the name its message uses


def _arr(**kw: Any) -> Callable[[Any], list]:
    return lambda v: _array_kinds(v, **kw)


def _dc(cls_path: str) -> Callable[[dict], Any]:
    """Construct a class (given by dotted path) from keyword arguments."""
    mod, _, name = cls_path.rpartition(".")

    def make(kw: dict) -> Any:
        import importlib

        return getattr(importlib.import_module(mod), name)(**kw)

    return make


ENTRIES: list[Entry] = []


@functools.cache
def _tiny_experience() -> Any:
    from mentaltrack.learners import ExperienceConfig, generate_experience

    return generate_experience(fx().model, 3, [0], ExperienceConfig(n_episodes=1, n_steps=60))


def _teacher_fit(kw: dict) -> Any:
    """``DistalTeacher(**kw).fit(...)``: scikit-learn's convention checks hyperparameters at fit."""
    from mentaltrack.learners import DistalTeacher

    return DistalTeacher(**kw).fit(_tiny_experience())


def entry(*args: Any, **kwargs: Any) -> None:
    ENTRIES.append(Entry(*args, **kwargs))


# ---------------------------------------------------------------- dynamics
entry("RobotParams", _dc("mentaltrack.dynamics.RobotParams"), lambda: {},
      {**{k: "positive" for k in ("dt", "v_max", "omega_max", "turret_rate_max",
                                  "pan_rate_max", "tilt_rate_max")},
       **{k: "limits" for k in ("turret_limits", "pan_limits", "tilt_limits")},
       "camera_height": "finite"},
      optional=("dt", "v_max", "omega_max", "turret_rate_max", "pan_rate_max", "tilt_rate_max",
                "turret_limits", "pan_limits", "tilt_limits", "camera_height"))
entry("RobotParams.replace", lambda k: fx().params.replace(**k), lambda: {"dt": 0.05},
      {"dt": "positive"})
entry("RobotModel", _dc("mentaltrack.dynamics.RobotModel"),
      lambda: {"landmarks": np.zeros((2, 2))},
      {"params": "object", "landmarks": _arr(), "landmark_height": "finite"},
      optional=("params", "landmark_height"))
for _m in ("f", "continuous", "Fx", "Fu"):
    entry(f"RobotModel.{_m}", lambda k, _m=_m: getattr(fx().model, _m)(k["x"], k["u"]),
          lambda: {"x": fx().x, "u": np.array([0.1, 0.2, 0.0, 0.1, 0.0])},
          {"x": _arr(), "u": _arr()})
for _m in ("g", "bearing", "range", "elevation", "gaze_direction", "Hx"):
    entry(f"RobotModel.{_m}", lambda k, _m=_m: getattr(fx().model, _m)(k["x"]),
          lambda: {"x": fx().x}, {"x": _arr()})
entry("RobotModel.simulate", lambda k: fx().model.simulate(k["x0"], k["inputs"]),
      lambda: {"x0": fx().x, "inputs": np.zeros((4, 5))}, {"x0": _arr(), "inputs": _arr()})
entry("RobotModel.casadi_functions", lambda k: fx().model.casadi_functions(**k),
      lambda: {"symbolic": "SX"}, {"symbolic": "str_choice"})
entry("Abilities", _dc("mentaltrack.dynamics.Abilities"),
      lambda: {"body_rotation": True, "self_locomotion": False, "body_share": 0.5},
      {"body_rotation": "bool", "self_locomotion": "bool", "body_share": "unit"},
      optional=("body_share",))
entry("Abilities.joint_rates", lambda k: fx().stage3.joint_rates(**k),
      lambda: {"gaze_rate": np.array([0.1, -0.2])}, {"gaze_rate": _arr(shape_fixed=False)})
entry("Abilities.efference_copy", lambda k: fx().stage3.efference_copy(**k),
      lambda: {"locomotion": np.array([0.3, 0.1])}, {"locomotion": _arr()})
entry("stage", lambda k: __import__("mentaltrack.dynamics", fromlist=["stage"]).stage(**k),
      lambda: {"number": 2, "body_share": 0.5},
      {"number": "int1", "body_share": "unit"}, optional=("body_share",))
entry("base_displacement",
      lambda k: __import__("mentaltrack.dynamics", fromlist=["x"]).base_displacement(**k),
      lambda: {"v": np.array([0.3]), "omega": np.array([0.1]), "dt": 0.1},
      {"v": _arr(shape_fixed=False), "omega": _arr(shape_fixed=False), "dt": "positive"})
for _f in ("point_in_next_frame", "point_jacobians"):
    entry(_f, lambda k, _f=_f: getattr(__import__("mentaltrack.dynamics", fromlist=["x"]),
                                       _f)(**k),
          lambda: {"q": np.array([[1.0, 0.5]]), "u_m": np.array([0.3, 0.1]), "dt": 0.1},
          {"q": _arr(), "u_m": _arr(), "dt": "positive"})
entry("wrap_angle", lambda k: __import__("mentaltrack.dynamics", fromlist=["x"]).wrap_angle(**k),
      lambda: {"a": [0.5, 4.0]},
      {"a": lambda v: [("str", "0.5", TypeError), ("none", None, TypeError),
                       ("strings", ["a", "b"], TypeError), ("bools", [True, False], TypeError)]})

# ----------------------------------------------------------------- sensors
entry("Camera", _dc("mentaltrack.sensors.Camera"), lambda: {"model": fx().model},
      {"model": "object", "cup_radius": "nonnegative", "field_of_view": "angle_open",
       "vertical_field_of_view": "angle_open", "bearing_noise": "nonnegative",
       "range_noise": "nonnegative", "elevation_noise": "nonnegative"},
      optional=("cup_radius", "field_of_view", "vertical_field_of_view", "bearing_noise",
                "range_noise", "elevation_noise"))
for _m in ("visible", "tilt_to_level"):
    entry(f"Camera.{_m}", lambda k, _m=_m: getattr(fx().camera, _m)(**k),
          lambda: {"x": fx().x}, {"x": _arr()})
entry("Camera.observe", lambda k: fx().camera.observe(**k),
      lambda: {"x": fx().x, "rng": _gen()}, {"x": _arr(), "rng": "rng"})
_DET = ("bearing", "range", "elevation", "valid")
entry("Detections", _dc("mentaltrack.sensors.Detections"),
      lambda: {k: getattr(fx().det, k) for k in _DET},
      {"bearing": _arr(), "range": _arr(), "elevation": _arr(),
       "valid": lambda v: [("floats", np.ones(3), TypeError), ("short", v[:-1], ValueError),
                           ("none", None, TypeError)]})
entry("associate", lambda k: __import__("mentaltrack.sensors", fromlist=["x"]).associate(**k),
      lambda: {"detections": fx().det, "predicted": fx().obs, "gate": 0.1, "range_gate": 0.3},
      {"detections": "object", "predicted": "object", "gate": "positive",
       "range_gate": "positive"}, optional=("gate", "range_gate"))
entry("label_initial",
      lambda k: __import__("mentaltrack.sensors", fromlist=["x"]).label_initial(**k),
      lambda: {"detections": fx().det, "true_bearing": fx().model.bearing(fx().x)},
      {"detections": "object", "true_bearing": _arr()})
entry("check_observation",
      lambda k: __import__("mentaltrack.sensors", fromlist=["x"]).check_observation("obs", **k),
      lambda: {"observation": fx().obs, "m": 3}, {"observation": "object"},
      message={"observation": "obs"})
entry("Odometry", _dc("mentaltrack.sensors.Odometry"), lambda: {},
      {"speed_noise": "nonnegative", "turn_noise": "nonnegative"},
      optional=("speed_noise", "turn_noise"))
entry("Odometry.move", lambda k: fx().odometry.move(**k),
      lambda: {"command": np.array([0.3, 0.1]), "self_produced": True, "rng": _gen()},
      {"command": _arr(), "self_produced": "bool", "rng": "rng"})

# ------------------------------------------------------------- controllers
entry("GazeServo", _dc("mentaltrack.controllers.GazeServo"), lambda: {},
      {"dt": "positive", "gain": "positive", "max_rate": "positive"},
      optional=("dt", "gain", "max_rate"))
entry("GazeServo.command",
      lambda k: __import__("mentaltrack.controllers", fromlist=["x"]).GazeServo().command(**k),
      lambda: {"bearing": np.array([0.1])}, {"bearing": _arr(shape_fixed=False)})
entry("GazeMPC", _dc("mentaltrack.controllers.GazeMPC"), lambda: {"model": fx().model},
      {"model": "object", "horizon": "int1"}, optional=("horizon",))
entry("MPCWarmStart", _dc("mentaltrack.controllers.MPCWarmStart"),
      lambda: {"plan": np.zeros((20, 2)), "lam_x": np.zeros(40), "lam_a": np.zeros(3)},
      {"plan": _arr(), "lam_x": _arr(), "lam_a": _arr(shape_fixed=False)})

# ---------------------------------------------------------------- learners
entry("NetworkSpec", _dc("mentaltrack.learners.NetworkSpec"), lambda: {},
      {"n_cups": "int1", "hidden": "int1", "inverse_hidden": "int1",
       "activation": "str_choice", "residual": "bool", "shortcut": "bool"},
      optional=("n_cups", "hidden", "inverse_hidden", "activation", "residual", "shortcut"))
entry("StopRule", _dc("mentaltrack.learners.StopRule"), lambda: {},
      {"threshold": "nonnegative", "patience": "int1", "max_steps": "int1"},
      optional=("threshold", "patience", "max_steps"))
entry("ExperienceConfig", _dc("mentaltrack.learners.ExperienceConfig"), lambda: {},
      {"n_episodes": "int1", "n_steps": "int1", "speed_std": "nonnegative",
       "speed_tau": "positive", "explore_std": "nonnegative", "servo_gain": "unit",
       "target": "int0", "radius_range": "limits"},
      optional=("n_episodes", "n_steps", "speed_std", "speed_tau", "explore_std",
                "servo_gain", "target", "radius_range"),
      )
entry("DistalTeacher.fit", lambda k: _teacher_fit(k), lambda: {},
      {"hidden": "int1", "inverse_hidden": "int1", "batch_size": "int1",
       "activation": "str_choice", "optimizer": "str_choice", "distal_error": "str_choice",
       "lr_schedule": "str_choice", "record_every": "int1"},
      optional=("hidden", "inverse_hidden", "batch_size", "activation", "optimizer",
                "distal_error", "lr_schedule", "record_every"))
entry("Scaling", _dc("mentaltrack.learners.Scaling"),
      lambda: {"input_offset": np.zeros(6), "input_scale": np.ones(6),
               "output_offset": np.zeros(3), "output_scale": np.ones(3)},
      {"input_offset": _arr(shape_fixed=False), "input_scale": _arr(),
       "output_offset": _arr(shape_fixed=False), "output_scale": _arr()})
entry("LearnedPair.command", lambda k: fx().pair.command(**k),
      lambda: {"y_prev": np.array([0.0, -0.3, 0.3]), "u_m": np.array([0.3, 0.1])},
      {"y_prev": _arr(), "u_m": _arr()})
entry("LearnedPair.predict_bearings", lambda k: fx().pair.predict_bearings(**k),
      lambda: {"y_prev": np.array([0.0, -0.3, 0.3]), "u_m": np.array([0.3, 0.1]),
               "u_v": np.array(0.1)},
      {"y_prev": _arr(), "u_m": _arr(), "u_v": _arr(shape_fixed=False)})
entry("save_pairs", lambda k: __import__("mentaltrack.learners", fromlist=["x"]).save_pairs(**k),
      lambda: {"path": _tmp() / "pairs.npz", "pairs": [fx().pair]},
      {"path": "path", "pairs": lambda v: [("empty", [], TypeError),
                                           ("not pairs", [1, 2], TypeError),
                                           ("none", None, TypeError)],
       "hyperparameters": lambda v: [("list", [1], TypeError),
                                     ("not JSON", {"f": object()}, ValueError)]},
      optional=("hyperparameters",))
entry("load_pairs", lambda k: __import__("mentaltrack.learners", fromlist=["x"]).load_pairs(**k),
      lambda: {"path": _saved_pairs()},
      {"path": lambda v: [("missing", _tmp() / "missing.npz", FileNotFoundError),
                          ("int", 3, TypeError), ("none", None, TypeError)],
       "spec": lambda v: [("not a spec", "tanh", TypeError)]}, optional=("spec",))
entry("as_seed_sequences",
      lambda k: __import__("mentaltrack.learners", fromlist=["x"]).as_seed_sequences(**k),
      lambda: {"seeds": [0, 1]},
      {"seeds": lambda v: [("str", "0", TypeError), ("floats", [0.5], TypeError),
                           ("negative", [-1], ValueError), ("none", None, TypeError)]})

# ---------------------------------------------------------------- trackers
entry("EKFTracker", _dc("mentaltrack.trackers.EKFTracker"),
      lambda: {"abilities": fx().stage3},
      {"abilities": "object", "params": "object", "odometry": "object",
       "bearing_noise": "positive", "range_noise": "positive"},
      optional=("bearing_noise", "range_noise"))
entry("EKFTracker.reset", lambda k: _ekf().reset(**k),
      lambda: {"observation": fx().obs, "joints": np.array([math.pi / 2, 0.0]), "target": 0},
      {"observation": "object", "joints": _arr(), "target": "cup"})
entry("EKFTracker.step", lambda k: _ekf().step(_ekf_state(), **k),
      lambda: {"efference_copy": np.array([0.3, 0.1]), "observation": None},
      {"efference_copy": _arr(optional=True)},
      optional=("efference_copy",))
entry("ServoTracker", _dc("mentaltrack.trackers.ServoTracker"),
      lambda: {"abilities": fx().stage3},
      {"abilities": "object", "gain": "positive", "default_range": "positive"},
      optional=("gain", "default_range"))
entry("ServoTracker.reset", lambda k: _servo().reset(**k),
      lambda: {"observation": fx().obs, "joints": np.array([math.pi / 2, 0.0]), "target": 0},
      {"observation": "object", "joints": _arr(), "target": "cup"})
entry("LearnedTracker", _dc("mentaltrack.trackers.LearnedTracker"),
      lambda: {"pair": fx().pair, "abilities": fx().stage3},
      {"pair": "object", "abilities": lambda v: [("object", object(), TypeError)]},
      optional=("abilities",))
entry("LearnedTracker.reset", lambda k: _learned().reset(**k),
      lambda: {"observation": fx().obs, "joints": np.array([math.pi / 2, 0.0]), "target": 0},
      {"observation": "object", "joints": _arr(), "target": "cup"})
entry("LearnedTracker.step", lambda k: _learned().step(_learned_state(), **k),
      lambda: {"efference_copy": np.array([0.3, 0.1]), "observation": None},
      {"efference_copy": _arr(optional=True)}, optional=("efference_copy",))
entry("integrate_joints",
      lambda k: __import__("mentaltrack.trackers", fromlist=["x"]).integrate_joints(**k),
      lambda: {"joints": np.zeros(2), "joint_rates": np.zeros(2), "params": fx().params},
      {"joints": _arr(), "joint_rates": _arr(), "params": "object"})
entry("max_gaze_rate",
      lambda k: __import__("mentaltrack.trackers", fromlist=["x"]).max_gaze_rate(**k),
      lambda: {"abilities": fx().stage3, "params": fx().params},
      {"abilities": "object", "params": "object"})
entry("resect_state",
      lambda k: __import__("mentaltrack.trackers", fromlist=["x"]).resect_state(**k),
      lambda: {"model": fx().model, "observation": fx().obs,
               "joints": np.array([math.pi / 2, 0.0])},
      {"model": "object", "observation": "object", "joints": _arr()})

# ------------------------------------------------------------------- tasks
entry("ThreeCupsScene", _dc("mentaltrack.tasks.ThreeCupsScene"), lambda: {},
      {"side": "positive", "cup_radius": "nonnegative", "circle_radius": "positive",
       "n_locations": "int1", "target": "cup"},
      optional=("side", "cup_radius", "circle_radius", "n_locations", "target"))
for _m in ("view_angles", "cup_ranges", "occluded"):
    entry(f"ThreeCupsScene.{_m}", lambda k, _m=_m: getattr(fx().scene, _m)(**k),
          lambda: {"points": np.array([[1.5, 0.0]])}, {"points": _arr(optional=True)},
          optional=("points",))
entry("ThreeCupsScene.rest_state", lambda k: fx().scene.rest_state(**k),
      lambda: {"location": 3}, {"location": "int0"}, optional=("location",))
entry("ThreeCupsScene.circle_locomotion", lambda k: fx().scene.circle_locomotion(**k),
      lambda: {"steps_per_location": 15, "dt": 0.1},
      {"steps_per_location": "int1", "dt": "positive"})
entry("mental_tracking_trip",
      lambda k: __import__("mentaltrack.tasks", fromlist=["x"]).mental_tracking_trip(**k),
      lambda: {"tracker": _servo(), "scene": fx().scene, "rng": _gen(),
               "steps_per_location": 10},
      {"tracker": "object", "scene": "object", "rng": "rng", "steps_per_location": "int1",
       "vision": "bool", "camera": lambda v: [("str", "x", TypeError)],
       "odometry": lambda v: [("str", "x", TypeError)],
       "params": lambda v: [("str", "x", TypeError)], "range_gate": "positive"},
      optional=("vision", "range_gate"),
      )
entry("choose", lambda k: __import__("mentaltrack.tasks", fromlist=["x"]).choose(**k),
      lambda: {"view": np.array([[0.1, -0.3, 0.4]]), "target": 0},
      {"view": _arr(shape_fixed=False), "target": "cup"})
entry("summarise_choices",
      lambda k: __import__("mentaltrack.tasks", fromlist=["x"]).summarise_choices(**k),
      lambda: {"chosen": np.zeros((2, 20), dtype=int), "target": 0,
               "egocentric": np.zeros(20, dtype=int), "occluded": np.zeros(20, dtype=bool)},
      {"target": "cup"})
entry("ExperimentConfig", _dc("mentaltrack.tasks.ExperimentConfig"), lambda: {"runs": 1},
      {"runs": "int1", "seed": "int0", "steps_per_location": "int1",
       "field_of_view": "angle_open", "bearing_noise": "nonnegative",
       "range_noise": "nonnegative", "speed_noise": "nonnegative",
       "turn_noise": "nonnegative", "body_share": "unit", "locomotion": "str_choice",
       "curriculum": "str_choice", "vision_during_move": "bool", "landmark": "cup",
       "scene": "object", "robot": "object",
       "trackers": lambda v: [("str", "ekf", TypeError), ("empty", (), ValueError),
                              ("repeated", ("ekf", "ekf"), ValueError),
                              ("bad name", ("e k f",), ValueError), ("int", 3, TypeError)],
       "stages": lambda v: [("str", "123", TypeError), ("four", (4,), ValueError),
                            ("floats", (1.0,), TypeError), ("empty", (), ValueError)],
       "training": lambda v: [("list", [1], TypeError), ("nan", {"a": NAN}, ValueError),
                              ("object", {"a": object()}, TypeError)],
       "tracker_options": lambda v: [("list", [1], TypeError),
                                     ("not a dict", {"ekf": 3}, TypeError)]},
      optional=("seed", "steps_per_location", "field_of_view", "bearing_noise",
                "range_noise", "speed_noise", "turn_noise", "body_share", "landmark"))
entry("ExperimentConfig.replace",
      lambda k: __import__("mentaltrack.tasks", fromlist=["x"]).ExperimentConfig().replace(**k),
      lambda: {"runs": 2}, {"runs": "int1"})
entry("run_experiment", lambda k: _tasks().run_experiment(**k),
      lambda: {"config": _cfg(), "n_jobs": 1},
      {"config": "object", "n_jobs": lambda v: [("zero", 0, ValueError),
                                                ("float", 1.5, TypeError),
                                                ("str", "2", TypeError)],
       "backend": lambda v: [("int", 3, TypeError)], "progress": "bool",
       "out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError)],
       "specs": lambda v: [("list", [1], TypeError), ("not specs", {"x": 1}, TypeError)]},
      optional=("n_jobs", "backend", "progress", "out", "specs"))
entry("reproduce", lambda k: _tasks().reproduce(**k),
      lambda: {"config": _cfg(), "out": _tmp() / "rep", "n_jobs": 1},
      {"config": lambda v: [("str", "quick", TypeError), ("int", 3, TypeError)],
       "n_jobs": lambda v: [("zero", 0, ValueError)], "progress": "bool",
       "out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError)]},
      optional=("n_jobs", "progress"))
entry("Variant", _dc("mentaltrack.tasks.Variant"),
      lambda: {"family": "landmark", "name": "none", "changes": {}},
      {"family": "str_choice", "name": lambda v: [("empty", "", TypeError), ("int", 3, TypeError)],
       "changes": lambda v: [("list", [1], TypeError), ("none", None, TypeError)]})
entry("variant_grid", lambda k: _tasks().variant_grid(**k), lambda: {"base": _cfg()},
      {"base": "object"})
entry("run_variants", lambda k: _tasks().run_variants(**k),
      lambda: {"base": _cfg(), "variants": (_tasks().Variant("landmark", "none", {}),),
               "n_jobs": 1},
      {"base": "object",
       "variants": lambda v: [("empty", (), TypeError), ("not variants", (1,), TypeError)],
       "n_jobs": lambda v: [("zero", 0, ValueError)]}, optional=("n_jobs",))
entry("TrackerSpec", _dc("mentaltrack.tasks.TrackerSpec"),
      lambda: {"name": "x", "build": lambda ctx: None},
      {"name": lambda v: [("empty", "", TypeError), ("int", 3, TypeError)],
       "build": lambda v: [("int", 3, TypeError)],
       "train": lambda v: [("int", 3, TypeError)],
       "check": lambda v: [("int", 3, TypeError)],
       "codec": lambda v: [("str", "pickle", TypeError)],
       "version": lambda v: [("empty", "", TypeError), ("int", 3, TypeError),
                             ("newline", "1\n2", TypeError)]},
      optional=("train", "check", "codec", "version"))
entry("RunRecord.from_json", lambda k: _tasks().RunRecord.from_json(**k),
      lambda: {"text": _record_json()},
      {"text": lambda v: [("bytes", b"{}", TypeError), ("list", "[1]", ValueError),
                          ("number", "42", ValueError), ("not JSON", "{", ValueError),
                          ("other format", '{"format": 99}', ValueError),
                          ("short chosen", _record_json(chosen=[0]), ValueError)]})
entry("Store.open", lambda k: _store_mod().Store.open(**k), lambda: {"out": _tmp() / "st"},
      {"out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError),
                         ("empty", "", ValueError)],
       "timeout": lambda v: [("negative", -1.0, ValueError), ("str", "1", TypeError),
                             ("nan", NAN, ValueError)],
       "readonly": "bool"},
      optional=("timeout", "readonly"))
entry("Store.open(readonly=True)",
      lambda k: _store_mod().Store.open(**k, readonly=True).close(),
      lambda: {"out": _reproduced()},
      {"out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError),
                         ("empty", "", ValueError), ("missing", _tmp() / "nope",
                                                    FileNotFoundError)]})
entry("Store.read_output",
      lambda k: _read_store().read_output(**k),
      lambda: {"command": "reproduce", "name": "summary.json"},
      {"command": lambda v: [("spaces", "re produce", ValueError), ("int", 3, ValueError)],
       "name": lambda v: [("a path", "runs/x.json", ValueError), ("int", 3, TypeError),
                          ("not listed", "nothing.txt", FileNotFoundError)]})
entry("ExperimentResult.load", lambda k: _tasks().ExperimentResult.load(**k),
      lambda: {"out": _reproduced()},
      {"out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError),
                         ("missing", _tmp() / "nope", FileNotFoundError),
                         ("not a folder of reproduce", _tmp(), FileNotFoundError)],
       "config": lambda v: [("str", "quick", TypeError), ("dict", {"runs": 1}, TypeError)]},
      optional=("config",), message={"out": "out"})
entry("ExperimentResult.from_records", lambda k: _tasks().ExperimentResult.from_records(**k),
      lambda: {"config": _cfg(), "records": _tasks().ExperimentResult.load(
          _reproduced()).records},
      {"config": "object",
       "records": lambda v: [("not records", [1], TypeError), ("too few", (), ValueError)],
       "seconds": "nonnegative",
       "versions": lambda v: [("list", [1], TypeError), ("int values", {"ekf": 1}, TypeError)]},
      optional=("seconds", "versions"))
entry("stage_number", lambda k: __import__("mentaltrack.tasks.results", fromlist=["x"]
                                           ).stage_number(**k),
      lambda: {"stage": "stage3"},
      {"stage": lambda v: [("bool", True, TypeError), ("float", 1.5, TypeError),
                           ("none", None, TypeError), ("bad key", "Stage3", ValueError),
                           ("digits only", "3", ValueError)]})
entry("ModelCodec", _dc("mentaltrack.tasks.store.ModelCodec"),
      lambda: {"name": "x", "encode": lambda m: ({}, {}), "decode": lambda a, m: None},
      {"name": lambda v: [("empty", "", TypeError), ("int", 3, TypeError)],
       "encode": lambda v: [("int", 3, TypeError)], "decode": lambda v: [("int", 3, TypeError)]})
entry("check_output_dir", lambda k: _store_mod().check_output_dir(**k),
      lambda: {"out": _tmp() / "cod"},
      {"out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError),
                         ("empty", "", ValueError), ("in a file", _a_file() / "x", ValueError)],
       "create": "bool"}, optional=("create",))
entry("atomic_write", lambda k: _store_mod().atomic_write(**k),
      lambda: {"path": _tmp() / "aw.txt", "data": "x"},
      {"data": lambda v: [("int", 3, TypeError), ("none", None, TypeError)]})
entry("json_ready", lambda k: __import__("mentaltrack.tasks.config", fromlist=["x"]).json_ready(
      k["value"], "value"), lambda: {"value": {"a": [1, 2.0]}},
      {"value": lambda v: [("nan", {"a": NAN}, ValueError), ("object", [object()], TypeError),
                           ("int key", {1: 2}, TypeError)]})
entry("run_seed", lambda k: __import__("mentaltrack.tasks.config", fromlist=["x"]).run_seed(
      _cfg(), **k), lambda: {"tracker": "ekf", "stage": 1, "run": 0, "purpose": "test"},
      {"tracker": lambda v: [("int", 3, TypeError)], "stage": "int0", "run": "int0",
       "purpose": "str_choice"}, optional=("purpose",))
entry("evaluate_run", lambda k: _exp().evaluate_run(**k),
      lambda: {"config": _cfg(), "spec": _tasks().TrackerSpec("x", lambda c: _servo()),
               "stage": 3, "run": 0},
      {"config": "object", "spec": "object", "run": "int0",
       "stage": lambda v: [("zero", 0, ValueError), ("four", 4, ValueError),
                           ("float", 1.5, TypeError), ("bool", True, TypeError),
                           ("str", "3", TypeError)]})
entry("estimate_resources", lambda k: _exp().estimate_resources(**k), lambda: {"config": _cfg()},
      {"config": "object"})
entry("check_resources", lambda k: _exp().check_resources(**k), lambda: {"config": _cfg()},
      {"config": lambda v: [("int", 3, TypeError), ("empty", [], TypeError),
                            ("str", "cfg", TypeError)]})
entry("save_figure", lambda k: __import__("mentaltrack.tasks.figures", fromlist=["x"]
                                          ).save_figure(**k),
      lambda: {"fig": _figure(), "path": _tmp() / "fig.png"},
      {"fig": "object", "path": lambda v: [("jpeg", _tmp() / "out.jpeg", ValueError),
                                           ("no-suffix", _tmp() / "out", ValueError)]})

# ------------------------------------------------------- development (issue 10)
entry("Maturation", _dc("mentaltrack.learners.Maturation"),
      lambda: {"body_midpoint": 100.0, "self_midpoint": 200.0},
      {"body_midpoint": "nonnegative", "self_midpoint": "nonnegative", "width": "positive",
       "curve": "str_choice", "tolerance": "unit"}, optional=("width", "curve", "tolerance"))
entry("OnlineExperience", _dc("mentaltrack.learners.OnlineExperience"), lambda: {},
      {"locomotion": "str_choice",
       "maturation": lambda v: [("int", 3, TypeError), ("bad entry", {"speed": 1}, TypeError)]},
      optional=("locomotion", "maturation"))
entry("DevelopmentConfig", _dc("mentaltrack.tasks.DevelopmentConfig"),
      lambda: {"base": _cfg(training=_TINY_TRAINING)},
      {"base": "object", "n_checkpoints": "int1", "first_checkpoint": "int1",
       "maturation": "object",
       "conditions": lambda v: [("unknown", ("crawling",), ValueError),
                                ("str", "staged", TypeError), ("empty", (), ValueError)]},
      optional=("n_checkpoints", "first_checkpoint", "maturation", "conditions"))
entry("run_development", lambda k: _tasks().run_development(**k),
      lambda: {"config": _dev_cfg(), "n_jobs": 1},
      {"config": lambda v: [("str", "quick", TypeError), ("experiment", _cfg(), TypeError)],
       "n_jobs": lambda v: [("zero", 0, ValueError), ("float", 1.5, TypeError)],
       "backend": lambda v: [("int", 3, TypeError)], "progress": "bool",
       "out": lambda v: [("file", _a_file(), ValueError), ("int", 3, TypeError)]},
      optional=("n_jobs", "backend", "progress", "out"))
entry("transition_step",
      lambda k: __import__("mentaltrack.tasks.development", fromlist=["x"]).transition_step(**k),
      lambda: {"steps": [0, 10], "rates": [_rate(), _rate()], "threshold": 0.35},
      {"threshold": "unit",
       "rates": lambda v: [("short", v[:1], ValueError), ("floats", [0.5, 0.6], TypeError)]})

# ------------------------------------------------------------ helpers of the table
_TINY_TRAINING = {"teacher": {"forward_stop": {"max_steps": 60},
                              "inverse_stop": {"max_steps": 40}},
                  "experience": {"episode_steps": 50}}


def _dev_cfg() -> Any:
    return _tasks().DevelopmentConfig(base=_cfg(training=_TINY_TRAINING), n_checkpoints=3,
                                      conditions=("passive-still",))


def _rate() -> Any:
    return _tasks().Rate(0.5, 0.4, 0.6)
@functools.cache
def _tmp() -> Path:
    import tempfile

    return Path(tempfile.mkdtemp(prefix="mentaltrack-adversarial-"))


@functools.cache
def _a_file() -> Path:
    p = _tmp() / "a-file"
    p.write_text("x")
    return p


@functools.cache
def _saved_pairs() -> Path:
    from mentaltrack.learners import save_pairs

    p = _tmp() / "saved.npz"
    save_pairs(p, [fx().pair])
    return p


def _tasks() -> Any:
    import mentaltrack.tasks as tasks

    return tasks


def _exp() -> Any:
    import mentaltrack.tasks.experiment as exp

    return exp


def _store_mod() -> Any:
    import mentaltrack.tasks.store as store

    return store


@functools.cache
def _reproduced() -> Path:
    """A folder of ``reproduce`` (EKF, one run, stage 3)."""
    out = _tmp() / "reproduced"
    _tasks().reproduce(_cfg(), out, n_jobs=1)
    return out


@functools.cache
def _read_store() -> Any:
    """A read-only store of :func:`_reproduced` (kept open for the session)."""
    return _store_mod().Store.open(_reproduced(), readonly=True)


def _cfg(**changes: Any) -> Any:
    base = dict(runs=1, trackers=("ekf",), stages=(3,), steps_per_location=10)
    base.update(changes)
    return _tasks().ExperimentConfig(**base)


def _record_json(**changes: Any) -> str:
    rec = _tasks().RunRecord("ekf", 3, 0, np.zeros(20, dtype=np.int64), np.zeros((20, 3)),
                             np.zeros((20, 3)), np.ones((20, 3), dtype=bool), 0)
    text = rec.to_json()
    if changes:
        import json

        d = json.loads(text)
        d.update(changes)
        text = json.dumps(d)
    return text


@functools.cache
def _figure() -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(1, 1))


@functools.cache
def _ekf() -> Any:
    from mentaltrack.trackers import EKFTracker

    return EKFTracker(fx().stage3)


@functools.cache
def _ekf_state() -> Any:
    return _ekf().reset(fx().obs, np.array([math.pi / 2, 0.0]), 0)


@functools.cache
def _servo() -> Any:
    from mentaltrack.trackers import ServoTracker

    return ServoTracker(fx().stage3)


@functools.cache
def _learned() -> Any:
    from mentaltrack.trackers import LearnedTracker

    return LearnedTracker(fx().pair)


@functools.cache
def _learned_state() -> Any:
    return _learned().reset(fx().obs, np.array([math.pi / 2, 0.0]), 0)


# ------------------------------------------------------------------ the cases
@dataclass(frozen=True)
class Case:
    entry: Entry
    param: str
    label: str
    value: Any
    exc: Any

    @property
    def id(self) -> str:
        return f"{self.entry.name}-{self.param}-{self.label}"


def _cases() -> list:
    out = []
    for e in ENTRIES:
        valid = None
        for param, kind in e.kinds.items():
            if callable(kind):
                if valid is None:
                    valid = e.valid()
                variants = kind(valid.get(param))
            else:
                variants = KINDS[kind]
            for label, value, exc in variants:
                if label == "none" and param in e.optional:
                    continue
                case = Case(e, param, label, value, exc)
                reason = e.owners.get((param, label)) or e.owners.get(param)
                marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
                out.append(pytest.param(case, id=case.id, marks=marks))
    return out


CASES = _cases()


@pytest.mark.parametrize("case", CASES)
def test_bad_input(case: Case) -> None:
    kwargs = dict(case.entry.valid())
    kwargs[case.param] = case.value
    with pytest.raises(case.exc) as err:
        case.entry.call(kwargs)
    name = case.entry.message.get(case.param, case.param)
    if case.exc is FileNotFoundError:
        name = str(case.value)  # the file is its name
    assert _names(str(err.value), name), f"the message does not name {name!r}: {err.value}"
    assert type(err.value) in (ValueError, TypeError, FileNotFoundError), type(err.value)


def _names(message: str, name: str) -> bool:
    """Whether ``message`` has ``name`` as a word (``u`` in "u must ...", not in "could")."""
    import re

    return re.search(rf"(?<![\w]){re.escape(name)}(?!\w)", message) is not None


@pytest.mark.parametrize("e", ENTRIES, ids=[e.name for e in ENTRIES])
def test_valid_call_of_each_entry(e: Entry) -> None:
    e.call(e.valid())  # the cases above differ from this call in one argument only


# ------------------------------------------------------- the issue's own cases
SPECIAL: list = []


def special(name: str, exc: Any, param: str, owner: str | None = None) -> Callable:
    def deco(fn: Callable) -> Callable:
        marks = [pytest.mark.xfail(strict=True, reason=owner)] if owner else []
        SPECIAL.append(pytest.param(fn, exc, param, id=name, marks=marks))
        return fn
    return deco


@special("f-mismatched-batch", ValueError, "x and u")
def _f_batch():
    fx().model.f(np.zeros((3, 6)), np.zeros((4, 5)))


@special("Fx-mismatched-batch", ValueError, "x and u")
def _fx_batch():
    fx().model.Fx(np.zeros((3, 6)), np.zeros((4, 5)))


@special("Fu-mismatched-batch", ValueError, "x and u")
def _fu_batch():
    fx().model.Fu(np.zeros((2, 3, 6)), np.zeros((4, 5)))


@special("simulate-mismatched-batch", ValueError, "x0 and inputs")
def _sim_batch():
    fx().model.simulate(np.zeros((3, 6)), np.zeros((7, 4, 5)))


@special("label_initial-wrong-number-of-cups", ValueError, "true_bearing")
def _label_m():
    from mentaltrack.sensors import label_initial

    label_initial(fx().det, np.zeros(2))


@special("Detections-nan-bearing", ValueError, "bearing must be finite")
def _det_nan():
    from mentaltrack.sensors import Detections, associate

    det = Detections(np.array([NAN, 0.1, 0.2]), np.ones(3), np.zeros(3), np.ones(3, dtype=bool))
    associate(det, fx().obs)


@special("Hx-at-a-cup", ValueError, "x must not put the robot at a landmark")
def _hx_cup():
    x = fx().x.copy()
    x[:2] = fx().model.landmarks[1]
    fx().model.Hx(x)


@special("tracker_options-unknown-tracker", ValueError, "tracker_options")
def _options():
    _tasks().run_experiment(_cfg(tracker_options={"ekff": {"bearing_noise": 0.1}}))


@special("runs-1e11", ValueError, "runs must be at most")
def _runs():
    _tasks().run_experiment(_cfg(runs=100_000_000_000), _tmp() / "never")


@special("EKF-step-huge-efference-copy", ValueError, "efference_copy")
def _ekf_huge():
    out = _ekf().step(_ekf_state(), np.array([1e200, 0.0]), None)
    if out.ok and not np.isfinite(out.state.covariance).all():
        raise AssertionError("an infinite covariance came back with ok=True")


@special("DistalTeacher-huge-batch", ValueError, "batch_size")
def _batch():
    from mentaltrack.learners import DistalTeacher, ExperienceConfig, generate_experience

    exp = generate_experience(fx().model, 3, [0], ExperienceConfig(n_episodes=1, n_steps=60))
    DistalTeacher(batch_size=10**9).fit(exp)


@special("mental_tracking_trip-camera-str", TypeError, "camera")
def _trip_camera():
    _tasks().mental_tracking_trip(_servo(), fx().scene, _gen(), camera="x")


@special("scene-view_angles-nan", ValueError, "points")
def _scene_nan():
    fx().scene.view_angles(np.array([[NAN, 0.0]]))


@special("load_pairs-missing", FileNotFoundError, "missing.npz")
def _missing():
    from mentaltrack.learners import load_pairs

    load_pairs(_tmp() / "missing.npz")


@pytest.mark.parametrize("call, exc, param", SPECIAL)
def test_issue_case(call: Callable, exc: Any, param: str) -> None:
    with pytest.raises(exc) as err:
        call()
    assert _names(str(err.value), param), f"the message does not name {param!r}: {err.value}"


# ------------------------------------------------------- the command line
CLI_CASES = [
    (["reproduce", "--out", "{out}", "--runs", "100000000000"], "--runs"),
    (["reproduce", "--out", "{out}", "--runs", "1.5"], "--runs"),
    (["reproduce", "--out", "{out}", "--runs", "true"], "--runs"),
    (["reproduce", "--out", "{out}", "--seed", "nan"], "--seed"),
    (["reproduce", "--out", "{out}", "--jobs", "x"], "--jobs"),
    (["reproduce", "--out", "{out}", "--trackers", "ekf,EKF"], "--trackers"),
    (["reproduce", "--out", "{file}"], "--out"),
    (["variants", "--out", "{out}", "--runs", "100000000000"], "--runs"),
    (["variants", "--out", "{out}", "--trackers", ""], "--trackers"),
]


@pytest.mark.parametrize("argv, param", CLI_CASES, ids=[" ".join(a[2:]) for a, _ in CLI_CASES])
def test_cli_refuses_with_one_line(argv, param, tmp_path, capsys) -> None:
    from mentaltrack.cli import main

    out = tmp_path / "out"
    afile = tmp_path / "f"
    afile.write_text("x")
    code = main([a.format(out=out, file=afile) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and param in err[0], err
    assert not out.exists()


# ---------------------------------------------- hypothesis: shapes and values vary
_batch_shapes = st.lists(st.integers(1, 4), min_size=1, max_size=3).map(tuple)


def _incompatible(a: tuple, b: tuple) -> bool:
    try:
        np.broadcast_shapes(a, b)
    except ValueError:
        return True
    return False


@given(bx=_batch_shapes, bu=_batch_shapes, which=st.sampled_from(["f", "Fx", "Fu",
                                                                    "continuous"]))
def test_mismatched_batches_are_named(bx, bu, which) -> None:
    model = fx().model
    x, u = np.zeros(bx + (6,)), np.zeros(bu + (5,))
    call = getattr(model, which)
    if _incompatible(bx, bu):
        with pytest.raises(ValueError, match="x and u must have batch shapes"):
            call(x, u)
    else:
        assert call(x, u).shape[: len(np.broadcast_shapes(bx, bu))] == np.broadcast_shapes(bx,
                                                                                          bu)


@given(batch=_batch_shapes, last=st.integers(0, 9).filter(lambda n: n != 6),
       which=st.sampled_from(["g", "Hx", "bearing", "gaze_direction"]))
def test_a_wrong_state_size_is_named(batch, last, which) -> None:
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 6\)"):
        getattr(fx().model, which)(np.zeros(batch + (last,)))


@given(batch=_batch_shapes, data=st.data(),
       bad=st.sampled_from([NAN, INF, -INF]),
       which=st.sampled_from(["g", "visible", "observe", "f"]))
def test_a_non_finite_state_anywhere_is_named(batch, data, bad, which) -> None:
    x = np.tile(fx().x, batch + (1,))
    idx = tuple(data.draw(st.integers(0, n - 1)) for n in x.shape)
    x[idx] = bad
    calls = {"g": lambda: fx().model.g(x), "visible": lambda: fx().camera.visible(x),
             "observe": lambda: fx().camera.observe(x, _gen()),
             "f": lambda: fx().model.f(x, np.zeros(5))}
    with pytest.raises(ValueError, match="x must be finite") as err:
        calls[which]()
    assert str(idx) in str(err.value)


@given(m=st.integers(1, 6), wrong=st.integers(0, 7))
def test_label_initial_names_a_wrong_number_of_cups(m, wrong) -> None:
    from mentaltrack.sensors import Detections, label_initial

    det = Detections(np.linspace(-0.2, 0.2, m), np.ones(m), np.zeros(m), np.ones(m, dtype=bool))
    if wrong == m:
        assert label_initial(det, np.linspace(-0.2, 0.2, m)).visible.all()
    else:
        with pytest.raises(ValueError, match="true_bearing"):
            label_initial(det, np.zeros(wrong))


@given(value=st.one_of(st.text(max_size=3), st.booleans(), st.none(),
                       st.lists(st.floats(), max_size=2), st.complex_numbers()),
       name=st.sampled_from(["dt", "v_max", "omega_max", "camera_height"]))
def test_non_numbers_where_numbers_go_are_type_errors(value, name) -> None:
    from mentaltrack.dynamics import RobotParams

    with pytest.raises(TypeError, match=name):
        RobotParams(**{name: value})


def test_the_suite_covers_at_least_300_cases() -> None:
    n = len(CASES) + len(SPECIAL) + len(CLI_CASES)
    owned = sum(1 for c in CASES + SPECIAL if c.marks)
    print(f"\nadversarial cases: {n} ({len(CASES)} table, {len(SPECIAL)} issue, "
          f"{len(CLI_CASES)} command line; {owned} owned by other issues) over "
          f"{len(ENTRIES)} entry points, plus 5 hypothesis properties")
    assert n >= 300


def test_every_public_subpackage_is_covered() -> None:
    covered = {e.name.split(".")[0] for e in ENTRIES}
    import importlib

    for sub in ("dynamics", "sensors", "controllers", "learners", "trackers", "tasks"):
        names = set(importlib.import_module(f"mentaltrack.{sub}").__all__)
        assert names & covered, sub
