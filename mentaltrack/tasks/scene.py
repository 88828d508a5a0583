"""Scene geometry of the three-cups task: cups, test locations, egocentric predictions.

Three identical cups stand at the vertices of an equilateral triangle centred at
the world origin. The robot is tested at ``n_locations`` points evenly spaced on
a circle of radius ``circle_radius`` around it (location 0 is the start). At
every location the robot's *facing* -- the world direction of its gaze with the
head at rest -- points at the centre of the circle.

The **egocentric prediction** at location ``k`` is the cup seen at the same angle
from the facing direction as the target was seen at location 0 (what a child
who does not compensate for its own displacement would pick); the
**allocentric prediction** is the target itself. The rate at which the two agree,
and the directions in which one cup hides another, follow from the parameters
alone (:attr:`ThreeCupsScene.egocentric_rate`,
:meth:`ThreeCupsScene.occlusion_directions`).

Angles in view use the camera's bearing convention
(:class:`mentaltrack.dynamics.RobotModel`): from the optical axis, positive to the
right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import PAN, PX, PY, THETA, TURRET, RobotModel, RobotParams, wrap_angle
from mentaltrack.dynamics._validation import (
    check_finite_scalar,
    check_int,
    check_nonnegative,
    check_positive,
)

__all__ = ["ThreeCupsScene", "CUP_LABELS"]

CUP_LABELS: tuple[str, ...] = ("A", "B", "C")


@dataclass(frozen=True)
class ThreeCupsScene:
    """The table of three identical cups and the circle of test locations.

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
        World direction of cup 0 from the centre, rad. Cups 1 and 2 follow
        counter-clockwise at 120 deg steps.
    start_angle : float
        World direction of location 0 from the centre, rad.
    target : int
        Index of the cup that hides the object (labelled once, at location 0).

    Notes
    -----
    The defaults put the start at ``(0, -circle_radius)`` looking north and cup 0
    (A, the target) back-left, cup 1 (B) in front and cup 2 (C) back-right: the
    target is the *leftmost* cup from the start, as in the paper's figure 6.
    """

    side: float = 0.5
    cup_radius: float = 0.04
    cup_height: float = 0.8
    circle_radius: float = 1.5
    n_locations: int = 20
    orientation: float = math.radians(150.0)
    start_angle: float = -math.pi / 2
    target: int = 0

    def __post_init__(self) -> None:
        side = check_positive("side", self.side)
        rc = check_nonnegative("cup_radius", self.cup_radius)
        if 2 * rc >= side:
            raise ValueError(
                f"cup_radius must be < side / 2 = {side / 2:g} (cups may not touch), got {rc!r}"
            )
        check_finite_scalar("cup_height", self.cup_height)
        radius = check_positive("circle_radius", self.circle_radius)
        rho = side / math.sqrt(3.0)
        if radius <= rho + rc:
            raise ValueError(
                f"circle_radius must exceed the cups' circumradius + cup_radius = {rho + rc:g} m,"
                f" got {radius!r}"
            )
        check_int("n_locations", self.n_locations, minimum=3)
        check_finite_scalar("orientation", self.orientation)
        check_finite_scalar("start_angle", self.start_angle)
        t = check_int("target", self.target)
        if not 0 <= t < 3:
            raise ValueError(f"target must be 0, 1 or 2, got {t}")

    # --------------------------------------------------------- geometry
    @property
    def cups(self) -> np.ndarray:
        """Cup centres, shape (3, 2), m."""
        rho = self.side / math.sqrt(3.0)
        ang = self.orientation + 2.0 * math.pi * np.arange(3) / 3.0
        return rho * np.stack([np.cos(ang), np.sin(ang)], axis=-1)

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
        """World direction of the gaze at rest at each location (towards the centre), shape (n,), rad."""
        return wrap_angle(self.location_angles + math.pi)

    def view_angles(self, points: Any = None, facing: Any = None) -> np.ndarray:
        """Angle of each cup from a viewing direction, positive to the right.

        Parameters
        ----------
        points : array_like, shape (..., 2), optional
            Viewpoints, m. Defaults to :attr:`locations`.
        facing : array_like, shape (...), optional
            Viewing directions, rad. Defaults to :attr:`facing`.

        Returns
        -------
        numpy.ndarray, shape (..., 3)
            ``wrap(facing - atan2(cup - point))``, rad.
        """
        p = self.locations if points is None else np.asarray(points, dtype=float)
        fa = self.facing if facing is None else np.asarray(facing, dtype=float)
        d = self.cups - p[..., None, :]
        return wrap_angle(fa[..., None] - np.arctan2(d[..., 1], d[..., 0]))

    def cup_ranges(self, points: Any = None) -> np.ndarray:
        """Distance from each viewpoint to each cup centre, shape (..., 3), m.

        Parameters
        ----------
        points : array_like, shape (..., 2), optional
            Viewpoints, m. Defaults to :attr:`locations`.
        """
        p = self.locations if points is None else np.asarray(points, dtype=float)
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
            Viewpoints, m. Defaults to :attr:`locations`.
        """
        p = self.locations if points is None else np.asarray(points, dtype=float)
        d = self.cups - p[..., None, :]
        ang = np.arctan2(d[..., 1], d[..., 0])
        half = np.arcsin(np.clip(self.cup_radius / np.linalg.norm(d, axis=-1), 0.0, 1.0))
        hit = np.zeros(p.shape[:-1], dtype=bool)
        for i, j in ((0, 1), (0, 2), (1, 2)):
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
            locations: the paper's "crossovers" (6 for a triangle inside the circle).
        """
        c = self.cups
        out = []
        for i, j in ((0, 1), (0, 2), (1, 2)):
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
        omega = 2.0 * math.pi / self.n_locations / (n * dt)
        v = omega * self.circle_radius
        if params is not None and (v >= params.v_max or omega >= params.omega_max):
            raise ValueError(
                f"steps_per_location={n} with dt={dt:g} needs v={v:.3g} m/s and omega={omega:.3g}"
                f" rad/s, beyond the limits v_max={params.v_max:g}, omega_max={params.omega_max:g}"
            )
        return np.tile([v, omega], (self.n_locations * n, 1))
