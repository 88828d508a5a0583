"""Benchmark: data association by an assignment solver against scoring every assignment.

Both sides solve the same problem, timed in the same run with their rounds
interleaved: ``m`` detections (noisy, shuffled) to match to ``m`` predicted
bearings, with the bearing gate and the range gate of a test trip. The
baseline is the first version of :func:`mentaltrack.sensors.associate`: all
``m!`` assignments scored in one vectorised NumPy expression (kept here as the
baseline); the library now scores every assignment itself up to
``ENUMERATED_CUPS = 4`` cups (so ``m = 3, 4`` time two enumerations: the
library's saves importing ``scipy.optimize``, 0.4 s a process) and beyond
solves an optimal linear assignment
(:func:`scipy.optimize.linear_sum_assignment`, polynomial in ``m``). Before
timing, both are checked to give the same output.

The paper's case is ``m = 3`` (three cups), where the baseline is at its best;
at ``m = 10`` the baseline took 7 s and 1.45 GB per call, and at ``m = 11`` it
runs out of memory, so it is timed only up to ``m = 8``.

Run as ``python benchmarks/bench_association.py`` (``--repeat``/``--number``
change the sampling: ``repeat`` interleaved rounds of ``number`` calls each).
"""

from __future__ import annotations

import argparse
import itertools
import math
import timeit

import numpy as np

from mentaltrack.dynamics import wrap_angle
from mentaltrack.sensors import Detections, LabelledObservation, associate


def by_enumeration(det: Detections, pred: LabelledObservation, gate: float,
                   range_gate: float) -> LabelledObservation:
    """The baseline: every permutation scored (the first version's code)."""
    pb = pred.bearing
    m = pb.shape[-1]
    perms = np.array(list(itertools.permutations(range(m))))
    err2 = wrap_angle(det.bearing[..., perms] - pb[..., None, :]) ** 2
    pr = pred.range[..., None, :]
    far = (pr > 0) & (np.abs(det.range[..., perms] - pr) > range_gate)
    err2 = np.where(far, np.inf, err2)
    cost = np.where(det.valid[..., perms], np.minimum(err2, gate * gate), gate * gate).sum(-1)
    choice = perms[np.argmin(cost, axis=-1)]
    b, r, e, ok = (np.take_along_axis(a, choice, axis=-1)
                   for a in (det.bearing, det.range, det.elevation, det.valid))
    ok = ok & (wrap_angle(b - pb) ** 2 < gate * gate)
    ok = ok & ~((pred.range > 0) & (np.abs(r - pred.range) > range_gate))
    return LabelledObservation(np.where(ok, b, pb), np.where(ok, r, pred.range),
                               np.where(ok, e, pred.elevation), ok)


def problem(m: int, rng: np.random.Generator) -> tuple[Detections, LabelledObservation]:
    pb = np.linspace(-0.4, 0.4, m) + rng.normal(0, 0.01, m)
    pr = rng.uniform(1.0, 2.0, m)
    perm = rng.permutation(m)
    det = Detections(np.sort(pb[perm] + rng.normal(0, 0.005, m)),
                     pr[perm] + rng.normal(0, 0.01, m), np.zeros(m), np.ones(m, dtype=bool))
    return det, LabelledObservation(pb, pr, np.zeros(m), np.ones(m, dtype=bool))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--number", type=int, default=200)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    gate, range_gate = math.radians(8.0), 0.25
    print(f"{'m':>3} {'solver':>12} {'every assignment':>17} {'ratio':>7}")
    for m in (3, 4, 5, 6, 7, 8):
        det, pred = problem(m, rng)
        a, b = associate(det, pred, gate=gate, range_gate=range_gate), by_enumeration(
            det, pred, gate, range_gate)
        assert all(np.array_equal(getattr(a, k), getattr(b, k))
                   for k in ("bearing", "range", "elevation", "visible"))
        number = max(1, args.number // math.factorial(max(m - 4, 1)))
        ours, base = [], []
        for _ in range(args.repeat):  # interleaved rounds
            ours.append(timeit.timeit(lambda det=det, pred=pred: associate(
                det, pred, gate=gate, range_gate=range_gate), number=number) / number)
            base.append(timeit.timeit(
                lambda det=det, pred=pred: by_enumeration(det, pred, gate, range_gate),
                number=number) / number)
        o, b_ = min(ours), min(base)
        print(f"{m:>3} {o * 1e6:>9.1f} us {b_ * 1e6:>14.1f} us {o / b_:>7.2f}")
    print("ratio: solver / every assignment (best round of each); below 1 the solver is faster")


if __name__ == "__main__":
    main()
