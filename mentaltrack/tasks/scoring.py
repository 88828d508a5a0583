"""Scoring the three-cups test: the choice at each location and the rates per stage.

The **choice** at a test location is the paper's: the cup nearest the centre of
the *real* field of view once the head has followed the tracker's commands
(smallest ``|bearing|``; the paper's figures 6 and 7). With a distinctive
*landmark* cup (after Acredolo 1979) the same rule is anchored on what the
camera can recognise -- see :func:`choose`.

Each choice is compared with two predictions taken from the scene's geometry:
the **egocentric** one (the cup at the same place in view as the target was at
location 0, :attr:`Scene.egocentric_prediction`) and the
**allocentric** one (the target). :func:`summarise_choices` turns the choices of
many runs into the rates of figure 5 with 95% intervals that account for both
sources of variation -- the runs (seeds) and the locations, each rate being a
table of binary choices (:func:`rate_interval`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_int
from mentaltrack.dynamics.model import wrap_angle

__all__ = [
    "Claim",
    "paper_claims",
    "choose",
    "mean_interval",
    "rate_interval",
    "Rate",
    "StageSummary",
    "summarise_choices",
]




def choose(
    view: Any,
    belief: Any = None,
    *,
    target: int = 0,
    landmark: int | None = None,
    landmark_visible: Any = None,
) -> np.ndarray:
    """The cup chosen at each location.

    Parameters
    ----------
    view : array_like, shape (..., m)
        True bearing of every cup in the real field of view, rad, positive to
        the right (``TripResult.view``).
    belief : array_like, shape (..., m), optional
        The tracker's believed bearings at the same instants, rad; needed only
        with a ``landmark``.
    target : int
        Slot of the target cup (the one the tracker has been keeping centred).
    landmark : int or None
        Slot of the distinctive cup whose identity the camera recognises, or
        ``None`` when all cups look alike (the paper).
    landmark_visible : array_like of bool, shape (...), optional
        Whether the landmark is in view (not hidden, inside the field of view)
        at each instant; defaults to always.

    Returns
    -------
    numpy.ndarray of int, shape (...)
        Index of the chosen cup.

    Notes
    -----
    The robot looks for the target where it expects it in view, at bearing
    :math:`\\beta`, and picks the cup nearest there:

    .. math::  c = \\arg\\min_j |\\operatorname{wrap}(b_j - \\beta)|.

    Without a landmark the tracker has aimed the head at the target, so
    :math:`\\beta = 0`: the paper's rule, the cup nearest the centre of view.
    With a landmark :math:`L` in view, its real bearing :math:`b_L` is known by
    its appearance and the belief gives where the target lies *relative to it*,
    so :math:`\\beta = b_L - (\\hat b_L - \\hat b_T)`: the belief is re-anchored
    on the landmark (a rotation error of the belief cancels; if the landmark
    is the target, it is always chosen). A landmark out of view gives no anchor
    and the rule falls back to :math:`\\beta = 0`.
    """
    v = check_array("view", view)
    if v.ndim < 1:
        raise ValueError(f"view must have shape (..., m), got shape {v.shape}")
    m = v.shape[-1]
    t = check_int("target", target)
    if not 0 <= t < m:
        raise ValueError(f"target must be in [0, {m}), got {t}")
    aim = np.zeros(v.shape[:-1])
    if landmark is not None:
        lm = check_int("landmark", landmark)
        if not 0 <= lm < m:
            raise ValueError(f"landmark must be None or in [0, {m}), got {lm}")
        if belief is None:
            raise ValueError("belief is required with a landmark, got belief=None")
        b = check_array("belief", belief)
        if b.shape != v.shape:
            raise ValueError(f"belief must have the shape of view {v.shape}, got shape {b.shape}")
        if landmark_visible is None:
            seen = np.ones(v.shape[:-1], dtype=bool)
        else:
            seen = np.asarray(landmark_visible)
            if seen.dtype != bool or seen.shape != v.shape[:-1]:
                raise ValueError(
                    f"landmark_visible must be a bool array of shape {v.shape[:-1]}, got "
                    f"{seen.dtype} array of shape {seen.shape}"
                )
        anchored = v[..., lm] - wrap_angle(b[..., lm] - b[..., t])
        aim = np.where(seen, anchored, 0.0)
    d = v - aim[..., None]
    d = np.where(np.abs(d) > math.pi, wrap_angle(d), d)  # bearings in range are left exact
    return np.argmin(np.abs(d), axis=-1)


@dataclass(frozen=True)
class Rate:
    """A rate over runs with its 95% interval.

    Attributes
    ----------
    mean : float
        Mean over runs of the per-run rate, in [0, 1].
    low, high : float
        Ends of the 95% interval, in [0, 1] (see :func:`rate_interval`).
    """

    mean: float
    low: float
    high: float

    def to_dict(self) -> dict:
        """``{"mean": ..., "ci95": [low, high]}`` (JSON-ready).

        Returns
        -------
        dict
        """
        return {"mean": self.mean, "ci95": [self.low, self.high]}


def mean_interval(per_run: Any) -> Rate:
    """Mean of per-run rates with a two-sided 95% Student-t interval.

    Parameters
    ----------
    per_run : array_like, shape (runs,)
        One rate in [0, 1] per run (at least one).

    Returns
    -------
    Rate

    Notes
    -----
    With :math:`n` runs of mean :math:`\\bar p` and standard deviation
    :math:`s` (``ddof=1``), the interval is
    :math:`\\bar p \\pm t_{0.975,\\,n-1}\\, s/\\sqrt n`, clipped to [0, 1]: it is
    an interval for the expected rate of a run, treating runs (seeds) as the
    independent replicates, as the paper's "average over 10 runs". With one
    run there is no spread to measure and the interval is the whole [0, 1].
    """
    p = check_array("per_run", per_run, ndim=1)
    if p.size == 0:
        raise ValueError("per_run must hold at least one rate, got an empty array")
    if (p < 0).any() or (p > 1).any():
        raise ValueError(f"per_run must lie in [0, 1], got min {p.min()!r}, max {p.max()!r}")
    mean = float(p.mean())
    if p.size < 2:
        return Rate(mean, 0.0, 1.0)
    from scipy.special import stdtrit

    half = float(stdtrit(p.size - 1, 0.975)) * float(p.std(ddof=1)) / math.sqrt(p.size)
    return Rate(mean, max(0.0, mean - half), min(1.0, mean + half))


def rate_interval(outcomes: Any) -> Rate:
    """Rate of a runs x locations table of binary choices, with an honest 95% interval.

    Parameters
    ----------
    outcomes : array_like of bool, shape (runs, locations)
        Whether each choice counts (e.g. chose the target), per run and
        location (at least one of each).

    Returns
    -------
    Rate
        ``mean`` the rate pooled over the table (= the mean of the runs'
        rates); ``low``, ``high`` the Wilson score interval with the effective
        number of choices of the table's design (Notes).

    Notes
    -----
    A rate here is the mean of an :math:`R \\times L` table of binary choices
    :math:`x_{rl}` (runs, locations). Both margins vary: runs are seeds, and
    the 20 locations are a sample of the circle. With the two-way random
    model :math:`x_{rl} = \\mu + a_r + b_l + e_{rl}`, the variance of the
    table's mean is :math:`\\sigma_a^2/R + \\sigma_b^2/L + \\sigma_e^2/(RL)`,
    estimated without bias from the mean squares of the two-way analysis of
    variance (rows, columns, residual) as

    .. math::  \\hat V = \\frac{MS_R + MS_L - MS_E}{R L},

    which gives the effective number of independent choices :math:`n_{eff} =
    \\hat p(1 - \\hat p)/\\hat V`, kept in :math:`[1, RL]` (the design effect
    :math:`RL/n_{eff} \\ge 1`). The interval is Wilson's score interval for
    :math:`\\hat p` with :math:`n_{eff}` choices, so it stays inside [0, 1]
    and has non-zero width whatever the data. With independent choices
    :math:`n_{eff} \\approx RL`; when every run makes the same choices,
    :math:`\\hat V = \\hat p(1-\\hat p)/(L-1)` and the locations are the
    independent units (:math:`n_{eff} = L - 1`); when every choice is the
    same (:math:`\\hat p \\in \\{0, 1\\}`) the spread cannot be estimated and
    :math:`n_{eff} = L` (runs that all agree count as one). This replaces
    the Student-t interval over runs (:func:`mean_interval`), which has zero
    width when every run gives the same rate, though each rate rests on 20
    binary choices.
    """
    x = np.asarray(outcomes)
    if x.ndim != 2 or x.size == 0:
        raise ValueError(f"outcomes must be a non-empty array of shape (runs, locations), got "
                         f"shape {x.shape}")
    if x.dtype != bool:
        raise ValueError(f"outcomes must be a bool array, got dtype {x.dtype}")
    x = x.astype(float)
    runs, locs = x.shape
    p = float(x.mean())
    n = runs * locs
    if p * (1.0 - p) == 0.0:
        n_eff = float(locs)
    else:
        row, col = x.mean(axis=1), x.mean(axis=0)
        ms_r = locs * float(((row - p) ** 2).sum()) / (runs - 1) if runs > 1 else 0.0
        ms_l = runs * float(((col - p) ** 2).sum()) / (locs - 1) if locs > 1 else 0.0
        if runs > 1 and locs > 1:
            resid = x - row[:, None] - col[None, :] + p
            ms_e = float((resid**2).sum()) / ((runs - 1) * (locs - 1))
        else:
            ms_e = 0.0
        v = (ms_r + ms_l - ms_e) / n
        n_eff = float(n) if v <= 0.0 else float(np.clip(p * (1.0 - p) / v, 1.0, n))
    z = 1.959963984540054
    z2n = z * z / n_eff
    centre = (p + 0.5 * z2n) / (1.0 + z2n)
    half = z / (1.0 + z2n) * math.sqrt(p * (1.0 - p) / n_eff + z2n / (4.0 * n_eff))
    low = 0.0 if p == 0.0 else max(0.0, centre - half)
    high = 1.0 if p == 1.0 else min(1.0, centre + half)
    return Rate(p, low, high)


@dataclass(frozen=True)
class StageSummary:
    """Rates of one tracker at one stage, over runs and locations.

    Attributes
    ----------
    p : tuple of Rate, length m
        Rate of choosing each cup (A, B, C, ...), over all locations.
    correct : Rate
        Rate of choosing the target, over all locations (``p[target]``).
    agree_egocentric : Rate
        Rate at which the choice is the egocentric prediction, over the
        locations where no cup hides another.
    agree_allocentric : Rate
        Rate at which the choice is the target, over the same locations.
    n_runs : int
        Number of runs.
    n_choices : int
        Number of (location, run) pairs.
    n_scored : int
        Number of non-occluded (location, run) pairs behind the agreements.
    misses : int
        Number of (location, run) pairs where the target was not chosen.
    misses_at_crossovers : int
        How many of those are at locations where one cup hides another.
    """

    p: tuple[Rate, ...]
    correct: Rate
    agree_egocentric: Rate
    agree_allocentric: Rate
    n_runs: int
    n_choices: int
    n_scored: int
    misses: int = 0
    misses_at_crossovers: int = 0

    def to_dict(self, labels: tuple[str, ...] = ("A", "B", "C")) -> dict:
        """The ``summary.json`` entry of one stage.

        Parameters
        ----------
        labels : tuple of str
            Cup labels, one per cup, for the keys ``p_<label>``.

        Returns
        -------
        dict
            ``p_A, p_B, p_C, correct, agree_egocentric, agree_allocentric``
            (means over runs), ``n`` (runs), ``n_choices``, ``n_scored``,
            ``ci95`` (the same names mapped to ``[low, high]``) and ``misses``
            (``{"total", "at_crossovers", "elsewhere"}``: choices of another
            cup than the target, and where).
        """
        if len(labels) != len(self.p):
            raise ValueError(f"labels must have {len(self.p)} entries, got {labels!r}")
        rates = {f"p_{lab}": r for lab, r in zip(labels, self.p, strict=True)}
        rates.update(
            correct=self.correct,
            agree_egocentric=self.agree_egocentric,
            agree_allocentric=self.agree_allocentric,
        )
        out: dict[str, Any] = {k: r.mean for k, r in rates.items()}
        out.update(n=self.n_runs, n_choices=self.n_choices, n_scored=self.n_scored)
        out["ci95"] = {k: [r.low, r.high] for k, r in rates.items()}
        out["misses"] = {"total": self.misses, "at_crossovers": self.misses_at_crossovers,
                         "elsewhere": self.misses - self.misses_at_crossovers}
        return out


def summarise_choices(
    chosen: Any, target: int, egocentric: Any, occluded: Any, *, n_cups: int = 3
) -> StageSummary:
    """Rates of choosing each cup and of agreeing with each prediction.

    Parameters
    ----------
    chosen : array_like of int, shape (runs, n_locations)
        Cup chosen at each location in each run.
    target : int
        Index of the target cup.
    egocentric : array_like of int, shape (n_locations,)
        Egocentric prediction at each location.
    occluded : array_like of bool, shape (n_locations,)
        Whether one cup hides another at each location; those locations are
        left out of the agreement rates (there the choice is a near tie).
    n_cups : int
        Number of cups ``m`` (>= 2): ``p`` has one rate per cup.

    Returns
    -------
    StageSummary

    Notes
    -----
    For run :math:`r`, :math:`p_{r,j}` is the fraction of all locations where
    cup :math:`j` was chosen, and the agreements are fractions of the
    non-occluded locations :math:`K`:
    :math:`e_r = |\\{k \\in K: c_{rk} = \\mathrm{ego}_k\\}|/|K|`, likewise
    :math:`a_r` with the target. Every rate is then the mean over runs -- as
    :math:`K` is the same in every run, the rate pooled over (location, run)
    pairs -- with the 95% interval of :func:`rate_interval` on the table of
    choices, which accounts for the spread over runs and over locations.
    """
    c = np.asarray(chosen)
    if c.ndim != 2 or c.size == 0 or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(
            f"chosen must be a non-empty integer array of shape (runs, n_locations), got "
            f"{c.dtype} array of shape {c.shape}"
        )
    runs, n = c.shape
    t = check_int("target", target)
    ego = np.asarray(egocentric)
    if ego.shape != (n,) or not np.issubdtype(ego.dtype, np.integer):
        raise ValueError(
            f"egocentric must be an integer array of shape ({n},), got shape {ego.shape}"
        )
    occ = np.asarray(occluded)
    if occ.shape != (n,) or occ.dtype != bool:
        raise ValueError(
            f"occluded must be a bool array of shape ({n},), got {occ.dtype} {occ.shape}"
        )
    m = check_int("n_cups", n_cups, minimum=2)
    if c.min() < 0 or c.max() >= m or not 0 <= t < m:
        raise ValueError(f"cup indices must lie in [0, {m}), got chosen in [{c.min()}, {c.max()}], "
                         f"target {t}")
    keep = ~occ
    if not keep.any():
        raise ValueError("occluded must leave at least one location to score, got all True")
    p = tuple(rate_interval(c == j) for j in range(m))
    missed = c != t
    return StageSummary(
        p=p,
        correct=p[t],
        agree_egocentric=rate_interval(c[:, keep] == ego[keep]),
        agree_allocentric=rate_interval(c[:, keep] == t),
        n_runs=runs,
        n_choices=runs * n,
        n_scored=runs * int(keep.sum()),
        misses=int(missed.sum()),
        misses_at_crossovers=int(missed[:, occ].sum()),
    )


@dataclass(frozen=True)
class Claim:
    """One of the paper's findings, made a measurable check on ``summary.json``.

    Attributes
    ----------
    tracker : str
        Tracker checked.
    stage : int
        Stage checked.
    text : str
        What is claimed, e.g. ``"agree_egocentric >= 0.85"``.
    value : float
        The measured value.
    ok : bool
        Whether the claim holds.
    """

    tracker: str
    stage: int
    text: str
    value: float
    ok: bool


def paper_claims(summary: dict) -> tuple[Claim, ...]:
    """Check the paper's result on a ``summary.json`` (as a dict).

    Parameters
    ----------
    summary : dict
        The content of ``summary.json`` (:meth:`ExperimentResult.summary_dict`).

    Returns
    -------
    tuple of Claim
        For every tracker and stage present. Stages 1-2 (no efference copy):
        the choices agree with the egocentric prediction at 85% or more of the
        non-occluded (location, run) pairs, and the correct rate is within 10
        points of the geometry's egocentric rate. Stage 3: the correct rate is
        at least 75% for the learned tracker (the paper: "above chance and
        egocentric levels") and 95% for the others (optimal references).

    Notes
    -----
    The thresholds turn the paper's qualitative statements (its figures 5-7)
    into numbers; they are the project's acceptance criteria, not the
    paper's.
    """
    if not isinstance(summary, dict) or "trackers" not in summary:
        raise TypeError("summary must be the dict of summary.json (with 'trackers'), got "
                        f"{type(summary).__name__}")
    ego = float(summary["egocentric_rate_geometry"])
    out = []
    for name, stages in summary["trackers"].items():
        for key, s in stages.items():
            k = int(key.removeprefix("stage"))
            if k in (1, 2):
                e = float(s["agree_egocentric"])
                out.append(Claim(name, k, "agree_egocentric >= 0.85", e, e >= 0.85))
                c = float(s["correct"])
                out.append(Claim(name, k, f"|correct - {ego:.2f}| <= 0.10", c,
                                 abs(c - ego) <= 0.10 + 1e-12))
            else:
                need = 0.75 if name == "learned" else 0.95
                c = float(s["correct"])
                out.append(Claim(name, k, f"correct >= {need:.2f}", c, c >= need))
    return tuple(out)
