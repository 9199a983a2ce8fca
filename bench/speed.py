"""Where SEDC's time goes, and this code against another revision on the same data and tasks.

Two parts, on each system named (default kuramoto, pendulum and burgers):

* **profile** (always): one `sedc` training at preset cpu (``--budget`` may shorten it) and
  one open-loop and one closed-loop planning call on the tasks, in this process, with the time
  split into what the code spends it on: denoiser forward, inverse model, backward passes,
  optimiser steps (Adam and the gradient clip), validation, data batching, guidance gradients,
  consistency projection, the simulator (GSF's rollouts, closed-loop steps), and the rest
  (Python and every operation outside those). Each row is *exclusive* time: a guidance step's
  row does not hold the denoiser calls inside it. Rows are summed per phase (initial training,
  inverse-model steps, GSF, planning).
* **against** (``--against REV``): the same training and planning, timed in fresh processes
  for this working tree and for revision REV (checked out into a temporary git worktree), on
  the same training trajectories and tasks (simulated once here and handed to both), with one
  torch thread each (``--threads``). Prints both times, their ratio, the seconds of each
  training phase (initial training, inverse-model steps, each GSF round; from the model's
  history, without the profile's timers), and both accuracies (mean
  target loss ± standard error and energy over the tasks, open and closed loop), each
  re-simulated here by this tree's `dynamics.evaluate`.

    python bench/speed.py kuramoto --budget train_steps=200 --budget gsf_rounds=1   # profile only
    python bench/speed.py kuramoto pendulum burgers --against 2e9ddbb             # the speed issue's table
    python bench/speed.py kuramoto --against HEAD~3 --no-profile
    python bench/speed.py kuramoto --against 2e9ddbb --no-profile --set train_steps=1000   # a candidate budget

``--budget`` sets a field for both trees; ``--set`` for this tree (and the profile) only, so a
candidate preset can be timed against another revision's preset as it stands. ``--json FILE``
writes this tree's figures to FILE and the revision's to FILE with ``-REV`` before its suffix, in
`bench/sedc.py`'s ``--json`` form, so ``python bench/sedc.py --compare FILE FILE-REV`` tests them
paired over the tasks.

Both trees are timed one after the other by default, so they see the same machine;
``--parallel`` runs them at once (each beside the other, on a machine with a core for each),
which halves the wall clock of a long pair.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

ROOT = Path(__file__).resolve().parents[1]
# This file sits beside a benchmark named like a package: import the project from its root.
sys.path[:] = [str(ROOT)] + [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np  # noqa: E402

from comparisons.cli import _budget_item as budget_item  # noqa: E402  the command line's FIELD=VALUE parser

SYSTEMS = ("kuramoto", "pendulum", "burgers")

#: The child of ``--against``: run in a tree's root, it imports that tree's `dynamics` and
#: `sedc`, trains ``sedc`` on the trajectories of ``data.npz``, plans the tasks open and closed
#: loop and writes the controls and seconds: the training's, its phases' from the model's
#: history (the initial training, which here includes the data split, the statistics and the
#: validation pass of round 0; the inverse-model steps; each GSF round) and each planning
#: call's. Only names both old and new trees have are used.
CHILD = r'''
import json, sys, time
import numpy as np, torch
torch.set_num_threads(int(sys.argv[4]))
import dynamics, sedc
system_name, folder, budget = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
d = np.load(folder + "/data.npz")
system = dynamics.make(system_name)
data = dynamics.Trajectories(d["y"], d["u"])
t0 = time.perf_counter()
model = sedc.from_name("sedc", system, preset="cpu", seed=int(d["seed"]), quiet=True, **budget).fit(data)
train_s = time.perf_counter() - t0
h = model.history
first, inverse = h["train"].get("seconds", float("nan")), h["train"].get("inverse_seconds", float("nan"))
phases = {"initial training": first - inverse, "inverse-model steps": inverse}
phases.update({f"GSF round {r.get('round', i + 1)}": r.get("seconds", float("nan")) for i, r in enumerate(h["gsf"])})
out = {"train_seconds": train_s, "phases": phases}
arrays = {}
for execution in ("open-loop", "closed-loop"):
    t0 = time.perf_counter()
    plan = model.plan(d["y0"], d["yf"], execution=execution)
    out[execution] = time.perf_counter() - t0
    arrays[execution] = np.asarray(plan.u)
np.savez(folder + "/controls.npz", **arrays)
json.dump(out, open(folder + "/times.json", "w"))
'''


# ---------------------------------------------------------------------------------- profile
class Timers:
    """Exclusive wall time per label: a stack of open labels; time spent in a nested label is
    taken off its parent's (so the rows add up to the wall clock of the outermost call)."""

    def __init__(self) -> None:
        self.exclusive: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self.stack: list[list[Any]] = []  # [label, start, time in children]
        self.phase = "fit, outside the phases below"

    @contextmanager
    def section(self, label: str) -> Iterator[None]:
        frame = [label, time.perf_counter(), 0.0]
        self.stack.append(frame)
        try:
            yield
        finally:
            self.stack.pop()
            total = time.perf_counter() - frame[1]
            self.exclusive[(self.phase, label)] += total - frame[2]
            self.calls[(self.phase, label)] += 1
            if self.stack:
                self.stack[-1][2] += total

    def wrap(self, fn: Callable[..., Any], label: str) -> Callable[..., Any]:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            with self.section(label):
                return fn(*args, **kwargs)
        wrapped.__wrapped__ = fn  # type: ignore[attr-defined]
        return wrapped


@contextmanager
def _patched(patches: list[tuple[Any, str, Callable[[Callable[..., Any]], Callable[..., Any]]]]) -> Iterator[None]:
    """Replace ``owner.name`` by ``make(old)`` for each patch; restore them all on exit."""
    saved = []
    try:
        for owner, name, make in patches:
            old = getattr(owner, name)
            saved.append((owner, name, old))
            setattr(owner, name, make(old))
        yield
    finally:
        for owner, name, old in reversed(saved):
            setattr(owner, name, old)


def profile(system_name: str, train_size: int, tasks: int, seed: int, budget: dict[str, Any]) -> None:
    """Train and plan `sedc` once with `Timers` around the parts of the module docstring;
    print the exclusive seconds per phase and part."""
    import torch

    import dynamics
    import sedc
    import sedc.consistency as consistency_mod
    import sedc.gsf as gsf_mod
    import sedc.guidance as guidance_mod
    import sedc.model as model_mod
    import sedc.training as training_mod

    system = dynamics.make(system_name)
    data = system.dataset(train_size, seed=seed)
    y0, yf = system.tasks(tasks, seed=seed)
    model = sedc.from_name("sedc", system, preset="cpu", seed=seed, quiet=True, **budget)
    tm = Timers()

    def phase(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
        def make(fn: Callable[..., Any]) -> Callable[..., Any]:
            def wrapped(*args: Any, **kwargs: Any) -> Any:
                outer, tm.phase = tm.phase, name
                try:
                    with tm.section("other (Python, unlisted operations)"):
                        return fn(*args, **kwargs)
                finally:
                    tm.phase = outer
            return wrapped
        return make

    def part(label: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
        return lambda fn: tm.wrap(fn, label)

    patches: list[tuple[Any, str, Callable[[Callable[..., Any]], Callable[..., Any]]]] = [
        (model_mod, "optimise", phase("initial training")),
        (model_mod, "train_inverse", phase("inverse-model steps")),
        (model_mod, "run_gsf", phase("GSF")),
        (model_mod, "validation_loss", part("validation")),
        (training_mod, "validation_loss", part("validation")),
        (gsf_mod, "optimise", part("GSF fine-tuning (outside the rows below)")),
        (model.denoiser, "forward", part("denoiser forward")),
        (model, "batch", part("data batching")),
        (model, "draw", part("data batching")),
        (model, "simulate", part("simulator")),
        (system, "simulate", part("simulator")),
        (system, "step", part("simulator")),
        (torch.Tensor, "backward", part("backward")),
        (torch.autograd, "grad", part("guidance gradients (backward)")),
        (torch.optim.Adam, "step", part("optimiser step")),
        (torch.nn.utils, "clip_grad_norm_", part("optimiser step")),
        (guidance_mod.AcceleratedDescent, "minimize", part("guidance steps (outside the rows above)")),
        (consistency_mod.TransitionConstraints, "project", part("consistency projection")),
    ]
    if model.inverse is not None:
        patches.append((model.inverse, "forward", part("inverse model")))
        patches.append((model.inverse, "teacher_forced", part("inverse model")))
    with _patched(patches):
        t0 = time.perf_counter()
        model.fit(data)
        train_wall = time.perf_counter() - t0
        plan_wall = {}
        for execution in ("open-loop", "closed-loop"):
            tm.phase = f"planning {execution}"
            t0 = time.perf_counter()
            with tm.section("other (Python, unlisted operations)"):
                model.plan(y0, yf, execution=execution)
            plan_wall[execution] = time.perf_counter() - t0
    print(f"\n{system_name}: profile of one sedc training ({train_size} trajectories, preset cpu {budget or ''}) "
          f"and planning of {tasks} tasks; torch threads {torch.get_num_threads()}")
    print(f"  training {train_wall:.1f} s; planning open loop {plan_wall['open-loop']:.1f} s, "
          f"closed loop {plan_wall['closed-loop']:.1f} s")
    phases = sorted({p for p, _ in tm.exclusive}, key=lambda p: list(dict.fromkeys(k[0] for k in tm.exclusive)).index(p))
    for ph in phases:
        rows = sorted(((lab, s) for (p, lab), s in tm.exclusive.items() if p == ph), key=lambda r: -r[1])
        total = sum(s for _, s in rows)
        print(f"  {ph}: {total:.1f} s")
        for lab, s in rows:
            print(f"    {lab:48s} {s:8.2f} s  {100 * s / max(total, 1e-12):5.1f} %  ({tm.calls[(ph, lab)]} calls)")


# ---------------------------------------------------------------------------------- against
def _worktree(rev: str, where: str) -> str:
    path = os.path.join(where, "tree")
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", path, rev], check=True)
    return path


def _start_child(tree: str, system_name: str, folder: str, budget: dict[str, Any], threads: int) -> subprocess.Popen:
    """Start the child (`CHILD`) in ``tree`` on the data of ``folder``; it writes ``times.json`` and
    ``controls.npz`` there."""
    script = os.path.join(folder, "child.py")
    Path(script).write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": str(threads)}
    return subprocess.Popen([sys.executable, script, system_name, folder, json.dumps(budget), str(threads)], cwd=tree,
                            env=env)


def _child_result(process: subprocess.Popen, folder: str) -> dict[str, Any]:
    """Wait for a child; its seconds (training, each execution's planning) and controls."""
    if process.wait() != 0:
        raise subprocess.CalledProcessError(process.returncode, process.args)
    times = json.loads(Path(folder, "times.json").read_text())
    controls = np.load(os.path.join(folder, "controls.npz"))
    return {"times": times, "controls": {k: controls[k] for k in controls.files}}


def _fmt(x: np.ndarray) -> str:
    se = float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")
    return f"{np.mean(x):.3e} ± {se:.1e}"


def against(system_name: str, rev: str, train_size: int, tasks: int, seed: int, budget: dict[str, Any],
            threads: int, model_seed: int | None = None, this_budget: dict[str, Any] | None = None,
            json_path: str | None = None, parallel: bool = False, records: dict[str, dict[str, Any]] | None = None) -> None:
    """Time this tree and ``rev`` on the same data and tasks (drawn with ``seed``), each model
    trained with ``model_seed`` (default ``seed``); print times, ratios and accuracies.

    ``budget`` holds SEDCConfig fields for both trees, ``this_budget`` fields for this tree only
    (on top of ``budget``). ``json_path``: also write each tree's figures in `bench/sedc.py`'s
    ``--json`` form (this tree's there, ``rev``'s with ``-REV`` before the suffix), keyed by
    system in ``records`` so that several systems share the two files. ``parallel``: run the two
    trees at the same time (one process each, for a machine with a core for each) instead of one
    after the other."""
    this_budget = {**budget, **(this_budget or {})}
    model_seed = seed if model_seed is None else model_seed
    import dynamics

    system = dynamics.make(system_name)
    data = system.dataset(train_size, seed=seed)
    y0, yf = system.tasks(tasks, seed=seed)
    label = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], check=True, capture_output=True,
                           text=True).stdout.strip()
    records = {} if records is None else records
    paths = {"this tree": json_path, label: _suffixed(json_path, label)} if json_path else {}
    running: list[tuple[str, subprocess.Popen, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        tree = _worktree(rev, tmp)
        try:
            results: dict[str, dict[str, Any]] = {}
            for name, where in (("this tree", str(ROOT)), (label, tree)):
                folder = os.path.join(tmp, name.replace(" ", "_"))
                os.makedirs(folder)
                np.savez(os.path.join(folder, "data.npz"), y=data.y, u=data.u, y0=y0, yf=yf,
                         seed=model_seed)
                running.append((name, _start_child(where, system_name, folder,
                                                   this_budget if name == "this tree" else budget, threads), folder))
                if not parallel:
                    results[name] = _child_result(running[-1][1], folder)
                    _record(records.setdefault(name, {}), system_name, results[name], system, y0, yf, paths.get(name))
            for name, process, folder in running:
                if name not in results:
                    results[name] = _child_result(process, folder)
                    _record(records.setdefault(name, {}), system_name, results[name], system, y0, yf, paths.get(name))
        finally:
            for _, process, _ in running:
                if process.poll() is None:
                    process.kill()
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", tree], check=False)
    extra = {k: v for k, v in this_budget.items() if budget.get(k, object()) != v}
    print(f"\n{system_name}: this tree{f' (with {extra})' if extra else ''} against {label}; sedc, preset cpu "
          f"{budget or ''}, {train_size} trajectories, "
          f"{tasks} tasks, {threads} thread(s), data seed {seed}, model seed {model_seed}"
          f"{', both trees at once' if parallel else ''}")
    a, b = results["this tree"], results[label]
    print(f"  training: {a['times']['train_seconds']:.1f} s against {b['times']['train_seconds']:.1f} s "
          f"({b['times']['train_seconds'] / a['times']['train_seconds']:.2f}x faster)")
    pa, pb = (r["times"].get("phases", {}) for r in (a, b))
    for phase in dict.fromkeys([*pa, *pb]):
        print(f"    {phase:20s} {pa.get(phase, float('nan')):8.1f} s against {pb.get(phase, float('nan')):8.1f} s")
    for execution in ("open-loop", "closed-loop"):
        print(f"  planning {execution}: {a['times'][execution]:.1f} s against {b['times'][execution]:.1f} s "
              f"({b['times'][execution] / a['times'][execution]:.2f}x faster)")
        for name in results:
            ev = records[name][system_name][execution]
            print(f"    {name:10s} target loss {_fmt(np.asarray(ev['target_losses']))}, energy {_fmt(np.asarray(ev['energies']))}")


def _suffixed(path: str, label: str) -> str:
    """``path`` with ``-label`` before its suffix."""
    stem, suffix = os.path.splitext(path)
    return f"{stem}-{label}{suffix}"


def _record(record: dict[str, Any], system_name: str, result: dict[str, Any], system: Any, y0: np.ndarray,
            yf: np.ndarray, json_path: str | None) -> None:
    """Re-simulate one tree's controls in ``system`` (this tree's `dynamics.evaluate`) and put its
    figures into ``record[system_name]`` in `bench/sedc.py`'s ``--json`` form (training seconds
    and, as ``train_phases``, the seconds of its phases; per execution the mean target loss and
    energy, the per-task lists and the planning seconds);
    write ``record`` to ``json_path`` after each tree, so a run stopped during the second keeps
    the first."""
    from dynamics.metrics import evaluate

    entry = record[system_name] = {"train_seconds": result["times"]["train_seconds"],
                                   "train_phases": result["times"].get("phases", {})}
    for execution in ("open-loop", "closed-loop"):
        ev = evaluate(system, y0, yf, result["controls"][execution])
        losses, energies = (np.asarray(ev[k], dtype=float) for k in ("target_loss", "energy"))
        entry[execution] = {"target_loss": float(losses.mean()), "energy": float(energies.mean()),
                            "plan_seconds": result["times"][execution], "target_losses": losses.tolist(),
                            "energies": energies.tolist()}
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(record, indent=1))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("systems", nargs="*", help=f"any of {', '.join(SYSTEMS)} (default: all)")
    p.add_argument("--against", default=None, metavar="REV", help="git revision to time this tree against")
    p.add_argument("--no-profile", action="store_true", help="skip the profile")
    p.add_argument("--train-size", type=int, default=2000)
    p.add_argument("--tasks", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="seed of the data and tasks (default 0)")
    p.add_argument("--model-seed", type=int, default=None,
                   help="--against: seed of both trees' models, with the data and tasks of --seed (default: --seed)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of every run (default 1)")
    p.add_argument("--budget", type=budget_item, action="append", default=[], metavar="FIELD=VALUE",
                   help="SEDCConfig field for both trees (e.g. --budget train_steps=500); repeatable")
    p.add_argument("--set", dest="this_set", type=budget_item, action="append", default=[], metavar="FIELD=VALUE",
                   help="SEDCConfig field for this tree (and the profile) only, on top of --budget; repeatable")
    p.add_argument("--parallel", action="store_true",
                   help="--against: run both trees at once, one process each (each then runs beside the other); "
                        "default one after the other")
    p.add_argument("--json", default=None, metavar="FILE",
                   help="--against: write this tree's figures to FILE and REV's to FILE with -REV before its suffix, "
                        "in bench/sedc.py's --json form (compare them with bench/sedc.py --compare)")
    args = p.parse_args(argv)
    args.systems = args.systems or list(SYSTEMS)  # argparse checks a list default against choices as one value
    if not set(args.systems) <= set(SYSTEMS):
        p.error(f"systems: any of {', '.join(SYSTEMS)}; got {' '.join(args.systems)}")
    budget = dict(args.budget)
    this_set = dict(args.this_set)
    records: dict[str, dict[str, Any]] = {}
    import torch

    torch.set_num_threads(args.threads)
    for system_name in args.systems:
        if not args.no_profile:
            profile(system_name, args.train_size, args.tasks, args.seed, {**budget, **this_set})
        if args.against:
            against(system_name, args.against, args.train_size, args.tasks, args.seed, budget, args.threads,
                    args.model_seed, this_set, args.json, args.parallel, records)


if __name__ == "__main__":
    main()
