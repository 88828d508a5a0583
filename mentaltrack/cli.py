"""The ``mentaltrack`` command line.

``mentaltrack reproduce --out DIR [--runs N] [--seed S] [--trackers learned,ekf,mpc,still]
[--learning online|scripted] [--preset paper|library] [--quick] [--scene FILE]`` runs the
paper's three-cups experiment end to end (or the same experiment on the cups of a JSON
scene file) and writes ``DIR/summary.json``,
``DIR/choices.csv``, ``DIR/figure5.png``, ``DIR/figure6.png``, ``DIR/figure7.png``
and ``DIR/trackers.png``; finished runs are kept in ``DIR/runs/`` and a rerun
skips them. ``mentaltrack variants --out DIR`` runs the beyond-the-paper
experiments (curriculum, active/passive locomotion with and without vision, a
landmark cup). ``mentaltrack develop --out DIR [--runs N] [--seed S] [--conditions
NAMES] [--preset paper|library] [--quick]`` measures development over experience:
the learned tracker's test at checkpoints during learning, per training
condition, and writes ``DIR/development.json``, ``DIR/development.csv``,
``DIR/development.png`` and ``DIR/conditions.png``; finished (condition, run)
units are kept in ``DIR/development/``.
``mentaltrack occlusion --out DIR [--loops 1,2,3,5]`` drives
blind trips of several loops in stage 3 for every tracker, the learned memories
(``learned-rollout``, ``elman``, ``elman-full``) against the EKF's information
bound, and writes ``DIR/occlusion.json``, ``DIR/occlusion.csv`` and
``DIR/occlusion.png`` (resumable like ``reproduce``).

Bad arguments -- a tracker, a number, an output folder that is a file, a sweep
too large for this machine's memory or disk -- give a one-line error on stderr
and exit code 2, before any work and without writing anything; so does an
output folder another ``mentaltrack`` process is using (its lock is held). A
damaged file of the folder is recomputed with one warning line naming it. This
module imports nothing heavy at its top, so ``mentaltrack --help`` is instant.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator, Sequence

# (not `from typing import TYPE_CHECKING`: typing alone would add some 10 ms to
# `mentaltrack --help`; type checkers take any TYPE_CHECKING name as true)
TYPE_CHECKING = False
if TYPE_CHECKING:  # for the annotations only: the commands import these on use
    from typing import Any, NoReturn

    from mentaltrack.tasks.config import ExperimentConfig
    from mentaltrack.tasks.development import DevelopmentResult
    from mentaltrack.tasks.occlusion import OcclusionResult
    from mentaltrack.tasks.results import ExperimentResult
    from mentaltrack.tasks.scene import Scene

__all__ = ["main", "build_parser"]

# joblib's "multiprocessing" and "ray" backends refuse the sweep's unordered result
# generator (joblib.Parallel(return_as="generator_unordered")): not offered.
_BACKENDS = ("loky", "threading", "dask")
_DEFAULT_TRACKERS = "learned,ekf,mpc,still"  # kept equal to config.TRACKER_NAMES (a test checks)
# kept equal to occlusion.OCCLUSION_TRACKERS and DEFAULT_LOOPS (a test checks)
_OCCLUSION_TRACKERS = "learned,learned-rollout,elman,elman-full,ekf,mpc,still"
_OCCLUSION_LOOPS = "1,2,3,5"
_QUICK_LOOPS = "1,2"  # the smoke run's
_LEARNING = ("online", "scripted")  # kept equal to config.LEARNING_LOOPS (a test checks)
_PRESETS = ("paper", "library")  # kept equal to config.PRESET_NAMES (a test checks)
# kept equal to development.DEVELOPMENT_CONDITIONS (a test checks)
_CONDITIONS = ("active-tracking", "active-still", "passive-tracking", "passive-still", "gradual",
               "staged")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line: ``mentaltrack ...: error: ...``."""

    def error(self, message: str) -> NoReturn:  # noqa: D401 - argparse's hook
        """Print a one-line error and exit with status 2.

        Parameters
        ----------
        message : str
            The error.
        """
        self.exit(2, f"{self.prog}: error: {message}\n")


class _UsageError(Exception):
    """A bad argument found after parsing (reported like argparse's errors)."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mentaltrack``.

    Returns
    -------
    argparse.ArgumentParser
        With the subcommands ``reproduce``, ``variants``, ``develop`` and ``occlusion``.
    """
    parser = _Parser(
        prog="mentaltrack",
        description="Mental tracking (Hiraki, Sashima & Phillips): the three-cups experiment "
        "with learned, EKF and MPC trackers.",
    )
    from mentaltrack import __version__

    parser.add_argument("--version", action="version", version=f"mentaltrack {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def common(p: argparse.ArgumentParser, runs_default: str,
               trackers: str = _DEFAULT_TRACKERS,
               also: str = "servo, ukf, learned-rollout, elman, elman-full") -> None:
        p.add_argument("--out", required=True, metavar="DIR", help="output folder")
        p.add_argument("--runs", type=int, default=None, metavar="N",
                       help=f"runs (seeds) per tracker and stage (default {runs_default})")
        p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default 0)")
        p.add_argument("--trackers", default=trackers, metavar="NAMES",
                       help=f"comma-separated trackers (default {trackers}; also: {also})")
        p.add_argument("--learning", default="online", choices=_LEARNING,
                       help="how the learned tracker learns: online, from its own behaviour "
                       "(default), or scripted, from experience recorded beforehand")
        p.add_argument("--preset", default="paper", choices=_PRESETS,
                       help="the learned tracker's hyperparameters: the paper's plain networks "
                       "(default) or the library's choices")
        p.add_argument("--quick", action="store_true",
                       help="the CI smoke run: 2 runs, short trips, small training budget")
        p.add_argument("--jobs", type=int, default=None, metavar="N",
                       help="parallel jobs (default: all local cores; with --quick, 1: "
                       "the smoke run is too small to pay for starting workers)")
        p.add_argument("--backend", default=None, choices=_BACKENDS,
                       help="joblib backend (default loky; dask needs the "
                       "'distributed' extra)")
        p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="with --backend dask: address of a running Dask scheduler "
                       "(default: start a local cluster)")
        p.add_argument("--scene", default=None, metavar="FILE",
                       help="a JSON file describing the cups, as Scene.to_dict() writes it: "
                       '{"cups": [[x, y], ...], "target": 0, ...} (any number >= 2 of cups, '
                       "m, relative to the centre of the circle of locations); default the "
                       "paper's three cups")
        p.add_argument("--no-progress", dest="progress", action="store_false",
                       help="hide the progress bars")

    rep = sub.add_parser(
        "reproduce",
        help="run the paper's three-cups experiment and write its figures",
        description="Train and test every tracker in stages 1-3 and write summary.json, "
        "choices.csv, figure5.png, figure6.png, figure7.png and trackers.png. Resumable: "
        "finished runs are kept in DIR/runs/ and skipped by a rerun.",
    )
    common(rep, "10")
    var = sub.add_parser(
        "variants",
        help="run the beyond-the-paper experiments (curriculum, locomotion x vision, landmark)",
        description="Curriculum (staged vs all abilities at once), active vs passive "
        "locomotion with and without vision during the move, and a distinctive landmark cup; "
        "writes variants.json and variants.png. Resumable like reproduce.",
    )
    common(var, "10")
    dev = sub.add_parser(
        "develop",
        help="measure development over experience: the test at checkpoints during learning",
        description="Train the learned tracker online under each condition (active or passive "
        "locomotion x tracking or still gaze during training, gradual maturation, the staged "
        "curriculum) and test frozen copies of its networks at log-spaced checkpoints; "
        "writes development.json, development.csv, development.png and conditions.png. "
        "Resumable: finished (condition, run) units are kept in DIR/development/.",
    )
    dev.add_argument("--out", required=True, metavar="DIR", help="output folder")
    dev.add_argument("--runs", type=int, default=None, metavar="N",
                     help="runs (seeds) per condition (default 10; with --quick, 2)")
    dev.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default 0)")
    dev.add_argument("--conditions", default=",".join(_CONDITIONS), metavar="NAMES",
                     help=f"comma-separated conditions (default all: "
                     f"{','.join(_CONDITIONS)})")
    dev.add_argument("--preset", default="paper", choices=_PRESETS,
                     help="the learned tracker's hyperparameters (default paper)")
    dev.add_argument("--quick", action="store_true",
                     help="the CI smoke run: 2 runs, short trips, small training budget")
    dev.add_argument("--jobs", type=int, default=None, metavar="N",
                     help="parallel jobs (default: all local cores; with --quick, 1)")
    dev.add_argument("--backend", default=None, choices=_BACKENDS,
                     help="joblib backend (default loky; dask needs the 'distributed' extra)")
    dev.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="with --backend dask: address of a running Dask scheduler")
    dev.add_argument("--no-progress", dest="progress", action="store_false",
                     help="hide the progress bar")
    occ = sub.add_parser(
        "occlusion",
        help="blind trips of several loops: each tracker's memory against the EKF's bound",
        description="Train the trackers as reproduce does and drive them round the circle "
        "several times without vision (stage 3); writes occlusion.json, occlusion.csv and "
        "occlusion.png: the correct rate and the belief error per loop count, the EKF's "
        "predicted 95% band beside them. Resumable like reproduce.",
    )
    common(occ, "10", _OCCLUSION_TRACKERS, "servo, ukf; the EKF always runs: it gives the band")
    occ.add_argument("--loops", default=None, metavar="K,K,...",
                     help=f"loop counts to score, comma-separated (default {_OCCLUSION_LOOPS}; "
                     f"with --quick {_QUICK_LOOPS}); each trip drives the largest")
    return parser


def _check_common(args: argparse.Namespace) -> None:
    """The checks every command shares: runs, seed, jobs, backend, the output folder."""
    if args.runs is not None and args.runs <= 0:
        raise _UsageError(f"argument --runs: must be >= 1, got {args.runs}")
    if args.seed < 0:
        raise _UsageError(f"argument --seed: must be >= 0, got {args.seed}")
    if args.jobs is not None and args.jobs == 0:
        raise _UsageError("argument --jobs: must be a non-zero integer (-1 for all cores), got 0")
    if args.scheduler is not None and args.backend != "dask":
        raise _UsageError("argument --scheduler: only with --backend dask")
    if args.backend == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise _UsageError(
                "argument --backend: dask needs the 'distributed' extra "
                "(pip install 'mentaltrack[distributed]')"
            ) from None
    if not args.out:
        raise _UsageError("argument --out: must be a folder, got ''")
    _check_writable(args.out)


def _check_develop_args(args: argparse.Namespace) -> dict:
    """Validate ``develop``'s arguments; return its configuration (before any work)."""
    from mentaltrack.tasks.development import DEVELOPMENT_CONDITIONS, DevelopmentConfig

    names = [n.strip() for n in args.conditions.split(",")]
    if not all(names):
        raise _UsageError(f"argument --conditions: empty name in {args.conditions!r}")
    bad = [n for n in names if n not in DEVELOPMENT_CONDITIONS]
    if bad:
        raise _UsageError(f"argument --conditions: unknown condition {bad[0]!r} (choose from "
                          f"{', '.join(DEVELOPMENT_CONDITIONS)})")
    if len(set(names)) != len(names):
        raise _UsageError(f"argument --conditions: repeated name in {args.conditions!r}")
    _check_common(args)
    from mentaltrack.tasks.config import ExperimentConfig

    changes: dict = {"seed": args.seed, "preset": args.preset}
    if args.runs is not None:
        changes["runs"] = args.runs
    try:
        if args.quick:
            config = DevelopmentConfig.quick(base=ExperimentConfig.quick(**changes),
                                             conditions=tuple(names))
        else:
            config = DevelopmentConfig(base=ExperimentConfig(**changes), conditions=tuple(names))
    except (TypeError, ValueError) as exc:
        raise _UsageError(f"bad configuration: {exc}") from None
    from mentaltrack.tasks.development import _check_arguments

    try:
        _check_arguments(config, args.out, args.jobs, args.backend, args.progress)
    except ValueError as exc:
        raise _UsageError(f"argument --runs: {exc}") from None
    return {"config": config}


def _check_args(args: argparse.Namespace) -> dict[str, Any]:
    """Validate the parsed arguments; return what the command needs (no heavy import)."""
    if args.command == "develop":
        return _check_develop_args(args)
    from mentaltrack.tasks.config import TRACKER_NAMES
    from mentaltrack.tasks.registry import EXTRA_TRACKER_NAMES

    names = [n.strip() for n in args.trackers.split(",")]
    known = TRACKER_NAMES + EXTRA_TRACKER_NAMES
    if not all(names):
        raise _UsageError(f"argument --trackers: empty name in {args.trackers!r}")
    bad = [n for n in names if n not in known]
    if bad:
        raise _UsageError(
            f"argument --trackers: unknown tracker {bad[0]!r} (choose from {', '.join(known)})"
        )
    if len(set(names)) != len(names):
        raise _UsageError(f"argument --trackers: repeated name in {args.trackers!r}")
    _check_common(args)
    out = args.out
    checked: dict[str, Any] = {"trackers": tuple(names), "scene": _read_scene(args.scene)}
    if args.command == "occlusion":
        checked["loops"] = _loops(args)
    config = checked["config"] = _config(args, checked)  # the whole configuration, before any work
    from mentaltrack.tasks.experiment import check_resources

    configs = [config]
    if args.command == "variants":
        from mentaltrack.tasks.variants import variant_grid

        configs = [v.config(config) for v in variant_grid(config)]
    try:
        check_resources(configs, out)
    except ValueError as exc:
        raise _UsageError(f"argument --runs: {exc}") from None
    return checked


def _loops(args: argparse.Namespace) -> tuple[int, ...]:
    """The loop counts of ``--loops``, checked."""
    text = args.loops if args.loops is not None else (_QUICK_LOOPS if args.quick
                                                      else _OCCLUSION_LOOPS)
    parts = [t.strip() for t in text.split(",")]
    try:
        loops = [int(t) for t in parts]
    except ValueError:
        raise _UsageError(f"argument --loops: must be whole numbers >= 1 separated by commas, "
                          f"got {text!r}") from None
    if not loops or min(loops) < 1:
        raise _UsageError(f"argument --loops: must be whole numbers >= 1, got {text!r}")
    if len(set(loops)) != len(loops):
        raise _UsageError(f"argument --loops: repeated loop count in {text!r}")
    if max(loops) > 100:
        raise _UsageError(f"argument --loops: at most 100 loops (a trip of 100 loops is "
                          f"50 minutes of blindness), got {max(loops)}")
    return tuple(sorted(loops))


def _read_scene(path: str | None) -> Scene | None:
    """The :class:`~mentaltrack.tasks.Scene` of a JSON file, or None for the default."""
    if path is None:
        return None
    import json

    from mentaltrack.tasks.scene import Scene

    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise _UsageError(f"argument --scene: cannot read {path!r}: {exc.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _UsageError(f"argument --scene: {path!r} is not JSON: {exc}") from None
    try:
        return Scene.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise _UsageError(f"argument --scene: {path!r}: {exc}") from None


def _check_writable(out: str) -> None:
    """Fail unless ``out`` is or can be made a writable folder; create nothing."""
    from mentaltrack.tasks.store import check_output_dir

    try:
        check_output_dir(out, create=False)
    except (ValueError, TypeError) as exc:
        raise _UsageError(f"argument --out: {exc}") from None


def _config(args: argparse.Namespace, checked: dict[str, Any]) -> ExperimentConfig:
    from mentaltrack.tasks.config import ExperimentConfig

    changes: dict = {"seed": args.seed, "trackers": checked["trackers"],
                     "learning": args.learning, "preset": args.preset}
    if checked["scene"] is not None:
        changes["scene"] = checked["scene"]
    if args.runs is not None:
        changes["runs"] = args.runs
    try:
        return ExperimentConfig.quick(**changes) if args.quick else ExperimentConfig(**changes)
    except (TypeError, ValueError) as exc:
        raise _UsageError(f"bad configuration: {exc}") from None


def _backend_context(args: argparse.Namespace) -> contextlib.ExitStack:
    """Start what the chosen backend needs; return a context manager that stops it."""
    stack = contextlib.ExitStack()
    if args.backend == "dask":
        from distributed import Client, LocalCluster

        if args.scheduler:
            client = Client(args.scheduler)
        else:
            workers = args.jobs if args.jobs and args.jobs > 0 else os.cpu_count() or 1
            cluster = stack.enter_context(
                LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None)
            )
            client = Client(cluster)
        stack.enter_context(client)
    return stack


def _report(result: ExperimentResult, out: str) -> str:
    lines = []
    for name, by_stage in result.summaries.items():
        cells = [
            f"stage {k}: correct {s.correct.mean:.0%}, egocentric {s.agree_egocentric.mean:.0%}"
            for k, s in by_stage.items()
        ]
        lines.append(f"  {name:8s} " + "; ".join(cells))
    computed = len(result.computed)
    total = len(result.records)
    head = (f"mentaltrack: wrote {out} ({computed} of {total} runs computed, "
            f"{total - computed} reused)")
    return "\n".join([head, *lines])


def _develop_report(result: DevelopmentResult, out: str) -> str:
    computed = len(result.computed)
    total = len(result.runs)
    lines = [f"mentaltrack: wrote {out} ({computed} of {total} (condition, run) units computed, "
             f"{total - computed} reused)"]
    for name, t in result.trajectories.items():
        tr = t.transition
        when = ("never" if tr is None else
                f"median run at {tr.median} steps ({tr.transitioned} of {tr.runs} runs)")
        lines.append(f"  {name:17s} correct {t.correct[0].mean:.0%} -> {t.correct[-1].mean:.0%};"
                     f" transition: {when}")
    return "\n".join(lines)


def _occlusion_report(result: OcclusionResult, out: str) -> str:
    loops = result.loops
    computed = len(result.computed)
    total = len(result.records)
    lines = [f"mentaltrack: wrote {os.path.join(out, 'occlusion.json')}, occlusion.csv and "
             f"occlusion.png ({computed} of {total} trips computed, {total - computed} reused)"]
    for name, s in result.summaries.items():
        cells = "; ".join(f"{k} loop{'s' if k > 1 else ''}: {r.mean:.0%}"
                          for k, r in zip(loops, s.correct, strict=True))
        lines.append(f"  {name:15s} correct {cells}")
    band = ", ".join(f"{b:.1f}" for b in result.ekf_band)
    lines.append(f"  EKF predicted 95% band of the target's bearing (deg): {band}")
    return "\n".join(lines)


def _run(args: argparse.Namespace, checked: dict[str, Any]) -> int:
    config = checked["config"]
    if args.jobs is None and args.quick and args.backend is None:
        args.jobs = 1
    from mentaltrack.tasks.store import Store

    with Store.open(args.out) as store, _backend_context(args):
        if args.command == "reproduce":
            from mentaltrack.tasks.reproduction import reproduce

            result = reproduce(config, store.root, n_jobs=args.jobs, backend=args.backend,
                               progress=args.progress)
            print(_report(result, args.out))
        elif args.command == "develop":
            from mentaltrack.tasks.development import develop

            dev = develop(config, store.root, n_jobs=args.jobs, backend=args.backend,
                          progress=args.progress)
            print(_develop_report(dev, args.out))
        elif args.command == "occlusion":
            from mentaltrack.tasks.occlusion import occlusion

            occ = occlusion(config, store.root, loops=checked["loops"], n_jobs=args.jobs,
                            backend=args.backend, progress=args.progress)
            print(_occlusion_report(occ, args.out))
        else:
            from mentaltrack.tasks.variants import run_variants, write_variants

            res = run_variants(config, store, n_jobs=args.jobs, backend=args.backend,
                               progress=args.progress)
            write_variants(res, store)
            print(f"mentaltrack: wrote {os.path.join(args.out, 'variants.json')} and "
                  f"variants.png ({len(res.rows)} rows)")
    return 0


def _one_line_warnings(sub: str) -> contextlib.AbstractContextManager[None]:
    """A context in which each warning is printed as one line: ``<sub>: warning: ...``."""
    import warnings

    @contextlib.contextmanager
    def context() -> Iterator[None]:
        with warnings.catch_warnings():
            def show(message: object, category: type, filename: str, lineno: int,
                     file: object = None, line: object = None) -> None:
                text = " ".join(str(message).split())
                print(f"{sub}: warning: {text}", file=sys.stderr)

            warnings.showwarning = show
            yield

    return context()


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mentaltrack`` with the given arguments.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success, 2 for bad arguments or an output folder in
        use by another process, 130 when interrupted.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a parse error (already printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    sub = f"mentaltrack {args.command}"
    try:
        checked = _check_args(args)
    except _UsageError as exc:
        print(f"{sub}: error: {exc}", file=sys.stderr)
        return 2
    from mentaltrack.tasks.store import FolderInUseError

    try:
        with _one_line_warnings(sub):
            return _run(args, checked)
    except FolderInUseError as exc:
        print(f"{sub}: error: argument --out: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        kept = "development" if args.command == "develop" else "runs"
        print(f"{sub}: interrupted; finished runs are kept in "
              f"{os.path.join(args.out, kept)} - rerun the same command to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
