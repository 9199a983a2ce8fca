"""Benchmarks of issue 4 for `sedc` (printed figures, not tests).

Parts (select any on the command line; default: all):

* ``kuramoto``: 2000 training trajectories, preset cpu, 50 test tasks. Prints the closed- and
  open-loop mean target loss, the GSF energy and target loss per round, the mean energy
  against the training data's and (when `classical.NonlinearMPC` is importable and runs) the
  NMPC oracle's on the same tasks, the inverse model's error on true trajectories, the training
  time (including GSF) and the planning time of the 50 tasks.
* ``rank_deficient``: ``dsd=True`` against ``dsd=False`` (both DMD, no GSF) with parameter
  counts, the target-loss reduction and the split of the controls (u1 ≈ u2).
* ``nonaffine``: ``nonaffine_mimo``, DSD against joint diffusion (no GSF).
* ``pendulum``, ``burgers``: preset cpu, target loss, energy and times.

    python bench/sedc.py kuramoto --save runs/bench            # model in runs/bench/kuramoto
    python bench/sedc.py kuramoto --load runs/bench --guidance 2 --guidance 4
    python bench/sedc.py kuramoto --load runs/bench --set guidance_final_steps=64   # re-plan only
    python bench/sedc.py rank_deficient nonaffine --train-size 2000
    python bench/sedc.py pendulum --set train_steps=1500 --set gsf_rounds=1
    python bench/sedc.py kuramoto --method sedc-paper              # SEDC as published
    python bench/sedc.py burgers --save runs/bench --json runs/s50.json
    python bench/sedc.py burgers --load runs/bench --set sampling_steps=10 --json runs/s10.json --against runs/s50.json   # paired
    python bench/sedc.py --compare runs/s10.json runs/s50.json                                        # the same, afterwards

With ``--load``, the parts that load a model (``kuramoto``, ``pendulum``, ``burgers``) print the
loaded model's configuration and the number of trajectories it was fitted on in place of
``--method`` and ``--train-size`` (its validation trajectories are drawn again from that number
and the model's seed), and ``--set`` takes planning and sampling fields only
(`sedc.config.PLANNING_FIELDS`, `sedc.config.SAMPLING_FIELDS`): the weights stay as trained.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Any

# This file is named like the package it measures: drop its own folder from the import path.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np
import torch

import dynamics
import sedc
from dynamics.metrics import evaluate
from sedc.config import PLANNING_FIELDS, SAMPLING_FIELDS

PARTS = ("kuramoto", "rank_deficient", "nonaffine", "pendulum", "burgers")
#: The parts that plan with the model of ``--load FOLDER/<part>`` (the others always train).
LOADING_PARTS = ("kuramoto", "pendulum", "burgers")
#: The fields ``--set`` may change on a loaded model: they never reach the weights.
LOADED_FIELDS = PLANNING_FIELDS + SAMPLING_FIELDS


def _se(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _fmt(x: np.ndarray) -> str:
    return f"{np.mean(x):.3e} ± {_se(x):.1e}"


def _train(system: dynamics.ControlSystem, n_train: int, seed: int, method: str = "sedc",
           **overrides: Any) -> tuple[sedc.SEDC, float]:
    data = system.dataset(n_train, seed=seed)
    t0 = time.perf_counter()
    model = sedc.from_name(method, system, preset="cpu", seed=seed, **overrides).fit(data)
    return model, time.perf_counter() - t0


def _plan(model: sedc.SEDC, y0: np.ndarray, yf: np.ndarray, **kw: Any) -> tuple[dict[str, np.ndarray], float, Any]:
    t0 = time.perf_counter()
    plan = model.plan(y0, yf, **kw)
    seconds = time.perf_counter() - t0
    return evaluate(model.system, y0, yf, plan.u), seconds, plan


def _obtain(name: str, args: argparse.Namespace) -> tuple[sedc.SEDC, float]:
    """The part's model: loaded from ``args.load/<name>``, or trained (and saved to
    ``args.save/<name>`` when asked); training seconds (NaN when loaded)."""
    if args.load:
        folder = os.path.join(args.load, name)
        print(f"{name}: model loaded from {folder}")
        model = sedc.SEDC.load(folder)
        if args.overrides:  # planning and sampling fields only (checked in main): the weights stay as trained
            model.config = dataclasses.replace(model.config, **args.overrides)
        return model, float("nan")
    model, seconds = _train(dynamics.make(name), args.train_size, args.seed, args.method, **args.overrides)
    if args.save:
        model.save(os.path.join(args.save, name))
    return model, seconds


def _data_of(model: sedc.SEDC, args: argparse.Namespace) -> tuple[int, int]:
    """Size and seed of the data ``model`` was fitted on: ``--train-size`` and ``--seed``, or under
    ``--load`` the loaded model's (its training and validation trajectories; `_train` draws the
    data with the model's seed)."""
    if not args.load:
        return args.train_size, args.seed
    h = model.history["train"]
    return int(h.get("train_size", 0)) + int(h.get("val_size", 0)), model.seed


def _describe(model: sedc.SEDC, args: argparse.Namespace) -> str:
    """The method, training trajectories and preset of the part's model: the command line's, or
    under ``--load`` the loaded model itself (with the ``--set`` fields applied)."""
    if args.load:
        return f"loaded {model!r}, fitted on {_data_of(model, args)[0]} trajectories {args.overrides or ''}"
    return f"{args.method}, {args.train_size} trajectories, preset cpu {args.overrides or ''}"


def _train_summary(model: sedc.SEDC, seconds: float, args: argparse.Namespace) -> None:
    h = model.history["train"]
    print(f"  parameters {model.num_parameters()}  (c = {model.width}, U-Net base {model.unet_base}, "
          f"K = {model.schedule.K}, inverse model {model.inverse_kind}, guidance {model.config.guidance} λ = {model.config.guidance_scale:g})")
    print(f"  training incl. GSF: {seconds:.0f} s (initial training {h['seconds']:.0f} s, {h['steps']} steps); "
          f"simulated trajectories {model.simulated_trajectories}; input rank {model.input_rank}")
    if model.inverse is not None:  # a diagnostic outside fit: it simulates the held-out trajectories' controls
        n, seed = _data_of(model, args)
        err = model.inverse_error(model._split(model.system.dataset(n, seed=seed))[1], simulate=True)
        print(f"  inverse model on true validation trajectories: control RMSE {err['inverse_control_rmse']:.3e}, "
              f"open-loop target loss {err['inverse_open_loop_target_loss']:.3e}")
    for r in model.history["gsf"]:
        print(f"  GSF round {r['round']}: energy {r['energy']:.4g}, target loss {r['target_loss']:.3e}, "
              f"accepted {r['accepted']}/{r['generated']}, fine-tune steps {r.get('finetune_steps', 0)} "
              f"(best at {r.get('best_step')}; validation loss {r.get('val_loss_before', float('nan')):.4g} -> "
              f"{r.get('val_loss_after', float('nan')):.4g} on {r.get('validation_size')}), {r['seconds']:.0f} s")


def _oracle(system: dynamics.ControlSystem, y0: np.ndarray, yf: np.ndarray) -> tuple[np.ndarray | None, str]:
    """Energy of the open-loop NMPC oracle on the tasks, or None and why not (not importable, or
    the solver's error)."""
    try:
        from classical import NonlinearMPC
    except ImportError as exc:  # no oracle here: the SEDC figures still print
        return None, f"NonlinearMPC is not importable: {exc}"
    try:
        plan = NonlinearMPC(system, mode="open-loop").fit(system.dataset(10, seed=0)).plan(y0, yf)
    except RuntimeError as exc:  # a failed solve is reported, the SEDC figures still print
        return None, f"NonlinearMPC failed: {exc}"
    ev = evaluate(system, y0, yf, plan.u)
    return ev["energy"], f"NonlinearMPC oracle (target loss {_fmt(ev['target_loss'])})"


def _record(ev: dict[str, np.ndarray], seconds: float) -> dict[str, Any]:
    """One execution's figures: mean target loss and energy, planning seconds, and the per-task
    values (for `--against`'s paired comparison)."""
    return {"target_loss": float(ev["target_loss"].mean()), "energy": float(ev["energy"].mean()), "plan_seconds": seconds,
            "target_losses": ev["target_loss"].tolist(), "energies": ev["energy"].tolist()}


def compare_runs(ours: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """Lines of a paired comparison of two runs' JSON figures, per part and execution present in
    both with per-task values on as many tasks: d = this run − that run per task, for target
    loss and energy, with `comparisons.report.paired_verdict` (beats / ties / loses to at two
    standard errors of d), the tasks on which this run is lower and the two-sided Wilcoxon
    signed-rank p, and the planning-time ratio."""
    from scipy.stats import wilcoxon

    from comparisons.report import paired_verdict

    lines = []
    for part, runs in ours.items():
        for execution, a in runs.items() if isinstance(runs, dict) else ():
            b = theirs.get(part, {}).get(execution)
            if not (isinstance(a, dict) and isinstance(b, dict) and "target_losses" in a and "target_losses" in b):
                continue
            if len(a["target_losses"]) != len(b["target_losses"]):
                lines.append(f"{part} {execution}: not paired ({len(a['target_losses'])} against {len(b['target_losses'])} tasks)")
                continue
            cells = []
            for key, label in (("target_losses", "target loss"), ("energies", "energy")):
                x, y = np.asarray(a[key]), np.asarray(b[key])
                word, mean, se = paired_verdict(x, y)
                rank = f"Wilcoxon p = {wilcoxon(x, y).pvalue:.2g}" if np.any(x != y) else "equal on every task"
                cells.append(f"{label} {x.mean():.3e} against {y.mean():.3e}: {word} (d = {mean:.2e} ± {se:.1e}; "
                             f"lower on {int((x < y).sum())} of {x.size} tasks, {rank})")
            cells.append(f"planning {a['plan_seconds']:.1f} s against {b['plan_seconds']:.1f} s "
                         f"({b['plan_seconds'] / a['plan_seconds']:.2f}x)")
            lines.append(f"{part} {execution}: " + "; ".join(cells))
    return lines


def kuramoto(args: argparse.Namespace) -> dict[str, Any]:
    system = dynamics.make("kuramoto")
    y0, yf = system.tasks(args.tasks, seed=args.seed)
    model, train_s = _obtain("kuramoto", args)
    print(f"kuramoto: {_describe(model, args)}, {args.tasks} tasks, seed {args.seed}")
    _train_summary(model, train_s, args)
    for lam in args.guidance:
        ev, s, _ = _plan(model, y0, yf, execution="closed-loop", guidance_scale=lam)
        print(f"  closed-loop, λ = {lam:g}: target loss {_fmt(ev['target_loss'])}, energy {_fmt(ev['energy'])}, {s:.1f} s")
    out: dict[str, Any] = {"train_seconds": train_s, "history": model.history}
    for execution in ("closed-loop", "open-loop"):
        ev, s, _ = _plan(model, y0, yf, execution=execution)
        print(f"  {execution}: target loss {_fmt(ev['target_loss'])}, energy {_fmt(ev['energy'])}, "
              f"planning {s:.1f} s for {args.tasks} tasks")
        out[execution] = _record(ev, s)
    ev0, _, _ = _plan(model, y0, yf, execution="closed-loop", guidance_scale=0.0)
    print(f"  closed-loop without guidance (λ = 0): target loss {_fmt(ev0['target_loss'])}, energy {_fmt(ev0['energy'])}")
    data_e = model.history["train"]["data_energy"]
    J = out["closed-loop"]["energy"]
    print(f"  mean energy {J:.3f} = {J / data_e:.3f} x the training data's {data_e:.3f}")
    oracle, note = _oracle(system, y0, yf)
    if oracle is not None:
        print(f"  vs {note}: oracle energy {_fmt(oracle)}; SEDC/oracle = {J / oracle.mean():.2f} "
              f"(open loop {out['open-loop']['energy'] / oracle.mean():.2f}); data/oracle = {data_e / oracle.mean():.1f}")
        out["oracle_energy"] = float(oracle.mean())
    else:
        print(f"  oracle comparison not made: {note}; compared with the data's energy only")
    return out


def _split(u: np.ndarray) -> str:
    d = np.abs(u[..., 0] - u[..., 1]).mean()
    s = np.abs(u[..., 0] + u[..., 1]).mean() / 2
    return f"mean |u1 - u2| = {d:.3e} vs mean |u1 + u2|/2 = {s:.3e}"


def _dsd_vs_joint(name: str, args: argparse.Namespace) -> dict[str, Any]:
    system = dynamics.make(name)
    y0, yf = system.tasks(args.tasks, seed=args.seed)
    out: dict[str, Any] = {}
    print(f"{name}: {args.train_size} trajectories, preset cpu without GSF, {args.tasks} tasks")
    for label, dsd in (("dsd", True), ("joint", False)):
        model, train_s = _train(system, args.train_size, args.seed, args.method, dsd=dsd, **{"gsf_rounds": 0, **args.overrides})
        ev, s, plan = _plan(model, y0, yf)
        print(f"  {label}: target loss {_fmt(ev['target_loss'])}, energy {_fmt(ev['energy'])}, "
              f"parameters {model.num_parameters()['total']}, train {train_s:.0f} s, plan {s:.1f} s")
        if system.control_dim == 2:
            print(f"    controls: {_split(plan.u)}")
        out[label] = {"target_loss": float(ev["target_loss"].mean()), "energy": float(ev["energy"].mean()),
                      "parameters": model.num_parameters()["total"]}
    cut = 1 - out["dsd"]["target_loss"] / out["joint"]["target_loss"]
    print(f"  DSD changes the target loss by {-100 * cut:+.1f} % against joint diffusion")
    out["reduction"] = cut
    return out


def rank_deficient(args: argparse.Namespace) -> dict[str, Any]:
    return _dsd_vs_joint("rank_deficient", args)


def nonaffine(args: argparse.Namespace) -> dict[str, Any]:
    return _dsd_vs_joint("nonaffine_mimo", args)


def _single(name: str, args: argparse.Namespace) -> dict[str, Any]:
    system = dynamics.make(name)
    y0, yf = system.tasks(args.tasks, seed=args.seed)
    model, train_s = _obtain(name, args)
    print(f"{name}: {_describe(model, args)}, {args.tasks} tasks")
    _train_summary(model, train_s, args)
    out: dict[str, Any] = {"train_seconds": train_s}
    for execution in ("open-loop", "closed-loop"):
        ev, s, _ = _plan(model, y0, yf, execution=execution)
        print(f"  {execution}: target loss {_fmt(ev['target_loss'])}, energy {_fmt(ev['energy'])}, plan {s:.1f} s; "
              f"data energy {model.history['train']['data_energy']:.3f}")
        out[execution] = _record(ev, s)
    if name == "burgers":  # one oracle task costs minutes here (see bench/classical.py)
        print("  oracle comparison not made on burgers: the NMPC oracle takes minutes per task")
        return out
    oracle, note = _oracle(system, y0, yf)
    if oracle is not None:
        J = out["closed-loop"]["energy"]
        print(f"  vs {note}: oracle energy {_fmt(oracle)}; SEDC/oracle = {J / oracle.mean():.2f} (closed loop)")
        out["oracle_energy"] = float(oracle.mean())
    else:
        print(f"  oracle comparison not made: {note}")
    return out


def pendulum(args: argparse.Namespace) -> dict[str, Any]:
    return _single("pendulum", args)


def burgers(args: argparse.Namespace) -> dict[str, Any]:
    return _single("burgers", args)


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("parts", nargs="*", default=[], help=f"any of {', '.join(PARTS)} (default: all)")
    p.add_argument("--train-size", type=int, default=2000)
    p.add_argument("--tasks", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--method", default="sedc", help="diffusion method by name (sedc, sedc-paper, sedc-paper+inverse, ...)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="SEDCConfig override (JSON value)")
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.add_argument("--save", help="save each part's trained model in FOLDER/<part>")
    p.add_argument("--load", help="plan with the models saved in FOLDER/<part> instead of training")
    p.add_argument("--guidance", type=float, action="append", default=[], metavar="LAMBDA",
                   help="kuramoto: also plan closed loop with this guidance scale (repeatable)")
    p.add_argument("--against", metavar="JSON",
                   help="an earlier run's --json file: compare this run's per-task target loss and energy with it, paired")
    p.add_argument("--compare", nargs=2, metavar=("THIS", "THAT"),
                   help="only compare two runs' --json files, paired (d = THIS − THAT), and run nothing")
    args = p.parse_args(argv)
    if args.compare:
        with open(args.compare[0]) as a, open(args.compare[1]) as b:
            for line in compare_runs(json.load(a), json.load(b)):
                print(line)
        return
    unknown = sorted(set(args.parts) - set(PARTS))
    if unknown:
        p.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    if any("=" not in s for s in args.set):
        p.error(f"--set takes FIELD=VALUE; got {' '.join(s for s in args.set if '=' not in s)}")
    args.overrides = dict((k, _value(v)) for k, v in (s.split("=", 1) for s in args.set))
    refused = sorted(set(args.overrides) - set(LOADED_FIELDS))
    if args.load and refused and set(args.parts or PARTS) & set(LOADING_PARTS):
        p.error(f"--load plans saved models, so --set takes planning and sampling fields only "
                f"({', '.join(LOADED_FIELDS)}); got {', '.join(refused)}")
    torch.set_num_threads(args.threads)
    results = {}
    for part in args.parts or PARTS:
        results[part] = globals()[part](args)
        print(flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2, default=float)
    if args.against:
        with open(args.against) as fh:
            for line in compare_runs(results, json.load(fh)):
                print(line)


if __name__ == "__main__":
    main()
