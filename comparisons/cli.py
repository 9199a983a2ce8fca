"""Command line: ``python -m comparisons <subcommand>`` (also installed as ``sedc``).

Subcommands: compare, sweep, ablate, linear-check, dmd-gamma, dmd-order, noise, additions, swing, report.
Run ``python -m comparisons <subcommand> --help`` for each one's options.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import dynamics

from . import experiments
from . import methods as registry
from .harness import compare, markdown_table
from .report import SECTIONS, report, stderr_progress

PRESETS = ("smoke", "cpu", "paper")


def _param(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--param expects KEY=VALUE; got {text!r}")
    key, value = text.split("=", 1)
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def _budget_item(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--budget expects FIELD=VALUE with an SEDCConfig field; got {text!r}")
    key, value = text.split("=", 1)
    if value.lower() in ("true", "false"):
        return key, value.lower() == "true"
    return _param(text)


def _budget(args: argparse.Namespace) -> dict[str, Any] | None:
    """``--budget`` pairs as a dict (None when absent); unknown SEDCConfig fields raise ValueError."""
    pairs = dict(getattr(args, "budget", None) or [])
    if not pairs:
        return None
    import sedc

    unknown = sorted(set(pairs) - set(sedc.field_names()))
    if unknown:
        raise ValueError(f"--budget: unknown SEDCConfig field(s) {', '.join(unknown)}; valid fields: {', '.join(sedc.field_names())}")
    return pairs


def _budget_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=_budget_item, action="append", default=[], metavar="FIELD=VALUE",
                   help="an SEDCConfig field that replaces the preset's in every diffusion method, except where the "
                        "method fixes it (e.g. --budget gsf_samples=100 --budget train_steps=1500); repeatable")


def _seeds(args: argparse.Namespace) -> list[int]:
    if args.seeds:
        try:
            return [int(s) for s in args.seeds.split(",") if s.strip()]
        except ValueError:
            raise SystemExit(f"error: --seeds expects comma-separated integers; got {args.seeds!r}")
    return [args.seed]


def _common(p: argparse.ArgumentParser, out: str) -> None:
    p.add_argument("--preset", choices=PRESETS, default="cpu", help="model and budget sizes (default: cpu)")
    p.add_argument("--seed", type=int, default=0, help="seed of training data, methods and tasks (default 0)")
    p.add_argument("--seeds", default="", help="comma-separated seeds; results aggregate as mean ± SE across seeds")
    p.add_argument("--tasks", type=int, default=None, help="number of test tasks (default: smoke 4, cpu/paper 50)")
    p.add_argument("--out", default=out, help=f"output folder (default {out})")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads per process (default: 1 with preset smoke, whose tiny networks run fastest "
                        "on one thread, or with --jobs or --units-at-once > 1; else min(4, CPU count))")
    p.add_argument("--jobs", type=int, default=1,
                   help="worker processes that train and plan the methods side by side, with the results of "
                        "--jobs 1 (default 1; kuramoto --methods all --preset cpu on two cores: 31 min with --jobs 2, "
                        "the methods' own times add up to 60)")


def _system_args(p: argparse.ArgumentParser, default: str | None) -> None:
    p.add_argument("--system", default=default, required=default is None, choices=dynamics.names(), help="system card")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="KEY=VALUE", help="system parameter, e.g. gamma=2")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sedc", description="SEDC beside PID, MPC and minimum-energy control on shared physics systems.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("compare", help="train every method on the same data, score all on the same tasks")
    _system_args(p, None)
    p.add_argument("--methods", default="all", help="comma-separated method names, or 'all' (default)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--train-size", type=int, default=None, help="training trajectories (default: 10%% of the paper's size, ≤ 2000 on cpu, 64 on smoke)")
    size.add_argument("--fraction", type=float, default=None, help="training size as a fraction of the paper's size")
    p.add_argument("--tasks-file", default=None, help=".npz with arrays y0 and yf (B, N): evaluate exactly these tasks")
    _common(p, "runs/compare")
    _budget_arg(p)

    p = sub.add_parser("sweep", help="sample efficiency: fractions 1, 5, 10, 20, 100 %% of the full size")
    _system_args(p, "kuramoto")
    p.add_argument("--methods", default="sedc", help="comma-separated methods (default sedc)")
    p.add_argument("--fractions", default="0.01,0.05,0.1,0.2,1.0")
    _common(p, "runs/sweep")
    _budget_arg(p)

    p = sub.add_parser("ablate", help="full SEDC against w/o DSD, w/o DMD, w/o GSF at 10 %% and 100 %%")
    _system_args(p, "kuramoto")
    _common(p, "runs/ablate")
    _budget_arg(p)

    p = sub.add_parser("linear-check", help="SEDC and DMD's O1 against the analytic minimum-energy control, per GSF round")
    _system_args(p, "oscillator")
    p.add_argument("--train-size", type=int, default=None)
    _common(p, "runs/linear-check")
    _budget_arg(p)

    p = sub.add_parser("dmd-gamma", help="kuramoto γ ∈ {1,2,4}: O1+O2 against O1 only")
    p.add_argument("--train-size", type=int, default=None)
    _common(p, "runs/dmd-gamma")
    _budget_arg(p)

    p = sub.add_parser("dmd-order", help="oscillators linear/quadratic/cubic: single U-Net, DMD, O1 only")
    p.add_argument("--train-size", type=int, default=None)
    _common(p, "runs/dmd-order")
    _budget_arg(p)

    p = sub.add_parser("noise", help="observation noise σ ∈ {0, 1e-3, 1e-2, 1e-1} on training states")
    _system_args(p, "kuramoto")
    p.add_argument("--methods", default="sedc")
    p.add_argument("--train-size", type=int, default=None)
    _common(p, "runs/noise")
    _budget_arg(p)

    p = sub.add_parser("additions", help="sedc-paper, then one of the toolkit's additions at a time up to sedc")
    _system_args(p, "kuramoto")
    p.add_argument("--train-size", type=int, default=None)
    p.add_argument("--no-oracle", action="store_true", help="leave out the true-model optimum (the energy / J* column)")
    _common(p, "runs/additions")
    _budget_arg(p)

    p = sub.add_parser("swing", help="39-bus grid recovery after a fault")
    p.add_argument("--methods", default="sedc,decision-diffuser,pid,oracle")
    p.add_argument("--train-size", type=int, default=None)
    _common(p, "runs/swing")
    _budget_arg(p)

    p = sub.add_parser("report", help="regenerate docs/results: every table beside the paper's numbers")
    p.add_argument("--sections", default=",".join(SECTIONS),
                   help=f"comma-separated subset of {', '.join(SECTIONS)}, or unit names such as main-kuramoto")
    p.add_argument("--resume", action="store_true",
                   help="keep the units already in --out that ran with the same settings and code version; run the rest")
    p.add_argument("--units-at-once", type=int, default=1,
                   help="units run side by side, each in a process of its own, longest first (default 1; on two cores "
                        "use 2, with one torch thread each: the 15 units take 6.2 core-hours, about 3.1 h two at a time)")
    _common(p, "docs/results")
    return parser


def _progress(args: argparse.Namespace) -> Any:
    return None if args.quiet else stderr_progress


def _tasks(system: dynamics.ControlSystem, args: argparse.Namespace, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if getattr(args, "tasks_file", None):
        with np.load(args.tasks_file, allow_pickle=False) as f:
            if "y0" not in f or "yf" not in f:
                raise SystemExit(f"error: {args.tasks_file} must hold arrays 'y0' and 'yf'; it holds {sorted(f.files)}")
            y0, yf = np.asarray(f["y0"], dtype=np.float64), np.asarray(f["yf"], dtype=np.float64)
        try:
            system.check_states(y0, "y0")
            system.check_states(yf, "yf")
        except ValueError as exc:
            raise SystemExit(f"error: {args.tasks_file}: {exc}")
        if y0.shape != yf.shape:
            raise SystemExit(f"error: {args.tasks_file}: y0 {y0.shape} and yf {yf.shape} differ in shape")
        return y0, yf
    return system.tasks(args.tasks or experiments.TASKS[args.preset], seed=seed)


def cmd_compare(args: argparse.Namespace, argv: Sequence[str]) -> int:
    system = dynamics.make(args.system, **dict(args.param))
    seeds = _seeds(args)
    if args.train_size is not None:
        train_size = args.train_size
    elif args.fraction is not None:
        if not 0 < args.fraction <= 1:
            raise SystemExit(f"error: --fraction must lie in (0, 1]; got {args.fraction}")
        train_size = max(2, int(round(args.fraction * getattr(system, "default_train_size", experiments.PAPER_SIZE))))
    else:
        train_size = experiments.default_train_size(system, args.preset)
    names = registry.resolve(args.methods, system)
    y0, yf = _tasks(system, args, seeds[0])
    comp = compare(system, names, train_size, y0, yf, seeds=seeds, preset=args.preset, out=Path(args.out), progress=_progress(args),
                   jobs=args.jobs, threads=args.threads, budget=_budget(args))
    print(markdown_table(comp.summary["methods"], f"{system.name} — `{_command(argv)}`"))
    print(f"wrote {Path(args.out) / 'results.json'}")
    return 0


def _command(argv: Sequence[str]) -> str:
    return "python -m comparisons " + " ".join(shlex.quote(a) for a in argv)


def set_threads(args: argparse.Namespace) -> int:
    """Apply ``--threads`` to torch (see its help for the default); returns the count."""
    import torch

    jobs = getattr(args, "jobs", 1)
    if jobs < 1:
        raise ValueError(f"--jobs must be a positive integer; got {jobs}")
    n = args.threads if getattr(args, "threads", None) is not None else (
        1 if getattr(args, "preset", "cpu") == "smoke" or jobs > 1 or getattr(args, "units_at_once", 1) > 1
        else min(4, os.cpu_count() or 1))
    if n < 1:
        raise ValueError(f"--threads must be a positive integer; got {n}")
    args.threads = n
    torch.set_num_threads(n)
    return n


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m comparisons`` and the ``sedc`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        set_threads(args)
        return _dispatch(args, argv)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _dispatch(args: argparse.Namespace, argv: Sequence[str]) -> int:
    command = _command(argv)
    out = Path(args.out)
    seeds = _seeds(args)
    progress = _progress(args)
    kw = dict(preset=args.preset, seeds=seeds, n_tasks=args.tasks, progress=progress, jobs=args.jobs, threads=args.threads,
              budget=_budget(args))
    if args.command == "compare":
        return cmd_compare(args, argv)
    if args.command == "sweep":
        system = dynamics.make(args.system, **dict(args.param))
        fractions = tuple(float(f) for f in args.fractions.split(","))
        table = experiments.sweep(system, registry.resolve(args.methods, system), out, command, fractions=fractions, **kw)
    elif args.command == "ablate":
        table = experiments.ablate(dynamics.make(args.system, **dict(args.param)), out, command, **kw)
    elif args.command == "linear-check":
        system = dynamics.make(args.system, **dict(args.param))
        table = experiments.linear_check(system, out, command, preset=args.preset, seed=seeds[0], n_tasks=args.tasks,
                                         train_size=args.train_size, progress=progress,
                                         jobs=args.jobs, threads=args.threads, budget=kw["budget"])
        print(experiments.linear_check_markdown(table))
        print(f"wrote {out / 'results.json'}")
        return 0
    elif args.command == "dmd-gamma":
        table = experiments.dmd_gamma(out, command, train_size=args.train_size, **kw)
    elif args.command == "dmd-order":
        table = experiments.dmd_order(out, command, train_size=args.train_size, **kw)
    elif args.command == "noise":
        system = dynamics.make(args.system, **dict(args.param))
        table = experiments.noise(system, out, command, methods=registry.resolve(args.methods, system), train_size=args.train_size, **kw)
    elif args.command == "additions":
        system = dynamics.make(args.system, **dict(args.param))
        table = experiments.additions(system, out, command, train_size=args.train_size, oracle=not args.no_oracle, **kw)
        print(experiments.additions_markdown(table))
        print(f"wrote {out / 'results.json'}")
        return 0
    elif args.command == "swing":
        system = dynamics.make("swing39")
        table = experiments.swing(out, command, methods=registry.resolve(args.methods, system), train_size=args.train_size, **kw)
    elif args.command == "report":
        sections = tuple(x.strip() for x in args.sections.split(",") if x.strip())
        page = report(out, preset=args.preset, seeds=seeds, n_tasks=args.tasks, sections=sections, progress=progress,
                      jobs=args.jobs, threads=args.threads, resume=args.resume, units_at_once=args.units_at_once)
        print(f"wrote {page}")
        return 0
    else:  # argparse restricts the choices; this line is unreachable
        raise ValueError(f"unknown command {args.command!r}")
    print(experiments.grid_markdown(table))
    print(f"wrote {out / 'results.json'}")
    return 0
