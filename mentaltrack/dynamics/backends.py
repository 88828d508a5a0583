"""Array backends that let the robot model be written once.

The model's equations (:mod:`mentaltrack.dynamics.model`) are written against a
tiny namespace of elementwise operations on *components* (one array per state
or input variable, with any leading batch shape). Each backend supplies those
operations for one array library:

- :class:`NumpyOps` -- ``numpy.ndarray`` of any leading batch shape;
- :class:`CasadiOps` -- CasADi ``SX``/``MX``/``DM`` scalars (one column vector
  per call, no batch axes), for the MPC and for automatic derivatives;
- :class:`TorchOps` -- ``torch.Tensor`` of any leading batch shape,
  differentiable (``torch.where`` branches are made NaN-safe).

Only this module knows which library is in use; the equations never import
NumPy, CasADi or PyTorch themselves.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["NumpyOps", "CasadiOps", "TorchOps", "ops_for"]

#: Below this magnitude of ``a`` the Taylor series of ``sin(a)/a`` (to ``a**8``) and of its
#: derivative (to ``a**7``) are used: their truncation errors (``a**10/39916800`` and
#: ``a**9/3991680``) are below 1e-24 there, while the closed forms would lose digits to
#: cancellation.
SINC_SERIES_BELOW = 1e-2


def _sinc_series(a: Any) -> Any:
    a2 = a * a
    return 1.0 + a2 * (-1.0 / 6.0 + a2 * (1.0 / 120.0 + a2 * (-1.0 / 5040.0 + a2 / 362880.0)))


def _dsinc_series(a: Any) -> Any:
    a2 = a * a
    return a * (-1.0 / 3.0 + a2 * (1.0 / 30.0 + a2 * (-1.0 / 840.0 + a2 / 45360.0)))


class NumpyOps:
    """Elementwise operations on NumPy arrays (any leading batch shape)."""

    name = "numpy"
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    sqrt = staticmethod(np.sqrt)
    atan2 = staticmethod(np.arctan2)

    @staticmethod
    def clip(a: Any, lo: float, hi: float) -> Any:
        """Clip ``a`` elementwise to ``[lo, hi]``.

        Parameters
        ----------
        a : numpy.ndarray
            Values, any shape.
        lo, hi : float
            Bounds (``inf`` allowed).
        """
        return np.clip(a, lo, hi)

    @staticmethod
    def sinc(a: Any) -> Any:
        """``sin(a)/a``, exact and smooth through ``a = 0``.

        Parameters
        ----------
        a : numpy.ndarray
            Arguments, rad, any shape.
        """
        a = np.asarray(a, dtype=float)
        small = np.abs(a) < SINC_SERIES_BELOW
        if small.all():  # the two branches below, without the one not taken
            return np.asarray(_sinc_series(a))
        if not small.any():
            return np.asarray(np.sin(a) / a)
        safe = np.where(small, 1.0, a)
        return np.where(small, _sinc_series(a), np.sin(safe) / safe)

    @staticmethod
    def dsinc(a: Any) -> Any:
        """Derivative of :meth:`sinc`: ``(a cos a - sin a) / a**2``.

        Parameters
        ----------
        a : numpy.ndarray
            Arguments, rad, any shape.
        """
        a = np.asarray(a, dtype=float)
        small = np.abs(a) < SINC_SERIES_BELOW
        safe = np.where(small, 1.0, a)
        return np.where(
            small, _dsinc_series(a), (safe * np.cos(safe) - np.sin(safe)) / (safe * safe)
        )


class CasadiOps:
    """Elementwise operations on CasADi symbols or numbers (no batch axes)."""

    name = "casadi"

    def __init__(self) -> None:
        import casadi

        self._ca = casadi
        self.sin = casadi.sin
        self.cos = casadi.cos
        self.sqrt = casadi.sqrt
        self.atan2 = casadi.atan2

    def clip(self, a: Any, lo: float, hi: float) -> Any:
        """Clip ``a`` elementwise to ``[lo, hi]`` (an infinite bound is not applied).

        Parameters
        ----------
        a : casadi.SX, casadi.MX or casadi.DM
            Values.
        lo, hi : float
            Bounds (``inf`` allowed).
        """
        ca = self._ca
        if math.isinf(lo) and math.isinf(hi):
            return a
        if math.isinf(lo):
            return ca.fmin(a, hi)
        if math.isinf(hi):
            return ca.fmax(a, lo)
        return ca.fmin(ca.fmax(a, lo), hi)

    def sinc(self, a: Any) -> Any:
        """``sin(a)/a``, exact and smooth through ``a = 0`` (casadi.SX, casadi.MX or casadi.DM).

        Parameters
        ----------
        a : casadi.SX, casadi.MX or casadi.DM
            Arguments, rad.
        """
        ca = self._ca
        small = ca.fabs(a) < SINC_SERIES_BELOW
        safe = ca.if_else(small, 1.0, a)
        return ca.if_else(small, _sinc_series(a), ca.sin(safe) / safe)


class TorchOps:
    """Elementwise operations on PyTorch tensors (differentiable)."""

    name = "torch"

    def __init__(self) -> None:
        import torch

        self._torch = torch
        self.sin = torch.sin
        self.cos = torch.cos
        self.sqrt = torch.sqrt
        self.atan2 = torch.atan2

    def clip(self, a: Any, lo: float, hi: float) -> Any:
        """Clip ``a`` elementwise to ``[lo, hi]`` (an infinite bound is not applied).

        Parameters
        ----------
        a : torch.Tensor
            Values.
        lo, hi : float
            Bounds (``inf`` allowed).
        """
        if math.isinf(lo) and math.isinf(hi):
            return a
        return self._torch.clamp(
            a, min=None if math.isinf(lo) else lo, max=None if math.isinf(hi) else hi
        )

    def sinc(self, a: Any) -> Any:
        """``sin(a)/a``, exact and smooth through ``a = 0`` (torch.Tensor).

        Parameters
        ----------
        a : torch.Tensor
            Arguments, rad.
        """
        torch = self._torch
        small = a.abs() < SINC_SERIES_BELOW
        # ``safe`` keeps the unused branch finite so its gradient is not NaN.
        safe = torch.where(small, torch.ones_like(a), a)
        return torch.where(small, _sinc_series(a), torch.sin(safe) / safe)


_NUMPY = NumpyOps()
_CASADI: CasadiOps | None = None
_TORCH: TorchOps | None = None


def ops_for(a: Any) -> NumpyOps | CasadiOps | TorchOps:
    """Return the backend that handles array ``a``.

    Parameters
    ----------
    a : numpy.ndarray, casadi.SX, casadi.MX, casadi.DM or torch.Tensor
        Any array whose library the model should be evaluated in.

    Returns
    -------
    NumpyOps or CasadiOps or TorchOps
        The backend; CasADi and PyTorch are imported only when first needed.
    """
    global _CASADI, _TORCH
    module = type(a).__module__
    if module.startswith("casadi"):
        if _CASADI is None:
            _CASADI = CasadiOps()
        return _CASADI
    if module.startswith("torch"):
        if _TORCH is None:
            _TORCH = TorchOps()
        return _TORCH
    return _NUMPY
