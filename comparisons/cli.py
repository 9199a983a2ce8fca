"""Command line: ``python -m comparisons <subcommand>`` (also installed as ``sedc``).

Subcommands: compare, sweep, ablate, linear-check, dmd-gamma, dmd-order, noise, additions, swing, robustness, jellyfish,
report.
Run ``python -m comparisons <subcommand> --help`` for each one's options.

Every usage error — argparse's own, and every bad value found before the work starts (an
unknown system or method, a bad ``--param``, ``--budget``, ``--seeds`` or ``--tasks-file``, an
output folder that cannot be written, executor options that do not fit, ``--executor ray``
without Ray installed or without a cluster at ``--address``) — prints ``error: ...`` and exits
with code 2. Ctrl-C stops cleanly with exit code 130, after saying what is on disk and how to
resume (on Ray the unfinished tasks are cancelled). A report whose units did not all finish
exits with code 1 after writing the page of the others.

Where the work runs (every subcommand): ``--executor local`` (default: this process, or
``--jobs N`` worker processes, ``--units-at-once N`` for the report) or ``--executor ray``
(`comparisons.executors.RayExecutor`: ``--address auto|HOST:PORT``, by default a local Ray
instance of the CPUs this process may use; ``--cpus-per-task`` and ``--gpus-per-task``, one
CPU and no GPU by default; ``--threads`` torch threads per task, by default the task's CPUs).
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import signal
import sys
import threading
import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import dynamics

from . import experiments, robustness
from . import methods as registry
from .executors import Executor, default_threads, make_executor
from .harness import check_out, compare, markdown_table
from .report import SECTIONS, ReportIncomplete, plan, plan_text, report, stderr_progress

PRESETS = ("smoke", "cpu", "paper")


def _int_at_least(low: int, what: str) -> Any:
    """An argparse type: an int >= ``low`` (0 and negatives are usage errors, never "the default")."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = low - 1
        if value < low:
            raise argparse.ArgumentTypeError(f"expected a {what} integer; got {text!r}")
        return value

    return parse


_positive_int = _int_at_least(1, "positive")
_nonnegative_int = _int_at_least(0, "non-negative")


def _resource(text: str) -> float:
    """An argparse type: a finite number >= 0 (CPUs or GPUs per task; fractions allowed)."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0 such as 1 or 0.5; got {text!r}")
    return value


def _value(text: str) -> Any:
    """``--param``/``--budget`` values: int, then float (finite), then ``true``/``false``, else str."""
    for cast in (int, float):
        try:
            value = cast(text)
        except ValueError:
            continue
        if isinstance(value, float) and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number; got {text!r}")
        return value
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def _param(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--param expects KEY=VALUE; got {text!r}")
    key, value = text.split("=", 1)
    if not key:
        raise argparse.ArgumentTypeError(f"--param expects KEY=VALUE; got {text!r}")
    try:
        return key, _value(value)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"--param {key}: {exc}") from None


def _budget_item(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--budget expects FIELD=VALUE with an SEDCConfig field; got {text!r}")
    key, value = text.split("=", 1)
    try:
        return key, _value(value)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"--budget {key}: {exc}") from None


def _budget(args: argparse.Namespace, executor: Executor) -> dict[str, Any] | None:
    """``--budget`` pairs and ``--device`` as a dict (None when absent), checked by
    `methods.check_budget` (unknown fields, bad values, ``train_steps=0``, a device that is not
    here: ValueError; on Ray a GPU device is checked against the cluster instead,
    `Executor.local_budget`)."""
    pairs = dict(getattr(args, "budget", None) or [])
    device = getattr(args, "device", None)
    if device is not None:
        if pairs.get("device", device) != device:
            raise ValueError(f"--device {device} and --budget device={pairs['device']} disagree; give one of them")
        pairs["device"] = device
    _check_device(args, pairs.get("device"))
    try:
        registry.check_budget(executor.local_budget(pairs), args.preset)
    except ValueError as exc:
        raise ValueError(f"--{exc}") from None
    return pairs or None


def _check_device(args: argparse.Namespace, device: str | None) -> None:
    """On Ray a CUDA device needs GPUs per task, and GPUs per task need a CUDA device."""
    gpus = getattr(args, "gpus_per_task", None) or 0
    if args.executor == "ray" and str(device or "cpu").startswith("cuda") and gpus <= 0:
        raise ValueError("--device cuda on Ray needs --gpus-per-task > 0 (Ray hides the GPUs from tasks that ask for none)")
    if gpus > 0 and not str(device or "cpu").startswith("cuda"):
        raise ValueError(f"--gpus-per-task {gpus:g} without --device cuda: the methods would train on the CPU beside an "
                         "idle GPU")


def _device_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", choices=("cpu", "cuda"), default=None,
                   help="torch device of the diffusion methods (default: the preset's, cpu); the same as "
                        "--budget device=...; on Ray give --gpus-per-task too")


def _budget_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=_budget_item, action="append", default=[], metavar="FIELD=VALUE",
                   help="an SEDCConfig field that replaces the preset's (and the system's own budget of the preset, "
                        "sedc.SYSTEM_BUDGETS) in every diffusion method, except where the "
                        "method fixes it (e.g. --budget gsf_samples=100 --budget train_steps=1500); repeatable")
    _device_arg(p)


def _seeds(args: argparse.Namespace) -> list[int]:
    """``--seeds 0,1,2`` (comma-separated non-negative integers, none repeated) or ``--seed``."""
    if args.seeds is not None:
        if args.seed is not None:
            raise ValueError("give either --seed or --seeds, not both")
        items = [s.strip() for s in args.seeds.split(",")]
        try:
            seeds = [_nonnegative_int(s) for s in items]
        except argparse.ArgumentTypeError:
            raise ValueError(f"--seeds expects comma-separated non-negative integers such as 0,1,2; got {args.seeds!r}") from None
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"--seeds must not repeat a seed; got {args.seeds!r}")
        return seeds
    return [0 if args.seed is None else args.seed]


def _common(p: argparse.ArgumentParser, out: str, resume: str | None = None) -> None:
    p.add_argument("--preset", choices=PRESETS, default="cpu", help="model and budget sizes (default: cpu)")
    p.add_argument("--seed", type=_nonnegative_int, default=None, help="seed of training data, methods and tasks (default 0)")
    p.add_argument("--seeds", default=None, help="comma-separated seeds; results aggregate as mean ± SE across seeds")
    p.add_argument("--tasks", type=_positive_int, default=None, help="number of test tasks (default: smoke 4, cpu/paper 50)")
    p.add_argument("--out", default=out, help=f"output folder (default {out}); checked for writing before any work")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--threads", type=_positive_int, default=None,
                   help="torch CPU threads per process (default: 1 with preset smoke, whose tiny networks run fastest "
                        "on one thread, or with --jobs or --units-at-once > 1; else the CPUs that no other process keeps "
                        "busy at the start, 1 to 4: threads that share a core with a busy process make torch several "
                        "times slower than one thread)")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="worker processes that train and plan the methods side by side, with the results of "
                        "--jobs 1 (default 1; the README's Comparisons section times --jobs 2 on two cores)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the work runs: local (default; this process, or --jobs worker processes) or ray (a Ray "
                        "cluster, see --address; needs the ray extra: pip install \"sedc-toolkit[ray]\"); the numbers "
                        "are the same")
    p.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="with --executor ray: the cluster to use (auto: the one `ray start` started on this machine); "
                        "default: start a local Ray instance of the CPUs this process may use, stopped at the end")
    p.add_argument("--cpus-per-task", type=_resource, default=None, metavar="N",
                   help="with --executor ray: CPUs each task asks for (default 1); --threads defaults to it")
    p.add_argument("--gpus-per-task", type=_resource, default=None, metavar="N",
                   help="with --executor ray and --device cuda: GPUs each task asks for (default 0)")
    if resume:
        p.add_argument("--resume", action="store_true", help=resume)


RESUME_COMPARE = ("continue the run in --out: keep its finished methods (same settings required) and run only the "
                  "missing ones; without --resume a reused --out is first cleared of an earlier run's files")
RESUME_GRID = "resume every row's comparison in --out (see compare --resume)"


def _system_args(p: argparse.ArgumentParser, default: str | None) -> None:
    p.add_argument("--system", default=default, required=default is None, metavar="NAME|MODULE:FACTORY",
                   help=f"system card ({', '.join(dynamics.names())}) or a system of your own, "
                        "package.module:factory (a ControlSystem subclass or a function returning one, importable "
                        "from PYTHONPATH or the current folder; --param values go to it)")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="KEY=VALUE", help="system parameter, e.g. gamma=2")


def build_parser() -> argparse.ArgumentParser:
    """The ``sedc`` argument parser: one subcommand per experiment (``compare``, ``report``, …), each
    with the shared system, budget and executor options."""
    parser = argparse.ArgumentParser(prog="sedc", description="SEDC beside PID, MPC and minimum-energy control on shared physics systems.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("compare", help="train every method on the same data, score all on the same tasks")
    _system_args(p, None)
    p.add_argument("--methods", default="all", help="comma-separated method names, or 'all' (default)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--train-size", type=int, default=None, help="training trajectories (default: 10%% of the paper's size, ≤ 2000 on cpu, 64 on smoke)")
    size.add_argument("--fraction", type=float, default=None, help="training size as a fraction of the paper's size")
    p.add_argument("--tasks-file", default=None, help=".npz with arrays y0 and yf (B, N): evaluate exactly these tasks "
                                                      "(not with --tasks)")
    _common(p, "runs/compare", RESUME_COMPARE)
    _budget_arg(p)

    p = sub.add_parser("sweep", help="sample efficiency: fractions 1, 5, 10, 20, 100 %% of the full size")
    _system_args(p, "kuramoto")
    p.add_argument("--methods", default="sedc", help="comma-separated methods (default sedc)")
    p.add_argument("--fractions", default="0.01,0.05,0.1,0.2,1.0")
    _common(p, "runs/sweep", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("ablate", help="full SEDC against w/o DSD, w/o DMD, w/o GSF at 10 %% and 100 %%")
    _system_args(p, "kuramoto")
    _common(p, "runs/ablate", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("linear-check", help="SEDC and DMD's O1 against the analytic minimum-energy control, per GSF round")
    _system_args(p, "oscillator")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories")
    _common(p, "runs/linear-check")
    _budget_arg(p)

    p = sub.add_parser("dmd-gamma", help="kuramoto γ ∈ {1,2,4}: O1+O2 against O1 only")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories")
    _common(p, "runs/dmd-gamma", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("dmd-order", help="oscillators linear/quadratic/cubic: single U-Net, DMD, O1 only")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories")
    _common(p, "runs/dmd-order", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("noise", help="observation noise σ ∈ {0, 1e-3, 1e-2, 1e-1} on training states")
    _system_args(p, "kuramoto")
    p.add_argument("--methods", default="sedc")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories")
    _common(p, "runs/noise", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("additions", help="sedc-paper, then one of the toolkit's additions at a time up to sedc")
    _system_args(p, "kuramoto")
    p.add_argument("--train-size", type=int, default=None)
    p.add_argument("--no-oracle", action="store_true", help="leave out the true-model optimum (the energy / J* column)")
    _common(p, "runs/additions", RESUME_COMPARE)
    _budget_arg(p)

    p = sub.add_parser("swing", help="39-bus grid recovery after a fault")
    p.add_argument("--methods", default="sedc,decision-diffuser,pid,oracle")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories")
    _common(p, "runs/swing", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("robustness", help="every controller in perturbed plants: process noise, parameter mismatch, an impulse")
    _system_args(p, "kuramoto")
    p.add_argument("--methods", default=",".join(robustness.METHODS),
                   help=f"comma-separated subset of {', '.join(robustness.METHODS)} (default: all of them)")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories (nominal plant)")
    p.add_argument("--noise", default=",".join(map(str, robustness.NOISE)), metavar="S,S,...",
                   help="process-noise levels σ, in units of the data's RMS per-interval state change")
    p.add_argument("--mismatch", default=",".join(map(str, robustness.MISMATCH)), metavar="D,D,...",
                   help="parameter mismatch δ: the plant's parameters are the model's × (1 + δ)")
    p.add_argument("--impulse", default=",".join(map(str, robustness.IMPULSE)), metavar="A,A,...",
                   help="impulse sizes a at step T/2, in units of the data's state standard deviation")
    _common(p, "runs/robustness")
    _budget_arg(p)

    p = sub.add_parser("jellyfish", help="the paper's jellyfish tables: the diffusion methods at 100 %% and 20 %% of the data, "
                                          "and L-BFGS through the solver on a few tasks")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="KEY=VALUE",
                   help="jellyfish card parameter, e.g. n=64")
    p.add_argument("--methods", default=",".join(experiments.JELLYFISH_METHODS), help="methods at 100 %% of the data")
    p.add_argument("--small-methods", default=",".join(experiments.JELLYFISH_SMALL), help="methods at 20 %% ('' for none)")
    p.add_argument("--reference-tasks", type=_nonnegative_int, default=experiments.JELLYFISH_REFERENCE_TASKS,
                   help=f"tasks that gradient-oracle plans (default {experiments.JELLYFISH_REFERENCE_TASKS}; 0 for none)")
    p.add_argument("--train-size", type=_positive_int, default=None, help="training trajectories of the 100 %% row")
    _common(p, "runs/jellyfish", RESUME_GRID)
    _budget_arg(p)

    p = sub.add_parser("report", help="regenerate docs/results: every table beside the paper's numbers")
    p.add_argument("--sections", default=None,
                   help=f"comma-separated subset of {', '.join(SECTIONS)}, or unit names such as main-kuramoto "
                        "(default: every section, or none beside --units)")
    p.add_argument("--units", default="",
                   help="comma-separated unit names, each that unit alone (--units jellyfish runs the jellyfish unit, "
                        "--sections jellyfish its whole section)")
    p.add_argument("--resume", action="store_true",
                   help="keep the units already in --out that ran with the same settings and code version; run the rest")
    p.add_argument("--no-shared-trainings", action="store_true",
                   help="train every model in its own unit (default: units share the trainings they have in common "
                        "through OUT/.trainings/, with the same numbers)")
    p.add_argument("--units-at-once", type=_positive_int, default=1,
                   help="units run side by side, each in a process of its own, longest first (default 1; on two cores "
                        "use 2, with one torch thread each; the README quotes how long the page took; "
                        "with --executor ray every unit is a task and the cluster decides)")
    p.add_argument("--dry-run", action="store_true",
                   help="run nothing and write nothing: list the units this command would run or keep, with their tasks, "
                        "budget and last measured minutes, and the unit-minutes and wall clock they add up to")
    _common(p, "docs/results")
    _device_arg(p)
    return parser


def _progress(args: argparse.Namespace) -> Any:
    return None if args.quiet else stderr_progress


def _tasks_file(system: dynamics.ControlSystem, path: str) -> tuple[np.ndarray, np.ndarray]:
    """The tasks of a ``--tasks-file``: an .npz archive (``np.savez``) with arrays ``y0`` and
    ``yf`` of shape (B, N); ValueError for anything else."""
    if not os.path.exists(path):
        raise ValueError(f"--tasks-file {path}: no such file; expected an .npz archive with arrays y0 and yf (B, {system.state_dim})")
    if os.path.isdir(path) or not zipfile.is_zipfile(path):
        raise ValueError(f"--tasks-file {path} is not an .npz archive; expected one written by "
                         f"numpy.savez(path, y0=..., yf=...) with arrays of shape (B, {system.state_dim})")
    try:
        with np.load(path, allow_pickle=False) as f:
            if "y0" not in f or "yf" not in f:
                raise ValueError(f"--tasks-file {path} must hold arrays 'y0' and 'yf'; it holds {sorted(f.files)}")
            y0, yf = np.asarray(f["y0"], dtype=np.float64), np.asarray(f["yf"], dtype=np.float64)
    except (OSError, zipfile.BadZipFile) as exc:
        raise ValueError(f"--tasks-file {path} cannot be read as an .npz archive ({exc})") from None
    except ValueError as exc:
        if str(exc).startswith("--tasks-file"):
            raise
        raise ValueError(f"--tasks-file {path}: arrays y0 and yf must be numeric, saved without pickling ({exc})") from None
    try:
        system.check_states(y0, "y0")
        system.check_observations(yf, "yf")
    except ValueError as exc:
        raise ValueError(f"--tasks-file {path}: {exc}") from None
    if y0.shape[0] != yf.shape[0]:
        raise ValueError(f"--tasks-file {path}: y0 {y0.shape} and yf {yf.shape} differ in the number of tasks")
    return y0, yf


def _tasks(system: dynamics.ControlSystem, args: argparse.Namespace, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if getattr(args, "tasks_file", None):
        if args.tasks is not None:
            raise ValueError("give either --tasks N or --tasks-file FILE, not both (the file fixes the number of tasks)")
        return _tasks_file(system, args.tasks_file)
    return system.tasks(experiments.TASKS[args.preset] if args.tasks is None else args.tasks, seed=seed)


def cmd_compare(args: argparse.Namespace, argv: Sequence[str], executor: Executor) -> int:
    """``sedc compare``: train every method of ``args.methods`` on one dataset per seed, plan the same
    tasks with each, re-simulate the applied controls in the true system, print the table and
    write it with the controls to ``args.out`` (``results.json``, ``results.md``, ``controls/``).
    Returns 0; a method that fails is a row with its status, not an error."""
    system = dynamics.make(args.system, **dict(args.param))
    seeds = _seeds(args)
    if args.train_size is not None:
        train_size = args.train_size
    elif args.fraction is not None:
        if not 0 < args.fraction <= 1:
            raise ValueError(f"--fraction must lie in (0, 1]; got {args.fraction}")
        train_size = max(2, int(round(args.fraction * getattr(system, "default_train_size", experiments.PAPER_SIZE))))
    else:
        train_size = experiments.default_train_size(system, args.preset)
    names = registry.resolve(args.methods, system)
    y0, yf = _tasks(system, args, seeds[0])
    budget = _budget(args, executor)
    _ready(Path(args.out), executor)
    comp = compare(system, names, train_size, y0, yf, seeds=seeds, preset=args.preset, out=Path(args.out), progress=_progress(args),
                   budget=budget, resume=args.resume, **_where(args, executor))
    print(markdown_table(comp.summary["methods"], f"{system.name} — `{_command(argv)}`"))
    print(f"wrote {Path(args.out) / 'results.json'}")
    return 0


def _command(argv: Sequence[str]) -> str:
    return "python -m comparisons " + " ".join(shlex.quote(a) for a in argv)


def executor_of(args: argparse.Namespace) -> Executor:
    """The executor the options ask for (`executors.make_executor`); call it before
    `set_threads`, which fills in ``--threads``. Ray options beside ``--executor local``,
    ``--jobs`` or ``--units-at-once`` above 1 beside ``--executor ray``, and Ray missing, are
    ValueErrors (usage errors)."""
    if args.executor == "ray" and getattr(args, "units_at_once", 1) > 1:
        raise ValueError(f"--units-at-once {args.units_at_once} sizes the local process pool; with --executor ray every "
                         "unit is a task and the cluster's CPUs and --cpus-per-task decide how many run at once")
    return make_executor(args.executor, jobs=args.jobs, threads=args.threads or 1, address=args.address,
                         cpus_per_task=args.cpus_per_task, gpus_per_task=args.gpus_per_task,
                         thread_count_given=args.threads is not None)


def _where(args: argparse.Namespace, executor: Executor) -> dict[str, Any]:
    """The keyword arguments that say where the work runs: ``jobs`` and ``threads`` locally
    (the work functions build their own local pool), ``executor`` on Ray."""
    if executor.name == "local":
        return {"jobs": args.jobs, "threads": args.threads}
    return {"executor": executor}


def _ready(out: Path, executor: Executor) -> None:
    """The last checks before any work: the output folder (`check_out`), then the executor's
    connection (`Executor.start`: a Ray cluster that cannot be reached is a usage error)."""
    check_out(out)
    executor.start()


def set_threads(args: argparse.Namespace) -> int:
    """Apply ``--threads`` (its help gives the default) to torch and to the BLAS library under
    NumPy (`comparisons.executors.set_threads`); returns the count."""
    from .executors import set_threads as set_torch_and_blas_threads

    jobs = getattr(args, "jobs", 1)
    if jobs < 1:
        raise ValueError(f"--jobs must be a positive integer; got {jobs}")
    n = args.threads if getattr(args, "threads", None) is not None else (
        1 if getattr(args, "preset", "cpu") == "smoke" or jobs > 1 or getattr(args, "units_at_once", 1) > 1
        else default_threads())
    if n < 1:
        raise ValueError(f"--threads must be a positive integer; got {n}")
    args.threads = n
    set_torch_and_blas_threads(n)
    return n


def _interrupted(args: argparse.Namespace, argv: Sequence[str]) -> str:
    """What an interrupted command left on disk, and the command that continues it."""
    out = Path(args.out)
    again = _command(list(argv) + ([] if getattr(args, "resume", False) else ["--resume"]))
    if args.command == "compare":
        return (f"interrupted: the methods that finished are in {out} (results.json, results.md, controls/, run.json); "
                f"run only the missing ones with:\n  {again}")
    if args.command == "report":
        return f"interrupted: the finished units are in {out / 'units'}; continue with:\n  {again}"
    if args.command == "linear-check":
        return f"interrupted: linear-check writes {out / 'results.json'} only when it ends; nothing of this run was saved"
    return f"interrupted: the finished rows and methods are in {out}/<row>/; continue with:\n  {again}"


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill PID``), raised in the main thread by `main`'s handler. It is a
    `KeyboardInterrupt`, so a termination takes Ctrl-C's path: what finished is saved, and the
    process pool's ``finally`` stops the worker processes. Without it Python would exit at once
    and leave the workers (spawned processes, which a ``kill`` of the parent does not reach)
    running their units to the end."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m comparisons`` and the ``sedc`` console script.

    Returns 0 on success, 2 for a usage error (a clear ``error: ...`` line on standard error),
    130 when interrupted (Ctrl-C) and 143 when terminated (SIGTERM), after saying what is on
    disk and how to resume; either way the worker processes it started are stopped. (SIGTERM
    is handled while `main` runs in the main thread and SIGTERM has its default action; the
    earlier handler is put back on return.)"""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    executor = None
    previous = None
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        executor = executor_of(args)
        set_threads(args)
        return _dispatch(args, argv, executor)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ReportIncomplete as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(f"\n{_interrupted(args, argv)}", file=sys.stderr, flush=True)
        return 143 if isinstance(exc, Terminated) else 130
    finally:
        if executor is not None:
            executor.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _dispatch(args: argparse.Namespace, argv: Sequence[str], executor: Executor) -> int:
    command = _command(argv)
    out = Path(args.out)
    if args.command == "compare":
        return cmd_compare(args, argv, executor)
    seeds = _seeds(args)
    progress = _progress(args)
    budget = _budget(args, executor) if hasattr(args, "budget") else None
    kw = dict(preset=args.preset, seeds=seeds, n_tasks=args.tasks, progress=progress, budget=budget, **_where(args, executor))
    grid = dict(kw, resume=getattr(args, "resume", False))
    system = dynamics.make(args.system, **dict(args.param)) if hasattr(args, "system") else None
    if args.command == "linear-check":
        if not isinstance(system, dynamics.LinearSystem):
            raise ValueError(f"linear-check needs a LinearSystem (e.g. oscillator, rank_deficient); got {system.name!r}")
        _ready(out, executor)
        table = experiments.linear_check(system, out, command, preset=args.preset, seed=seeds[0], n_tasks=args.tasks,
                                         train_size=args.train_size, progress=progress, budget=budget,
                                         **_where(args, executor))
        print(experiments.linear_check_markdown(table))
        print(f"wrote {out / 'results.json'}")
        return 0
    if args.command == "additions":
        _ready(out, executor)
        table = experiments.additions(system, out, command, train_size=args.train_size, oracle=not args.no_oracle, **grid)
        print(experiments.additions_markdown(table))
        print(f"wrote {out / 'results.json'}")
        return 0
    if args.command == "robustness":
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        levels = {k: _levels(getattr(args, k), k) for k in ("noise", "mismatch", "impulse")}
        if len(seeds) > 1:
            raise ValueError("robustness runs one seed (its rows share one training); give --seed")
        _ready(out, executor)
        table = robustness.robustness(system, out, command, preset=args.preset, seed=seeds[0],
                                      n_tasks=experiments.TASKS[args.preset] if args.tasks is None else args.tasks,
                                      train_size=args.train_size, methods=methods, budget=budget, progress=progress, **levels)
        print(robustness.markdown(table))
        print(f"wrote {out / 'results.json'}")
        return 0
    if args.command == "report":
        sections = None if args.sections is None else tuple(x.strip() for x in args.sections.split(",") if x.strip())
        units = tuple(x.strip() for x in args.units.split(",") if x.strip())
        if args.dry_run:
            planned = plan(out, preset=args.preset, seeds=seeds, n_tasks=args.tasks, sections=sections, units=units,
                           resume=args.resume, device=args.device)
            print(plan_text(planned, 1 if executor.name == "ray" else args.units_at_once))
            return 0
        _check_device(args, args.device)
        if args.device == "cuda" and executor.name == "local":
            registry.check_budget({"device": "cuda"}, args.preset)
        _ready(out, executor)
        where = {"executor": executor, "threads": executor.threads} if executor.name == "ray" else {
            "jobs": args.jobs, "threads": args.threads, "units_at_once": args.units_at_once}
        page = report(out, preset=args.preset, seeds=seeds, n_tasks=args.tasks, sections=sections, units=units, progress=progress,
                      resume=args.resume, device=args.device, share_trainings=not args.no_shared_trainings, **where)
        print(f"wrote {page}")
        return 0
    if args.command == "sweep":
        fractions = _fractions(args.fractions)
        methods = registry.resolve(args.methods, system)
        _ready(out, executor)
        table = experiments.sweep(system, methods, out, command, fractions=fractions, **grid)
    elif args.command == "ablate":
        _ready(out, executor)
        table = experiments.ablate(system, out, command, **grid)
    elif args.command == "dmd-gamma":
        _ready(out, executor)
        table = experiments.dmd_gamma(out, command, train_size=args.train_size, **grid)
    elif args.command == "dmd-order":
        _ready(out, executor)
        table = experiments.dmd_order(out, command, train_size=args.train_size, **grid)
    elif args.command == "noise":
        methods = registry.resolve(args.methods, system)
        _ready(out, executor)
        table = experiments.noise(system, out, command, methods=methods, train_size=args.train_size, **grid)
    elif args.command == "jellyfish":
        system = dynamics.make("jellyfish", **dict(args.param))
        methods, small = (registry.resolve(x, system) if x.strip() else [] for x in (args.methods, args.small_methods))
        _ready(out, executor)
        table = experiments.jellyfish(system, out, command, methods=methods, small_methods=small,
                                      reference_tasks=args.reference_tasks, train_size=args.train_size, **grid)
    elif args.command == "swing":
        methods = registry.resolve(args.methods, dynamics.make("swing39"))
        _ready(out, executor)
        table = experiments.swing(out, command, methods=methods, train_size=args.train_size, **grid)
    else:  # argparse restricts the choices; this line is unreachable
        raise ValueError(f"unknown command {args.command!r}")
    print(experiments.grid_markdown(table))
    print(f"wrote {out / 'results.json'}")
    return 0


def _levels(text: str, what: str) -> tuple[float, ...]:
    """``--noise 0.05,0.1``: comma-separated finite numbers ('' for none)."""
    try:
        levels = tuple(float(f) for f in text.split(",") if f.strip())
    except ValueError:
        raise ValueError(f"--{what} expects comma-separated numbers; got {text!r}") from None
    for x in levels:
        robustness.Perturbation(what, x)  # raises ValueError naming the allowed range
    return levels


def _fractions(text: str) -> tuple[float, ...]:
    """``--fractions 0.1,1.0``: comma-separated numbers in (0, 1]."""
    try:
        fractions = tuple(float(f) for f in text.split(","))
    except ValueError:
        raise ValueError(f"--fractions expects comma-separated numbers in (0, 1]; got {text!r}") from None
    if not fractions or not all(0 < f <= 1 for f in fractions):
        raise ValueError(f"--fractions expects comma-separated numbers in (0, 1]; got {text!r}")
    return fractions
