"""Scene geometry of the cups task: cups, test locations, egocentric predictions.

A :class:`Scene` is ``m >= 2`` identical cups at any positions on a table, and a
circle of ``n_locations`` test locations round them, centred at the world
origin (location 0 is the start). At every location the robot's *facing* --
the world direction of its gaze with the head at rest -- points at the centre
of the circle. :class:`ThreeCupsScene` is the paper's preset: three cups at the
vertices of an equilateral triangle centred at the origin.

The **egocentric prediction** at location ``k`` is the cup seen at the same angle
from the facing direction as the target was seen at location 0 (what a child
who does not compensate for its own displacement would pick); the
**allocentric prediction** is the target itself. The rate at which the two agree,
and the directions in which one cup hides another, follow from the parameters
alone (:attr:`Scene.egocentric_rate`, :meth:`Scene.occlusion_directions`).

Angles in view use the camera's bearing convention
(:class:`mentaltrack.dynamics.RobotModel`): from the optical axis, positive to the
right.
"""

from __future__ import annotations

import itertools
import json
import math
import string
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mentaltrack.dynamics import PAN, PX, PY, THETA, TURRET, RobotModel, RobotParams, wrap_angle
from mentaltrack.dynamics._validation import (
    check_angle,
    check_array,
    check_finite_scalar,
    check_int,
    check_nonnegative,
    check_positive,
    frozen_array,
)

__all__ = ["Scene", "ThreeCupsScene", "CUP_LABELS", "default_labels"]

#: Labels of the paper's three cups.
CUP_LABELS: tuple[str, ...] = ("A", "B", "C")


def default_labels(m: int) -> tuple[str, ...]:
    """Labels of ``m`` cups: ``A, B, C, ...`` up to 26 cups, ``cup0, cup1, ...`` beyond.

    Parameters
    ----------
    m : int
        Number of cups (>= 1).

    Returns
    -------
    tuple of str, length m
    """
    m = check_int("m", m, minimum=1)
    if m <= len(string.ascii_uppercase):
        return tuple(string.ascii_uppercase[:m])
    return tuple(f"cup{j}" for j in range(m))


def _points(name: str, value: Any) -> np.ndarray:
    """Viewpoints, shape (..., 2), finite (:meth:`Scene.view_angles` and friends)."""
    return check_array(name, value, last=(2,))


@dataclass(frozen=True, eq=False, repr=False)
class Scene:
    """A table of ``m >= 2`` identical cups at any positions, and the circle of test locations.

    Parameters
    ----------
    cups : array_like, shape (m, 2)
        Cup centres in the world, m (``m >= 2``), relative to the centre of the
        circle of test locations. Stored read-only.
    labels : sequence of str, optional
        One distinct, non-empty name per cup, in slot order (default
        :func:`default_labels`: ``A, B, C, ...``).
    target : int
        Index of the cup that hides the object (labelled once, at location 0).
    cup_radius : float
        Radius of each cup, m (>= 0, and small enough that no two cups touch).
    cup_height : float
        Height of the cups' rims above the floor, m (the cups stand on a table).
    circle_radius : float
        Radius of the circle of test locations, m; every cup (centre distance
        plus ``cup_radius``) must lie inside it.
    n_locations : int
        Number of test locations on the circle (>= 3). The paper uses 20.
    start_angle : float
        World direction of location 0 from the centre, rad, within one turn
        (a larger value is refused as degrees given by mistake).

    Notes
    -----
    The robot drives counter-clockwise round the circle; nothing here assumes
    three cups or a regular layout. Two scenes are equal when they are of the
    same class with the same :meth:`to_dict`.
    """

    cups: Any
    # None (the default) is resolved by __post_init__: once built, never None
    labels: tuple[str, ...] = None  # type: ignore[assignment]
    target: int = 0
    cup_radius: float = 0.04
    cup_height: float = 0.8
    circle_radius: float = 1.5
    n_locations: int = 20
    start_angle: float = -math.pi / 2

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        cups = check_array("cups", self.cups, last=(2,), ndim=2)
        m = cups.shape[0]
        if m < 2:
            raise ValueError(f"cups must hold at least 2 cups, shape (m >= 2, 2), got shape "
                             f"{cups.shape}")
        set_("cups", frozen_array(cups))
        if self.labels is None:
            labels = default_labels(m)
        else:
            if isinstance(self.labels, str) or not all(isinstance(x, str) for x in self.labels):
                raise TypeError(f"labels must be a sequence of str, got {self.labels!r}")
            labels = tuple(self.labels)
            if len(labels) != m or len(set(labels)) != m or not all(labels):
                raise ValueError(f"labels must be {m} distinct non-empty names (one per cup), "
                                 f"got {self.labels!r}")
        set_("labels", labels)
        t = check_int("target", self.target)
        if not 0 <= t < m:
            raise ValueError(f"target must be a cup index in [0, {m}), got {t}")
        set_("target", t)
        rc = check_nonnegative("cup_radius", self.cup_radius)
        gap = np.linalg.norm(cups[:, None] - cups[None], axis=-1)[np.triu_indices(m, 1)]
        if 2 * rc >= gap.min():
            i, j = (int(a[np.argmin(gap)]) for a in np.triu_indices(m, 1))
            raise ValueError(
                f"cup_radius must be < half the smallest distance between cups, "
                f"{gap.min() / 2:g} m (cups {labels[i]} and {labels[j]}; cups may not touch), "
                f"got {rc!r}"
            )
        set_("cup_radius", rc)
        set_("cup_height", check_finite_scalar("cup_height", self.cup_height))
        radius = check_positive("circle_radius", self.circle_radius)
        reach = float(np.linalg.norm(cups, axis=-1).max()) + rc
        if radius <= reach:
            raise ValueError(
                f"circle_radius must exceed the farthest cup's distance from the centre + "
                f"cup_radius = {reach:g} m, got {radius!r}"
            )
        set_("circle_radius", radius)
        set_("n_locations", check_int("n_locations", self.n_locations, minimum=3))
        set_("start_angle", check_angle("start_angle", self.start_angle))

    # ------------------------------------------------------------ identity
    def to_dict(self) -> dict:
        """The scene's parameters as JSON values (what :meth:`from_dict` reads).

        Returns
        -------
        dict
            ``cups`` (list of ``[x, y]``), ``labels``, ``target``, ``cup_radius``,
            ``cup_height``, ``circle_radius``, ``n_locations``, ``start_angle``;
            a :class:`ThreeCupsScene` gives its own parameters instead.
        """
        return {
            "cups": self.cups.tolist(),
            "labels": list(self.labels),
            "target": self.target,
            "cup_radius": self.cup_radius,
            "cup_height": self.cup_height,
            "circle_radius": self.circle_radius,
            "n_locations": self.n_locations,
            "start_angle": self.start_angle,
        }

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> Scene:
        """Rebuild a scene from :meth:`to_dict`'s output (or a hand-written JSON object).

        Parameters
        ----------
        data : dict
            With ``cups`` for a :class:`Scene`, or the parameters of a
            :class:`ThreeCupsScene` (``side``, ``orientation``, ...) without.

        Returns
        -------
        Scene
            A :class:`ThreeCupsScene` when ``data`` has no ``cups``.
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"data must be a dict, got {type(data).__name__}")
        cls = Scene if "cups" in data else ThreeCupsScene
        known = {f.name for f in fields(cls) if f.init}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"data has unknown {cls.__name__} field(s) {unknown} "
                             f"(expected some of {sorted(known)})")
        return cls(**data)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((type(self).__name__, json.dumps(self.to_dict(), sort_keys=True)))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items())
        return f"{type(self).__name__}({args})"

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return int(self.cups.shape[0])

    # --------------------------------------------------------- geometry
    @property
    def location_angles(self) -> np.ndarray:
        """World direction of each test location from the centre, shape (n,), rad."""
        return self.start_angle + 2.0 * math.pi * np.arange(self.n_locations) / self.n_locations

    @property
    def locations(self) -> np.ndarray:
        """Test locations, shape (n, 2), m."""
        a = self.location_angles
        return self.circle_radius * np.stack([np.cos(a), np.sin(a)], axis=-1)

    @property
    def facing(self) -> np.ndarray:
        """World direction of the gaze at rest at each location (to the centre), shape (n,), rad."""
        return wrap_angle(self.location_angles + math.pi)

    def view_angles(self, points: Any = None, facing: Any = None) -> np.ndarray:
        """Angle of each cup from a viewing direction, positive to the right.

        Parameters
        ----------
        points : array_like, shape (..., 2), optional
            Viewpoints, m (finite). Defaults to :attr:`locations`.
        facing : array_like, shape (...), optional
            Viewing directions, rad (finite), one per viewpoint (or
            broadcastable to them). Defaults to :attr:`facing`.

        Returns
        -------
        numpy.ndarray, shape (..., m)
            ``wrap(facing - atan2(cup - point))``, rad.
        """
        p = self.locations if points is None else _points("points", points)
        fa = self.facing if facing is None else check_array("facing", facing)
        try:
            np.broadcast_shapes(p.shape[:-1], fa.shape)
        except ValueError:
            raise ValueError(
                f"facing must have the shape of the viewpoints {p.shape[:-1]} (or broadcast to "
                f"it), got shape {fa.shape}"
            ) from None
        d = self.cups - p[..., None, :]
        return wrap_angle(fa[..., None] - np.arctan2(d[..., 1], d[..., 0]))

    def cup_ranges(self, points: Any = None) -> np.ndarray:
        """Distance from each viewpoint to each cup centre, shape (..., m), m.

        Parameters
        ----------
        points : array_like, shape (..., 2), optional
            Viewpoints, m (finite). Defaults to :attr:`locations`.
        """
        p = self.locations if points is None else _points("points", points)
        return np.linalg.norm(self.cups - p[..., None, :], axis=-1)

    # ------------------------------------------------------- predictions
    @property
    def egocentric_prediction(self) -> np.ndarray:
        """Egocentric choice at each location, shape (n,), cup indices.

        The cup whose angle from the facing direction is nearest the target's
        angle from the facing direction at location 0.
        """
        ang = self.view_angles()
        ref = ang[0, self.target]
        return np.argmin(np.abs(wrap_angle(ang - ref)), axis=-1)

    @property
    def allocentric_prediction(self) -> np.ndarray:
        """Allocentric (correct) choice at each location, shape (n,): the target."""
        return np.full(self.n_locations, self.target)

    @property
    def egocentric_rate(self) -> float:
        """Fraction of locations at which the egocentric choice is the target."""
        return float(np.mean(self.egocentric_prediction == self.target))

    def occluded(self, points: Any = None) -> np.ndarray:
        """Whether any cup overlaps another in view from each viewpoint, shape (...,) bool.

        Two cups overlap when the angle between their centres is smaller than
        the sum of their angular radii ``asin(cup_radius / range)``.

        Parameters
        ----------
        points : array_like, shape (..., 2), optional
            Viewpoints, m (finite). Defaults to :attr:`locations`.
        """
        p = self.locations if points is None else _points("points", points)
        d = self.cups - p[..., None, :]
        ang = np.arctan2(d[..., 1], d[..., 0])
        half = np.arcsin(np.clip(self.cup_radius / np.linalg.norm(d, axis=-1), 0.0, 1.0))
        hit = np.zeros(p.shape[:-1], dtype=bool)
        for i, j in itertools.combinations(range(self.n_cups), 2):
            sep = np.abs(wrap_angle(ang[..., i] - ang[..., j]))
            hit |= sep < half[..., i] + half[..., j]
        return hit

    def occlusion_directions(self) -> np.ndarray:
        """Directions on the circle from which two cup centres line up, sorted, rad.

        Returns
        -------
        numpy.ndarray, shape (k,)
            World directions (from the centre, in ``[-pi, pi)``) of the points
            where a line through two cup centres crosses the circle of test
            locations: the paper's "crossovers" (two per pair of cups, as every
            cup lies inside the circle: 6 for three cups).
        """
        c = self.cups
        out = []
        for i, j in itertools.combinations(range(self.n_cups), 2):
            a, e = c[i], c[j] - c[i]
            # |a + t e|^2 = R^2
            qa, qb, qc = e @ e, 2.0 * a @ e, a @ a - self.circle_radius**2
            disc = qb * qb - 4.0 * qa * qc
            if disc <= 0:
                continue
            for t in ((-qb - math.sqrt(disc)) / (2 * qa), (-qb + math.sqrt(disc)) / (2 * qa)):
                pt = a + t * e
                out.append(math.atan2(pt[1], pt[0]))
        return np.sort(wrap_angle(np.array(out)))

    # ------------------------------------------------- robot in the scene
    def robot_model(self, params: RobotParams | None = None) -> RobotModel:
        """The robot model with this scene's cups as its landmarks.

        Parameters
        ----------
        params : RobotParams, optional
            Robot parameters (default ``RobotParams()``).
        """
        if params is not None and not isinstance(params, RobotParams):
            raise TypeError(f"params must be a RobotParams or None, got {type(params).__name__}")
        return RobotModel(params or RobotParams(), self.cups, self.cup_height)

    def rest_state(self, location: int = 0) -> np.ndarray:
        """Robot state at a location with the head at rest, shape (6,).

        The base stands on the circle heading counter-clockwise along it (so
        that driving straight on follows the circle), the turret is turned a
        quarter turn to the left so the gaze faces the centre, and pan and tilt
        are zero.

        Parameters
        ----------
        location : int
            Index of the test location.
        """
        k = check_int("location", location)
        if not 0 <= k < self.n_locations:
            raise ValueError(f"location must be in [0, {self.n_locations}), got {k}")
        x = np.zeros(6)
        x[[PX, PY]] = self.locations[k]
        x[THETA] = wrap_angle(self.location_angles[k] + math.pi / 2)
        x[TURRET] = math.pi / 2
        return x

    def start_state(self) -> np.ndarray:
        """State at location 0 with the target centred in view by the pan, shape (6,)."""
        x = self.rest_state(0)
        x[PAN] = -self.view_angles()[0, self.target]
        return x

    def circle_locomotion(
        self, steps_per_location: int, dt: float, params: RobotParams | None = None
    ) -> np.ndarray:
        """Locomotion commands that drive once round the circle, counter-clockwise.

        Parameters
        ----------
        steps_per_location : int
            Control steps between consecutive locations (>= 1).
        dt : float
            Step length, s.
        params : RobotParams, optional
            When given, the speeds are checked against its ``v_max`` and
            ``omega_max`` (a saturated command would leave the circle).

        Returns
        -------
        numpy.ndarray, shape (n_locations * steps_per_location, 2)
            Constant ``(v, omega)`` with ``omega = v / circle_radius``: under the
            exact zero-order hold the base stays on the circle and reaches
            location ``k`` after ``k * steps_per_location`` steps.
        """
        n = check_int("steps_per_location", steps_per_location, minimum=1)
        dt = check_positive("dt", dt)
        if params is not None and not isinstance(params, RobotParams):
            raise TypeError(f"params must be a RobotParams or None, got {type(params).__name__}")
        omega = 2.0 * math.pi / self.n_locations / (n * dt)
        v = omega * self.circle_radius
        if params is not None and (v >= params.v_max or omega >= params.omega_max):
            raise ValueError(
                f"steps_per_location={n} with dt={dt:g} needs v={v:.3g} m/s and omega={omega:.3g}"
                f" rad/s, beyond the limits v_max={params.v_max:g}, omega_max={params.omega_max:g}"
            )
        return np.tile([v, omega], (self.n_locations * n, 1))


@dataclass(frozen=True, eq=False, init=False, repr=False)
class ThreeCupsScene(Scene):
    """The paper's scene: three cups at the vertices of an equilateral triangle.

    A preset of :class:`Scene`: the cups ``A, B, C`` are computed from the
    triangle's ``side`` and ``orientation``, centred at the origin.

    Parameters
    ----------
    side : float
        Side of the equilateral triangle of cup centres, m (> 0).
    cup_radius : float
        Radius of each cup, m (>= 0, and small enough that cups do not touch).
    cup_height : float
        Height of the cups' rims above the floor, m (the cups stand on a table).
    circle_radius : float
        Radius of the circle of test locations, m; must exceed the triangle's
        circumradius plus ``cup_radius``.
    n_locations : int
        Number of test locations on the circle (>= 3). The paper uses 20.
    orientation : float
        World direction of cup 0 from the centre, rad, within one turn (a
        larger value is refused as degrees given by mistake). Cups 1 and 2
        follow counter-clockwise at 120 deg steps.
    start_angle : float
        World direction of location 0 from the centre, rad, within one turn.
    target : int
        Index of the cup that hides the object (labelled once, at location 0).

    Notes
    -----
    The defaults put the start at ``(0, -circle_radius)`` looking north and cup 0
    (A, the target) back-left, cup 1 (B) in front and cup 2 (C) back-right: the
    target is the *leftmost* cup from the start, as in the paper's figure 6.
    :meth:`~Scene.to_dict` gives these parameters (not the cups), so that
    ``dataclasses.replace`` and :meth:`Scene.from_dict` rebuild the preset.
    """

    # computed from side and orientation, not parameters of the preset
    cups: np.ndarray = field(init=False)
    labels: tuple[str, ...] = field(init=False)
    side: float = 0.5
    orientation: float = math.radians(150.0)

    def __init__(
        self,
        side: float = 0.5,
        cup_radius: float = 0.04,
        cup_height: float = 0.8,
        circle_radius: float = 1.5,
        n_locations: int = 20,
        orientation: float = math.radians(150.0),
        start_angle: float = -math.pi / 2,
        target: int = 0,
    ) -> None:
        side = check_positive("side", side)
        orientation = check_angle("orientation", orientation)
        rho = side / math.sqrt(3.0)
        ang = orientation + 2.0 * math.pi * np.arange(3) / 3.0
        object.__setattr__(self, "side", side)
        object.__setattr__(self, "orientation", orientation)
        # the dataclass __init__ of Scene sets its fields and runs its checks
        Scene.__init__(self, rho * np.stack([np.cos(ang), np.sin(ang)], axis=-1), CUP_LABELS,
                       target, cup_radius, cup_height, circle_radius, n_locations, start_angle)

    def to_dict(self) -> dict:
        """The preset's parameters as JSON values (what :meth:`Scene.from_dict` reads).

        Returns
        -------
        dict
            ``side``, ``cup_radius``, ``cup_height``, ``circle_radius``,
            ``n_locations``, ``orientation``, ``start_angle``, ``target``.
        """
        return {
            "side": self.side,
            "cup_radius": self.cup_radius,
            "cup_height": self.cup_height,
            "circle_radius": self.circle_radius,
            "n_locations": self.n_locations,
            "orientation": self.orientation,
            "start_angle": self.start_angle,
            "target": self.target,
        }
