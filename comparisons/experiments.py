"""The paper's experiments on top of `harness.compare` (DESIGN section 7).

Each experiment is a grid of comparisons (rows), written to ``out`` as ``results.json``,
``results.md`` (the table, with the command that made it) and a PNG plot; each row's own
compare outputs go to ``out/<row>/``.

Training-set sizes: ``fraction`` is relative to the *full* size of the preset,
`full_size(system, preset)`: the paper's size (``system.default_train_size``, or 20 000 for a
card without one) with preset ``paper``, 5 000 with ``cpu`` and 100 with ``smoke``.

Where the work runs: every experiment takes ``jobs`` and ``threads`` (a local pool) or an
``executor`` (`comparisons.executors`, e.g. Ray) and hands them to `run_grid` (the rows),
`harness.compare` (``additions``: its methods) or its own variants (``linear_check``).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

import dynamics

from . import methods as registry
from .executors import Executor, Task, chosen
from .harness import CompareRun, check_out, compare, load_controls, run_compares, write_json, write_text
from .plots import bar_plot, line_plot, save_figure
from .tables import additions_markdown, grid_markdown, linear_check_markdown, score_cell  # noqa: F401 (re-exported)

PAPER_SIZE = 20_000
FULL_SIZES = {"smoke": 100, "cpu": 5_000}
TASKS = {"smoke": 4, "cpu": 50, "paper": 50}
CPU_TRAIN = 2_000


def _tasks(n_tasks: int | None, preset: str) -> int:
    """``n_tasks``, or the preset's default (`TASKS`) when None (0 is an error, not a default)."""
    return TASKS[preset] if n_tasks is None else n_tasks


def full_size(system: dynamics.ControlSystem, preset: str) -> int:
    """The 100 % training-set size of a preset (see the module docstring)."""
    paper = int(getattr(system, "default_train_size", PAPER_SIZE))
    return paper if preset == "paper" else min(paper, FULL_SIZES.get(preset, FULL_SIZES["cpu"]))


def default_train_size(system: dynamics.ControlSystem, preset: str) -> int:
    """`compare`'s default: 10 % of the paper's size (capped at 2 000 for cpu, 64 for smoke)."""
    paper = int(getattr(system, "default_train_size", PAPER_SIZE))
    if preset == "paper":
        return paper
    return 64 if preset == "smoke" else min(CPU_TRAIN, paper // 10)


@dataclass
class Row:
    """One comparison of a grid: a label, its system, methods, training size and transform."""

    label: str
    system: dynamics.ControlSystem
    methods: list[str]
    train_size: int
    data_transform: Callable[[dynamics.Trajectories, int], dynamics.Trajectories] | None = None
    tasks: tuple[np.ndarray, np.ndarray] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def run_grid(
    name: str,
    rows: list[Row],
    out: Path,
    command: str,
    preset: str,
    seeds: list[int],
    n_tasks: int,
    task_seed: int,
    progress: Callable[[str], None] | None = print,
    jobs: int = 1,
    threads: int = 1,
    budget: dict[str, Any] | None = None,
    resume: bool = False,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """Run every row's comparison and write the grid's results.json and results.md;
    ``budget``: `sedc.SEDCConfig` fields replacing the preset's in the diffusion methods.

    Each row is a `harness.compare` run in ``out/<row>/``, on disk method by method. In this
    process (``jobs = 1``, no ``executor``) the rows run one after another; with ``jobs``
    worker processes of ``threads`` torch threads, or on ``executor``, every row's (seed,
    method group) tasks go out at once (`harness.run_compares`), with the numbers of one
    process. ``resume=True`` resumes every row (`harness.RunStore`). A fresh run removes the
    row folders that an earlier grid in ``out`` listed and this one does not have (and
    nothing else)."""
    if isinstance(n_tasks, bool) or not isinstance(n_tasks, (int, np.integer)) or n_tasks < 1:
        raise ValueError(f"n_tasks must be a positive int; got {n_tasks!r}")
    out = check_out(out)
    if not resume:
        _remove_stale_rows(out, {row.label for row in rows})
    table: dict[str, Any] = {"experiment": name, "command": command, "preset": preset, "seeds": seeds, "n_tasks": n_tasks,
                             **({"budget": dict(budget)} if budget else {}), "rows": {}}
    tasks = [row.tasks if row.tasks is not None else row.system.tasks(n_tasks, seed=task_seed) for row in rows]
    with chosen(executor, jobs, threads) as ex:
        if ex.inline:
            comps = [compare(row.system, row.methods, row.train_size, y0, yf, seeds=seeds, preset=preset, out=out / row.label,
                             progress=progress, data_transform=row.data_transform, plots=False, budget=budget, resume=resume,
                             executor=ex) for row, (y0, yf) in zip(rows, tasks)]
        else:
            runs = [CompareRun(row.system, row.methods, row.train_size, y0, yf, seeds, preset, out / row.label, progress,
                               row.data_transform, False, budget, resume, ex, label=f"{name} {row.label}")
                    for row, (y0, yf) in zip(rows, tasks)]
            try:
                run_compares(runs, ex, progress)
            except KeyboardInterrupt:
                for run in runs:
                    run.interrupted()
                raise
            comps = [run.finish() for run in runs]
    for row, comp in zip(rows, comps):
        table["rows"][row.label] = {"system": row.system.name, "params": row.system.params, "train_size": row.train_size, **row.extra, "methods": comp.summary["methods"]}
    write_json(out / "results.json", table)
    write_text(out / "results.md", grid_markdown(table))
    return table


def _remove_stale_rows(out: Path, labels: set[str]) -> None:
    """Delete the row folders of an earlier grid in ``out`` (listed in its results.json) that
    are not among ``labels``: they would pass for rows of this run."""
    path = out / "results.json"
    try:
        old = json.loads(path.read_text()) if path.exists() else {}
    except ValueError:
        old = {}
    rows = old.get("rows") if isinstance(old, dict) else None
    for label in rows if isinstance(rows, dict) else ():
        folder = out / label
        ours = folder.resolve().parent == out.resolve() and folder.is_dir()
        if label not in labels and ours and ((folder / "run.json").exists() or (folder / "results.json").exists()):
            shutil.rmtree(folder)


def _metric(table: dict[str, Any], label: str, method: str, key: str = "target_loss") -> float | None:
    s = table["rows"][label]["methods"].get(method)
    return None if s is None or s["status"] != "ok" else s[key]


# ----------------------------------------------------------------------------- experiments
def sweep(system: dynamics.ControlSystem, methods: list[str], out: Path, command: str, preset: str = "cpu",
          seeds: list[int] = [0], n_tasks: int | None = None, fractions: tuple[float, ...] = (0.01, 0.05, 0.1, 0.2, 1.0),
          progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
          budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """Sample efficiency: every method at each fraction of the full training size."""
    full = full_size(system, preset)
    rows = [Row(f"{100 * f:g}%", system, methods, max(2, int(round(f * full))), extra={"fraction": f}) for f in fractions]
    table = run_grid("sweep", rows, out, command, preset, seeds, _tasks(n_tasks, preset), seeds[0], progress, jobs, threads, budget, resume, executor)
    sizes = [r.train_size for r in rows]
    series = {m: [_metric(table, r.label, m) or np.nan for r in rows] for m in methods}
    line_plot(out / "sweep.png", sizes, series, f"{system.name}: sample efficiency", "training trajectories", "mean target loss [state units²]", logx=True)
    return table


def ablate(system: dynamics.ControlSystem, out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0],
           n_tasks: int | None = None, progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
           budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """Full SEDC against w/o DSD, w/o DMD, w/o GSF at 10 % and 100 % of the full size."""
    methods = ["sedc", "sedc-no-dsd", "sedc-no-dmd", "sedc-no-gsf"]
    full = full_size(system, preset)
    rows = [Row(f"{100 * f:g}%", system, methods, max(2, int(round(f * full))), extra={"fraction": f}) for f in (0.1, 1.0)]
    table = run_grid("ablate", rows, out, command, preset, seeds, _tasks(n_tasks, preset), seeds[0], progress, jobs, threads, budget, resume, executor)
    bar_plot(out / "ablate.png", [r.label for r in rows], {m: [_metric(table, r.label, m) for r in rows] for m in methods},
             f"{system.name}: ablation", "mean target loss [state units²]")
    return table


def dmd_gamma(out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0], n_tasks: int | None = None,
              gammas: tuple[float, ...] = (1.0, 2.0, 4.0), train_size: int | None = None,
              progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
              budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """Kuramoto coupling γ ∈ {1, 2, 4}: DMD with O1 + O2 (`sedc`) against O1 only (`sedc-linear`)."""
    methods = ["sedc", "sedc-linear"]
    rows = []
    for g in gammas:
        system = dynamics.make("kuramoto", gamma=g)
        rows.append(Row(f"gamma={g:g}", system, methods, train_size or default_train_size(system, preset), extra={"gamma": g}))
    table = run_grid("dmd-gamma", rows, out, command, preset, seeds, _tasks(n_tasks, preset), seeds[0], progress, jobs, threads, budget, resume, executor)
    line_plot(out / "dmd_gamma.png", list(gammas), {m: [_metric(table, r.label, m) or np.nan for r in rows] for m in methods},
              "kuramoto: DMD modes against coupling γ", "coupling γ [1/s]", "mean target loss [rad²]")
    return table


def dmd_order(out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0], n_tasks: int | None = None,
              train_size: int | None = None, progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
              budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """Oscillators of order 1, 2, 3: single U-Net (`sedc-no-dmd`), DMD (`sedc`), O1 only (`sedc-linear`)."""
    methods = ["sedc-no-dmd", "sedc", "sedc-linear"]
    rows = []
    for label, name in (("linear", "oscillator"), ("quadratic", "oscillator_quadratic"), ("cubic", "oscillator_cubic")):
        system = dynamics.make(name)
        rows.append(Row(label, system, methods, train_size or default_train_size(system, preset)))
    table = run_grid("dmd-order", rows, out, command, preset, seeds, _tasks(n_tasks, preset), seeds[0], progress, jobs, threads, budget, resume, executor)
    bar_plot(out / "dmd_order.png", [r.label for r in rows], {m: [_metric(table, r.label, m) for r in rows] for m in methods},
             "oscillators: DMD against nonlinearity order", "mean target loss [state units²]")
    return table


def noise(system: dynamics.ControlSystem, out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0],
          n_tasks: int | None = None, sigmas: tuple[float, ...] = (0.0, 1e-3, 1e-2, 1e-1), methods: list[str] | None = None,
          train_size: int | None = None, progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
          budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """Observation noise on the training states: ``y_obs = y + σ ε``, ε ~ N(0, I), drawn per
    seed; the controls are kept. Scores re-simulate in the noiseless system as always."""
    methods = methods or ["sedc"]
    rows = []
    for s in sigmas:
        def transform(data: dynamics.Trajectories, seed: int, _s: float = s) -> dynamics.Trajectories:
            if _s == 0.0:
                return data
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
            return dynamics.Trajectories(data.y + _s * rng.standard_normal(data.y.shape), data.u)
        rows.append(Row(f"sigma={s:g}", system, methods, train_size or default_train_size(system, preset), data_transform=transform, extra={"sigma": s}))
    table = run_grid("noise", rows, out, command, preset, seeds, _tasks(n_tasks, preset), seeds[0], progress, jobs, threads, budget, resume, executor)
    xs = [max(s, 1e-4) for s in sigmas]
    line_plot(out / "noise.png", xs, {m: [_metric(table, r.label, m) or np.nan for r in rows] for m in methods},
              f"{system.name}: observation noise on training states (σ = 0 drawn at 1e-4)", "noise σ [state units]",
              "mean target loss [state units²]", logx=True)
    return table


#: The jellyfish experiment's methods at 100 % of the data (the paper's jellyfish table: SEDC,
#: DecisionDiffuser, AdaptDiffuser, DiffPhyCon), as published and with the toolkit's planner,
#: and SEDC closed loop.
JELLYFISH_METHODS = ("sedc", "sedc-cl", "sedc-paper", "decision-diffuser", "adaptdiffuser", "diffphycon",
                     "decision-diffuser-toolkit", "adaptdiffuser-toolkit", "diffphycon-toolkit")
#: Its methods at 20 % (the paper's second jellyfish table: SEDC against DecisionDiffuser).
JELLYFISH_SMALL = ("sedc", "decision-diffuser", "decision-diffuser-toolkit")
#: Tasks (the first of the experiment's) that ``gradient-oracle`` plans, one L-BFGS run each.
JELLYFISH_REFERENCE_TASKS = 4


def jellyfish(system: dynamics.ControlSystem, out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0],
              n_tasks: int | None = None, methods: tuple[str, ...] | list[str] = JELLYFISH_METHODS,
              small_methods: tuple[str, ...] | list[str] = JELLYFISH_SMALL, reference_tasks: int = JELLYFISH_REFERENCE_TASKS,
              train_size: int | None = None, progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
              budget: dict[str, Any] | None = None, resume: bool = False, executor: Executor | None = None) -> dict[str, Any]:
    """The seed paper's two jellyfish tables, on ``system`` (a `dynamics.Jellyfish`).

    Rows, all on the same ``n_tasks`` tasks (`Jellyfish.tasks` of the first seed):

    * ``100%``: ``methods`` trained on ``train_size`` trajectories (default
      `default_train_size`: 2 000 at preset cpu, the paper's 20 000 at preset paper);
    * ``20%``: ``small_methods`` on a fifth of them (the first rows of the same stream, so
      `Jellyfish.dataset` slices the larger cached set);
    * ``reference``: ``gradient-oracle`` (`classical.GradientOracle`, L-BFGS through the
      solver) on the first ``reference_tasks`` tasks (0: no such row).

    Then ``flow.png`` (`plots.flow_figure`): the flow under SEDC's plan of the first task, from
    its saved controls (the 100 % row's ``sedc``, or its first method that ran; none: no figure)."""
    if not isinstance(system, dynamics.Jellyfish):
        raise ValueError(f"the jellyfish experiment needs a dynamics.Jellyfish system; got {type(system).__name__}")
    if isinstance(reference_tasks, bool) or not isinstance(reference_tasks, int) or reference_tasks < 0:
        raise ValueError(f"reference_tasks must be an int >= 0; got {reference_tasks!r}")
    n = _tasks(n_tasks, preset)
    size = default_train_size(system, preset) if train_size is None else int(train_size)
    if size < 10:
        raise ValueError(f"train_size must be at least 10 (its fifth trains the 20 % row); got {size}")
    y0, yf = system.tasks(n, seed=seeds[0])
    rows = [Row("100%", system, list(methods), size, tasks=(y0, yf), extra={"fraction": 1.0}),
            Row("20%", system, list(small_methods), size // 5, tasks=(y0, yf), extra={"fraction": 0.2})]
    rows = [row for row in rows if row.methods]
    k = min(reference_tasks, n)
    if k:
        rows.append(Row("reference", system, ["gradient-oracle"], size, tasks=(y0[:k], yf[:k]), extra={"tasks": k}))
    table = run_grid("jellyfish", rows, out, command, preset, seeds, n, seeds[0], progress, jobs, threads, budget, resume, executor)
    from .plots import flow_figure

    done = table["rows"].get("100%", {}).get("methods", {})
    ran = [m for m in ("sedc", *methods) if done.get(m, {}).get("status") == "ok" and (out / "100%" / "controls" / f"{m}.npz").exists()]
    if ran:
        saved = load_controls(out / "100%" / "controls" / f"{ran[0]}.npz")
        flow_figure(system, saved["y0"][0], saved["u"][0], saved["yf"][0], out / "flow.png",
                    f"{system.name}: the flow under {ran[0]}'s plan of task 0 (target loss {float(saved['target_loss'][0]):.3g})")
    return table


def swing(out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0], n_tasks: int | None = None,
          methods: list[str] | None = None, train_size: int | None = None,
          progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
          budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """New England 39-bus recovery after a fault: SEDC against DecisionDiffuser and the others."""
    system = dynamics.make("swing39")
    methods = methods or ["sedc", "decision-diffuser", "pid", "oracle"]
    row = Row("swing39", system, methods, train_size or default_train_size(system, preset))
    table = run_grid("swing", [row], out, command, preset, seeds, _tasks(n_tasks, preset), seeds[0], progress, jobs, threads, budget, resume, executor)
    # frequency deviations of task 0 over time, per method
    from .plots import plt

    fig, axes = plt.subplots(1, len(methods), figsize=(3.4 * len(methods), 3.2), squeeze=False)
    t = np.arange(system.horizon + 1) * system.dt
    for ax, m in zip(axes[0], methods):
        with np.load(out / "swing39" / "controls" / f"{m}.npz") as f:
            if "y" in f:
                ax.plot(t, f["y"][0, :, 9:], lw=1)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel("time after clearing t [s]")
        ax.set_ylabel("ω_i [rad/s]")
    fig.suptitle("swing39: generator frequency deviations, task 0")
    save_figure(fig, out / "swing.png")
    return table


def _linear_variant(system: dynamics.LinearSystem, variant: str, data: dynamics.Trajectories, y0: np.ndarray,
                    yf: np.ndarray, star: np.ndarray, j_star: np.ndarray, preset: str, seed: int,
                    progress: bool, budget: dict[str, Any] | None = None) -> list[dict[str, float]]:
    """One linear-check variant: fit with GSF, scoring the tasks after round 0 and every round."""
    import sedc
    from dynamics.metrics import evaluate

    n_tasks = y0.shape[0]
    model = sedc.from_name(variant, system, preset=preset, seed=seed, budget=budget)
    rounds: list[dict[str, float]] = []

    def record(round_index: int, m: Any) -> None:
        def scores(lam: float | None) -> tuple[dict[str, np.ndarray], np.ndarray]:
            u = m.plan(y0, yf, guidance_scale=lam).u
            err = np.linalg.norm((u - star).reshape(n_tasks, -1), axis=1) / np.linalg.norm(star.reshape(n_tasks, -1), axis=1)
            return evaluate(system, y0, yf, u), err

        free, free_err = scores(0.0)  # what the model learned: its own distribution, no guidance
        guided, guided_err = scores(None)  # the configured guidance (and, for sedc, the final descent steps)
        row = {"round": round_index,
               "J_over_Jstar_unguided": float((free["energy"] / j_star).mean()),
               "relative_control_error_unguided": float(free_err.mean()),
               "target_loss_unguided": float(free["target_loss"].mean()),
               "J_over_Jstar": float((guided["energy"] / j_star).mean()), "relative_control_error": float(guided_err.mean()),
               "energy": float(guided["energy"].mean()), "target_loss": float(guided["target_loss"].mean())}
        rounds.append(row)
        if progress:
            print(f"[linear-check {variant}] round {round_index}: unguided J/J* {row['J_over_Jstar_unguided']:.4f}, "
                  f"rel. error {row['relative_control_error_unguided']:.3g}; guided J/J* {row['J_over_Jstar']:.4f}, "
                  f"rel. error {row['relative_control_error']:.3g}, target loss {row['target_loss']:.3g}", file=sys.stderr, flush=True)

    model.fit(data, on_round=record)
    return rounds


def linear_check(system: dynamics.LinearSystem, out: Path, command: str, preset: str = "cpu", seed: int = 0,
                 n_tasks: int | None = None, train_size: int | None = None, variants: tuple[str, ...] = ("sedc", "sedc-linear"),
                 progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
                 budget: dict[str, Any] | None = None, executor: Executor | None = None) -> dict[str, Any]:
    """SEDC's controls and DMD's linear mode O1 against the analytic minimum-energy control.

    On a `LinearSystem` the exact optimum ``u*`` (`classical.MinimumEnergy`, ZOH-exact) and its
    energy ``J*`` are known for every task. After SEDC's initial training (round 0) and after
    each GSF round the harness plans the tasks and records, as means over tasks:

    * first what the model learned, sampled without guidance (λ = 0, its own distribution, which
      GSF fine-tunes towards the guided plans): the energy ratio ``J / J*``, the relative
      control error ``‖u − u*‖ / ‖u*‖`` (Frobenius norm over the horizon; for ``sedc-linear``
      this is DMD's linear mode O1 against the analytic control) and the re-simulated target loss;
    * then the same with the method's configured guidance, labelled as guided: with the
      toolkit's final descent steps on constraint-projected plans it reaches J* by
      optimisation through the inverse model, whatever the model learned.

    Variants: ``sedc`` (O1 + O2) and ``sedc-linear`` (O1 only), both with GSF; with
    ``jobs > 1`` they train side by side in worker processes of ``threads`` torch threads, or
    as tasks on ``executor`` (the same numbers as one process; a variant that fails raises
    RuntimeError once the others have finished). Progress lines go to standard error.
    """
    import classical

    if not isinstance(system, dynamics.LinearSystem):
        raise ValueError(f"linear-check needs a LinearSystem (e.g. oscillator, rank_deficient); got {system.name!r}")
    n_tasks = _tasks(n_tasks, preset)
    if isinstance(n_tasks, bool) or not isinstance(n_tasks, (int, np.integer)) or n_tasks < 1:
        raise ValueError(f"n_tasks must be a positive int; got {n_tasks!r}")
    out = check_out(out)
    budget = registry.check_budget(budget, preset)
    y0, yf = system.tasks(n_tasks, seed=seed)
    star = classical.MinimumEnergy(system).plan(y0, yf).u
    j_star = system.energy(star)
    data = system.dataset(train_size or default_train_size(system, preset), seed=seed)
    table: dict[str, Any] = {"experiment": "linear-check", "command": command, "system": system.name, "params": system.params,
                             "preset": preset, "seed": seed, "n_tasks": n_tasks, "train_size": len(data),
                             "min_energy": {"energy": float(j_star.mean())}, **({"budget": dict(budget)} if budget else {}),
                             "variants": {}}
    args = [(system, v, data, y0, yf, star, j_star, preset, seed, progress is not None, budget) for v in variants]
    with chosen(executor, jobs, threads) as ex:
        if ex.inline:
            rounds = [_linear_variant(*a) for a in args]
        else:
            tasks = [Task(v, _linear_variant, a, f"linear-check {system.name} {v}") for v, a in zip(variants, args)]
            with contextlib.closing(ex.run(tasks, progress)) as outcomes:
                got = {o.key: o for o in outcomes}
            failed = [f"{v}: {got[v].error}" for v in variants if not got[v].ok]
            if failed:
                raise RuntimeError(f"linear-check on {system.name}: variant {'; '.join(failed)}")
            rounds = [got[v].value for v in variants]
    for variant, r in zip(variants, rounds):
        table["variants"][variant] = {"rounds": r}
    write_json(out / "results.json", table)
    write_text(out / "results.md", linear_check_markdown(table))
    xs = [r["round"] for r in table["variants"][variants[0]]["rounds"]]
    series = {}
    for v in variants:
        series[f"{v}, learned (λ = 0)"] = [r["J_over_Jstar_unguided"] for r in table["variants"][v]["rounds"]]
        series[f"{v}, guided"] = [r["J_over_Jstar"] for r in table["variants"][v]["rounds"]]
    line_plot(out / "linear_check.png", xs, series,
              f"{system.name}: SEDC energy against the analytic minimum", "GSF round (0 = before fine-tuning)", "mean J / J*", logy=True)
    return table


def addition_steps() -> list[tuple[str, str]]:
    """The additions experiment's rows: ``(label, method)`` from ``sedc-paper`` adding one of
    `sedc.ADDITIONS` at a time, cumulatively, up to ``sedc`` (the last row, whose config is
    ``sedc-paper`` with every addition)."""
    import sedc

    rows, done = [("sedc-paper", "sedc-paper")], []
    for a in sedc.ADDITIONS:
        done.append(a)
        rows.append((f"+ {a}", "sedc" if len(done) == len(sedc.ADDITIONS) else "sedc-paper+" + "+".join(done)))
    return rows


def additions(system: dynamics.ControlSystem, out: Path, command: str, preset: str = "cpu", seeds: list[int] = [0],
              n_tasks: int | None = None, train_size: int | None = None, oracle: bool = True,
              progress: Callable[[str], None] | None = print, jobs: int = 1, threads: int = 1,
              budget: dict[str, Any] | None = None, resume: bool = False,
          executor: Executor | None = None) -> dict[str, Any]:
    """What each of the toolkit's additions buys: ``sedc-paper`` (SEDC as published), then one
    addition more per row (`addition_steps`) up to ``sedc``, all on the same data and tasks,
    open loop (the paper's protocol); with ``oracle`` the true-model optimum's energy J* on the
    same tasks (`classical.NonlinearMPC` open loop), so that each row reads as energy / J*.

    Rows that differ only in how they sample share their initial training (`harness.run_method`);
    each runs its own GSF rounds. Writes results.json (``rows``: label → the method's summary
    entry, plus ``oracle``), results.md and additions.png (target loss and energy / J* per row)."""
    steps = addition_steps()
    methods = [m for _, m in steps] + (["oracle"] if oracle else [])
    n_tasks = n_tasks or TASKS[preset]
    y0, yf = system.tasks(n_tasks, seed=seeds[0])
    size = train_size or default_train_size(system, preset)
    comp = compare(system, methods, size, y0, yf, seeds=seeds, preset=preset, out=out, progress=progress, plots=False,
                   jobs=jobs, threads=threads, budget=budget, resume=resume, executor=executor)
    ms = comp.summary["methods"]
    table: dict[str, Any] = {"experiment": "additions", "command": command, "system": system.name, "params": system.params,
                             "preset": preset, "seeds": seeds, "n_tasks": n_tasks, "train_size": size,
                             **({"budget": dict(budget)} if budget else {}),
                             "rows": {label: {"method": m, **ms[m]} for label, m in steps},
                             "oracle": ms.get("oracle")}
    write_json(out / "results.json", table)
    write_text(out / "results.md", additions_markdown(table))
    labels = [label for label, _ in steps]
    j_star = (table["oracle"] or {}).get("energy") if (table["oracle"] or {}).get("status") == "ok" else None
    series = {"target loss": [table["rows"][k]["target_loss"] if table["rows"][k]["status"] == "ok" else np.nan for k in labels]}
    if j_star:
        series["energy / J*"] = [table["rows"][k]["energy"] / j_star if table["rows"][k]["status"] == "ok" else np.nan for k in labels]
    bar_plot(out / "additions.png", labels, series, f"{system.name}: sedc-paper plus one addition at a time", "mean (log scale)")
    return table
