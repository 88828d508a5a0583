"""Benchmark: reading a results folder back, against a resumed sweep on it.

A folder of the default size (10 runs, stages 1-3, four trackers: 120 records
of 20 locations; two stand-in trackers and a stand-in learner from
``tests/test_experiment.py`` plus the library's EKF, so that making it takes
seconds) is written by ``reproduce`` once. Then, interleaved in rounds:

- the baseline: ``run_experiment(config, out)`` on the complete folder, which
  takes the write lock, reads and checks every record (and the learner's
  models it would need) and scores them -- the cheapest way main had to get
  the result back;
- :meth:`ExperimentResult.load(out) <mentaltrack.tasks.ExperimentResult.load>`,
  which takes the lock shared, checks the manifest and ``summary.json``, reads
  and checks every record, scores them and compares with the summary;
- ``load(out).to_frame()``: the same plus the tidy frame (7 200 rows).

Before timing, the loaded result is checked to equal the swept one. Run as
``python benchmarks/bench_load.py`` (``--repeat`` rounds, median reported).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_experiment import SPECS, small  # noqa: E402

from mentaltrack.tasks import ExperimentResult, reproduce, run_experiment  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="interleaved rounds (default 7)")
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="mentaltrack-bench-load-"))
    cfg = small(runs=10, trackers=("gain", "dr", "still", "ekf"))
    t0 = time.perf_counter()
    made = reproduce(cfg, out, specs=SPECS, n_jobs=1)
    print(f"folder: {len(made.records)} records, written in {time.perf_counter() - t0:.1f} s")
    loaded = ExperimentResult.load(out)
    assert [r.to_json() for r in loaded.records] == [r.to_json() for r in made.records]
    assert loaded.summary_dict()["trackers"] == made.summary_dict()["trackers"]

    cases = {
        "run_experiment on the complete folder (baseline)":
            lambda: run_experiment(cfg, out, specs=SPECS, n_jobs=1),
        "ExperimentResult.load": lambda: ExperimentResult.load(out),
        "ExperimentResult.load(...).to_frame()": lambda: ExperimentResult.load(out).to_frame(),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeat):
        for name, fn in cases.items():
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    base = statistics.median(next(iter(times.values())))
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:50s} {1e3 * med:8.1f} ms median  ({med / base:.2f}x the baseline)")


if __name__ == "__main__":
    main()
