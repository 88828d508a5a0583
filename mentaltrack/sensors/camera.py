"""The stereo camera: detections of identical, unlabelled cups.

A real camera returns what it sees, not what the model knows: the cups are
identical, so it reports an *unordered* set of detections (bearing, range,
elevation), only for cups inside its field of view and not hidden behind a
nearer cup, with measurement noise. Keeping track of which detection is which
cup is the robot's job (:mod:`mentaltrack.sensors.association`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics import TILT, RobotModel, wrap_angle
from mentaltrack.dynamics._validation import (
    check_angle,
    check_angle_std,
    check_array,
    check_interval,
    check_nonnegative,
)

__all__ = ["Camera", "Detections"]


@dataclass(frozen=True)
class Detections:
    """What the camera returns in one frame (fixed-size, padded).

    Attributes
    ----------
    bearing : numpy.ndarray, shape (..., m)
        Bearings of the detections from the optical axis, rad, positive to
        the right; sorted left to right, padding (0) last. Every array is
        checked on construction: finite, of one shape, ``valid`` bool,
        ranges >= 0.
    range : numpy.ndarray, shape (..., m)
        Stereo ranges, m (0 where padded).
    elevation : numpy.ndarray, shape (..., m)
        Elevations above the optical axis, rad (0 where padded).
    valid : numpy.ndarray of bool, shape (..., m)
        Which slots hold a detection.
    """

    bearing: np.ndarray
    range: np.ndarray
    elevation: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        b = check_array("bearing", self.bearing)
        if b.ndim == 0:
            raise ValueError(f"bearing must have shape (..., m), got shape {b.shape}")
        r = check_array("range", self.range)
        e = check_array("elevation", self.elevation)
        valid = np.asarray(self.valid)
        if valid.dtype != np.bool_:
            raise TypeError(f"valid must be a bool array, got dtype {valid.dtype}")
        for name, a in (("range", r), ("elevation", e), ("valid", valid)):
            if a.shape != b.shape:
                raise ValueError(f"{name} must have the shape of bearing {b.shape}, got "
                                 f"shape {a.shape}")
        if (r < 0).any():
            raise ValueError(f"range must be >= 0, got {float(r.min())!r}")
        for name, a in (("bearing", b), ("range", r), ("elevation", e), ("valid", valid)):
            object.__setattr__(self, name, a)

    @property
    def count(self) -> np.ndarray:
        """Number of detections, shape (...)."""
        return self.valid.sum(axis=-1)


@dataclass(frozen=True, eq=False)
class Camera:
    """A pan-tilt stereo camera looking at identical cups.

    Parameters
    ----------
    model : RobotModel
        The robot and its landmarks (the cup centres).
    cup_radius : float
        Radius of every cup, m; sets the angular size used for occlusion.
    field_of_view : float
        Horizontal field of view, rad, in (0, 2 pi). The Sony EVI-D30 at its
        widest is 48.8 deg.
    vertical_field_of_view : float
        Vertical field of view, rad, in (0, pi).
    bearing_noise, elevation_noise : float
        Standard deviations of the angular measurement noise, rad, in [0, 1]
        (a larger value is refused as degrees given by mistake).
    range_noise : float
        Standard deviation of the range noise, m.

    Notes
    -----
    Cup :math:`j` is *visible* when its centre is inside the field of view,
    :math:`|b_j| < \\mathrm{fov}/2` and :math:`|e_j| < \\mathrm{vfov}/2`, and no
    nearer cup :math:`i` overlaps it in view: with angular radii
    :math:`\\alpha_k = \\arcsin(r_{cup}/r_k)`, cup :math:`j` is hidden when
    :math:`r_i < r_j` and :math:`|b_i - b_j| < \\alpha_i + \\alpha_j`.
    """

    model: RobotModel
    cup_radius: float = 0.04
    field_of_view: float = math.radians(48.8)
    vertical_field_of_view: float = math.radians(37.6)
    bearing_noise: float = math.radians(0.2)
    range_noise: float = 0.01
    elevation_noise: float = math.radians(0.2)

    def __post_init__(self) -> None:
        if not isinstance(self.model, RobotModel):
            raise TypeError(f"model must be a RobotModel, got {type(self.model).__name__}")
        check_nonnegative("cup_radius", self.cup_radius)
        for name, high in (("field_of_view", 2 * math.pi), ("vertical_field_of_view", math.pi)):
            check_angle(name, getattr(self, name))  # names degrees given by mistake
            check_interval(name, getattr(self, name), 0.0, high)
        check_angle_std("bearing_noise", self.bearing_noise)
        check_nonnegative("range_noise", self.range_noise)
        check_angle_std("elevation_noise", self.elevation_noise)

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return self.model.n_landmarks

    def visible(self, x: Any) -> np.ndarray:
        """Which cups the camera can see (noise-free geometry).

        Parameters
        ----------
        x : array_like, shape (..., 6)
            Robot state.

        Returns
        -------
        numpy.ndarray of bool, shape (..., m)
            Inside the field of view and not hidden by a nearer cup.
        """
        x = check_array("x", x, last=(6,))
        y = self.model.g(x)
        m = self.n_cups
        b, r, e = y[..., :m], y[..., m : 2 * m], y[..., 2 * m :]
        inside = (np.abs(b) < 0.5 * self.field_of_view) & (
            np.abs(e) < 0.5 * self.vertical_field_of_view
        )
        half = np.arcsin(np.clip(self.cup_radius / np.maximum(r, 1e-12), 0.0, 1.0))
        sep = np.abs(wrap_angle(b[..., :, None] - b[..., None, :]))  # [j, i]
        nearer = r[..., None, :] < r[..., :, None]  # i nearer than j
        overlap = sep < half[..., :, None] + half[..., None, :]
        hidden = (nearer & overlap).any(axis=-1)
        return inside & ~hidden

    def observe(self, x: Any, rng: np.random.Generator) -> Detections:
        """One camera frame: noisy, unlabelled detections of the visible cups.

        Parameters
        ----------
        x : array_like, shape (..., 6)
            Robot state.
        rng : numpy.random.Generator
            Source of the measurement noise (the same seed gives the same frame).

        Returns
        -------
        Detections
            Arrays of shape (..., m), sorted by bearing, padding last.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        x = check_array("x", x, last=(6,))
        m = self.n_cups
        y = self.model.g(x)
        vis = self.visible(x)
        noise = rng.standard_normal(y.shape)
        b = wrap_angle(y[..., :m] + self.bearing_noise * noise[..., :m])
        r = np.maximum(y[..., m : 2 * m] + self.range_noise * noise[..., m : 2 * m], 0.0)
        e = y[..., 2 * m :] + self.elevation_noise * noise[..., 2 * m :]
        order = np.argsort(np.where(vis, b, np.inf), axis=-1, kind="stable")
        take = lambda a: np.take_along_axis(a, order, axis=-1)  # noqa: E731
        valid = take(vis)
        zero = np.zeros_like(b)
        return Detections(
            bearing=np.where(valid, take(b), zero),
            range=np.where(valid, take(r), zero),
            elevation=np.where(valid, take(e), zero),
            valid=valid,
        )

    def tilt_to_level(self, x: Any) -> np.ndarray:
        """Tilt angle that puts the cups' rims at the image's vertical centre, shape (...), rad.

        Parameters
        ----------
        x : array_like, shape (..., 6)
            Robot state.
        """
        x = check_array("x", x, last=(6,))
        m = self.n_cups
        e = self.model.g(x)[..., 2 * m :] + x[..., TILT, None]
        return e.mean(axis=-1)


