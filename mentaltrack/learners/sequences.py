"""The robot's own stream as sequences: what the memory models learn from.

The one-step learners of :mod:`mentaltrack.learners.training` learn from pairs
of consecutive frames. The memory models -- the forward model trained on
multi-step rollouts of itself (:mod:`mentaltrack.learners.rollout`) and the
Elman network (:mod:`mentaltrack.learners.elman`) -- learn from *stretches*
of the stream: what the robot saw (the bearings of the cups in view and the
visibility mask), the efference copy and the gaze command, step after step.

:class:`Sequences` holds that stream for a batch of runs, from the online
loop's :class:`~mentaltrack.learners.online.Stream` (the robot's own
behaviour, :meth:`Sequences.from_stream`) or from recorded scripted
experience (:meth:`Sequences.from_experience`), and draws windows of
consecutive steps that do not cross the start of an episode
(:meth:`Sequences.windows`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mentaltrack.dynamics._validation import check_array, check_int

__all__ = ["Sequences"]


def _frozen(a: Any, dtype: Any) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Sequences:
    """The stream of ``R`` runs, ``N`` rows each, cut into stretches by ``link``.

    Row ``n`` is the frame ``y[n]`` the robot had before step ``n`` and the
    commands of that step; when ``link[n]`` is true, row ``n + 1`` is the frame
    that step produced (the same episode).

    Parameters
    ----------
    bearing : array_like, shape (R, N, m)
        Labelled bearings ``y[n]`` of the cups, rad (a cup not seen: any
        finite value, masked by ``visible``).
    visible : array_like of bool, shape (R, N, m)
        Which cups were seen in that frame (the visibility mask).
    efference_copy : array_like, shape (R, N, 2)
        The networks' locomotion input ``u_m[n] = (v, omega)`` of step ``n``,
        m/s and rad/s (zeros when the robot was carried).
    gaze_rate : array_like, shape (R, N)
        The gaze command ``u_v[n]`` executed at step ``n``, rad/s.
    link : array_like of bool, shape (N,)
        Whether row ``n + 1`` follows row ``n`` in the same episode (the last
        row's is false).

    Notes
    -----
    Every run of a batch has the same rows (the online loop and the scripted
    experience step all runs together), so ``link`` is shared.
    """

    bearing: Any
    visible: Any
    efference_copy: Any
    gaze_rate: Any
    link: Any

    def __post_init__(self) -> None:
        b = check_array("bearing", self.bearing, ndim=3)
        r, n, m = b.shape
        if r < 1 or n < 2 or m < 1:
            raise ValueError(f"bearing must have shape (R, N, m) with R, m >= 1 and N >= 2, got "
                             f"{b.shape}")
        vis = np.asarray(self.visible)
        if vis.shape != (r, n, m) or vis.dtype != np.bool_:
            raise ValueError(f"visible must be a bool array of shape {(r, n, m)}, got "
                             f"{vis.dtype} {vis.shape}")
        u = check_array("efference_copy", self.efference_copy, ndim=3)
        if u.shape != (r, n, 2):
            raise ValueError(f"efference_copy must have shape {(r, n, 2)}, got {u.shape}")
        g = check_array("gaze_rate", self.gaze_rate, ndim=2)
        if g.shape != (r, n):
            raise ValueError(f"gaze_rate must have shape {(r, n)}, got {g.shape}")
        link = np.asarray(self.link)
        if link.shape != (n,) or link.dtype != np.bool_:
            raise ValueError(f"link must be a bool array of shape ({n},), got {link.dtype} "
                             f"{link.shape}")
        if link[-1]:
            raise ValueError("link must be false at the last row (no frame follows it)")
        object.__setattr__(self, "bearing", _frozen(b, float))
        object.__setattr__(self, "visible", _frozen(vis, bool))
        object.__setattr__(self, "efference_copy", _frozen(u, float))
        object.__setattr__(self, "gaze_rate", _frozen(g, float))
        object.__setattr__(self, "link", _frozen(link, bool))

    @property
    def n_runs(self) -> int:
        """Number of runs ``R``."""
        return int(self.bearing.shape[0])

    @property
    def n_rows(self) -> int:
        """Rows ``N`` per run."""
        return int(self.bearing.shape[1])

    @property
    def n_cups(self) -> int:
        """Number of cups ``m``."""
        return int(self.bearing.shape[2])

    # ------------------------------------------------------------ sources
    @classmethod
    def from_stream(cls, stream: Any) -> Sequences:
        """The stream recorded by the online loop (:meth:`OnlineLearning.record`).

        Parameters
        ----------
        stream : Stream
            Rows of the robot's frames and commands; a row whose ``restart``
            is set ends its episode (the next row is a new episode's labelled
            first frame).

        Returns
        -------
        Sequences
            ``link[n] = not restart[n]`` (and false at the last row).
        """
        from mentaltrack.learners.online import Stream

        if not isinstance(stream, Stream):
            raise TypeError(f"stream must be a Stream, got {type(stream).__name__}")
        link = ~np.asarray(stream.restart, dtype=bool)
        if link.size:
            link[-1] = False
        return cls(stream.bearing, stream.visible, stream.efference_copy, stream.gaze_rate,
                   link)

    @classmethod
    def from_experience(cls, experience: Any) -> Sequences:
        """Recorded scripted experience (:func:`~mentaltrack.learners.generate_experience`).

        Parameters
        ----------
        experience : Experience
            ``R`` runs of ``E`` episodes of ``T`` steps.

        Returns
        -------
        Sequences
            The episodes one after the other, ``E (T + 1)`` rows per run; the
            locomotion input is the command when the run's locomotion is
            self-produced, zeros otherwise (what the networks receive); the
            last frame of each episode has no command (zeros) and no link.
        """
        from mentaltrack.learners.experience import Experience

        if not isinstance(experience, Experience):
            raise TypeError(f"experience must be an Experience, got "
                            f"{type(experience).__name__}")
        r, e, t1, m = experience.bearings.shape
        own = np.array([a.self_locomotion for a in experience.abilities], dtype=float)
        u_m = np.zeros((r, e, t1, 2))
        u_m[:, :, :-1] = experience.locomotion * own[:, None, None, None]
        u_v = np.zeros((r, e, t1))
        u_v[:, :, :-1] = experience.gaze_rate
        link = np.ones((e, t1), dtype=bool)
        link[:, -1] = False
        return cls(experience.bearings.reshape(r, e * t1, m),
                   experience.visible.reshape(r, e * t1, m), u_m.reshape(r, e * t1, 2),
                   u_v.reshape(r, e * t1), link.reshape(-1))

    # ------------------------------------------------------------ windows
    def starts(self, length: int) -> np.ndarray:
        """The rows from which ``length`` steps stay in one episode.

        Parameters
        ----------
        length : int
            Steps of a window (>= 1): rows ``n .. n + length`` (``length + 1``
            frames) must be linked.

        Returns
        -------
        numpy.ndarray of int, shape (n_windows,)
            Every row ``n`` with ``link[n : n + length]`` all true.
        """
        k = check_int("length", length, minimum=1)
        if k >= self.n_rows:
            return np.zeros(0, dtype=np.int64)
        run = np.concatenate([[0], np.cumsum(self.link.astype(np.int64))])
        n = np.arange(self.n_rows - k)
        return n[run[n + k] - run[n] == k]

    def windows(self, starts: Any, length: int) -> dict[str, np.ndarray]:
        """Windows of ``length`` steps of every run, from given first rows.

        Parameters
        ----------
        starts : array_like of int, shape (R, B)
            First row of each window, per run (from :meth:`starts`).
        length : int
            Steps per window (>= 1).

        Returns
        -------
        dict of str to numpy.ndarray
            ``bearing`` and ``visible`` (R, B, length + 1, m): the frames
            ``y[n .. n + length]``; ``efference_copy`` (R, B, length, 2) and
            ``gaze_rate`` (R, B, length): the commands of steps ``n .. n +
            length - 1``.
        """
        k = check_int("length", length, minimum=1)
        idx = np.asarray(starts)
        if idx.ndim != 2 or idx.shape[0] != self.n_runs or not np.issubdtype(idx.dtype,
                                                                              np.integer):
            raise ValueError(f"starts must be an integer array of shape ({self.n_runs}, B), got "
                             f"{idx.dtype} {idx.shape}")
        ok = self.starts(k)
        if not np.isin(idx, ok).all():
            raise ValueError(f"starts must be rows whose {k} steps stay in one episode "
                             f"(Sequences.starts({k}))")
        rows = np.arange(self.n_runs)[:, None, None]
        frames = idx[..., None] + np.arange(k + 1)
        steps = frames[..., :-1]
        return {"bearing": self.bearing[rows, frames], "visible": self.visible[rows, frames],
                "efference_copy": self.efference_copy[rows, steps],
                "gaze_rate": self.gaze_rate[rows, steps]}
