"""`report`: regenerate the reproduction page, every table beside the seed paper's numbers.

``python -m comparisons report --preset cpu`` runs the report's **units** (`UNITS`: one per
system of the main comparison, of the ablation and of the noise study; one for each other
experiment) into ``docs/results/<unit>/`` (results.json, results.md, plots) and writes
``docs/results/README.md``: per table the command, preset and seeds, our numbers, the paper's
and their ratio; a summary per system stating whether SEDC beats every baseline that ran, by
how much, and its energy against the true-model oracle; and the time every unit took.

Every number on the page comes from the units' runs; nothing is typed in except the paper's
values (`comparisons.paper`). The systems follow this toolkit's cards, which fix details the
paper leaves open, so absolute numbers need not match the paper's.

**Resuming.** Each finished unit leaves ``<out>/units/<unit>.json``: its data, its seconds,
when it finished, the settings (preset, seeds, tasks) and `code_version`, a hash of every
source file that can change a number. ``--resume`` keeps a unit whose record matches the
current settings and code and runs the rest, so a long report can be produced in several
sittings without mixing code versions; without it the folder is emptied and everything
runs. The page's time is the sum of the units' own seconds.

**Where.** Units run in this process, side by side in local processes (``--units-at-once``),
or as tasks on an executor (``--executor ray``; `report`): the numbers are the same. Each
unit's record names the node it ran on, and the page's per-unit table shows it. A unit that
fails is named on the page instead of shown, and ``--resume`` runs it.

**Budget.** The main comparison runs the methods of the paper's main table, the NMPC and the
oracle (`MAIN_METHODS`; `LEFT_OUT` drops the NMPC from swing39's at preset cpu); SEDC's
variants appear in the ablation. `TASKS` may give a unit fewer tasks than the preset's (the
burgers oracle takes minutes per task), and `BUDGETS` shortens its diffusion methods' training
(`REDUCED`, `LEAN`, `LINEAR`); the page names each unit's tasks and budget, and its command
reproduces them (``--budget FIELD=VALUE``). At preset cpu these are sized so that the report
without its robustness units takes under three hours on a two-core laptop CPU with
``--units-at-once 2``; the robustness units (full preset cpu, no reduced budget) add about
77 core-minutes.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.linalg

import dynamics
from dynamics.data import atomic_write
from dynamics.metrics import evaluate

from . import experiments, paper, robustness
from . import methods as registry
from .executors import Executor, LocalExecutor, Task, describe_exception, node_name
from .harness import compare, fmt, load_controls, markdown_table, write_json, write_text

SECTIONS = ("main", "additions", "sweep", "ablate", "dmd-gamma", "dmd-order", "rank-deficient", "nonaffine", "noise", "linear-check",
            "robustness", "jellyfish")
MAIN_SYSTEMS = ("pendulum", "kuramoto", "burgers", "swing39")
ABLATE_SYSTEMS = ("burgers", "kuramoto", "pendulum")
NOISE_SYSTEMS = ("kuramoto", "burgers")
ROBUSTNESS_SYSTEMS = ("kuramoto", "pendulum")
#: Systems of the additions experiment (sedc-paper to sedc, one addition at a time).
ADDITIONS_SYSTEMS = ("kuramoto", "pendulum", "swing39", "burgers")
#: Methods of the main comparison: the paper's main table; SEDC's and DecisionDiffuser's
#: closed-loop executions (the same models: RDM, PID and the policies act on the measured state,
#: so SEDC is compared in both executions, each against the methods of its own);
#: then MPC on a forward model learned from the data (the paper's MPC), and the true-model NMPC
#: and oracle (references: the MPC table and the summary's energy ratio). Those that do not
#: apply to a system are left out.
MAIN_METHODS = ("pid", "bppo", "bc", "decision-diffuser", "decision-diffuser-cl", "rdm", "diffphycon", "adaptdiffuser", "sedc",
                "sedc-cl", "learned-mpc", "nmpc", "oracle")
#: Tasks per unit where a preset's default (`experiments.TASKS`) would not fit the report's budget
#: (the burgers oracle takes ~2.5 min per task on one core).
#: The LEAN ablations and noise study plan every model on 20 tasks (planning a burgers model
#: takes ~2.2 s per task on one core, ten models a unit).
#: The jellyfish experiment plans on 20 tasks (the issue's count: each task's start is a
#: simulated flow, and its reference, L-BFGS through the solver, takes minutes per task).
TASKS: dict[str, dict[str, int]] = {"cpu": {"main-burgers": 6, "ablate-burgers": 20, "noise-burgers": 20, "ablate-pendulum": 20,
                                           "additions-burgers": 10, "additions-pendulum": 20, "jellyfish": 20,
                                           "jellyfish-published": 20}}
#: Main-table methods a preset leaves out of a unit: on the 39-bus grid the true-model NMPC
#: takes 15.5 min for 50 tasks on one core (IPOPT re-solves the shrinking-horizon problem at
#: every step), the longest single method of the report, and the paper's MPC table has no swing
#: column; `python -m comparisons compare --system swing39 --methods nmpc` runs it.
#: On the jellyfish the published forms size their U-Nets {1, 2, 4} × D with D = 256 channels
#: (`sedc.config.SIZE_CAP`), tens of times sedc's parameters and several times its training
#: time per step (the README's jellyfish experiment quotes both). The ``jellyfish`` unit keeps
#: one published form, the decision diffuser (the paper's second jellyfish table is SEDC against
#: it), and leaves the others to the unit ``jellyfish-published``, on the same tasks, so that
#: each unit fits one sitting.
LEFT_OUT: dict[str, dict[str, tuple[str, ...]]] = {"cpu": {"main-swing39": ("nmpc",),
                                                           "jellyfish": ("sedc-paper", "adaptdiffuser", "diffphycon")}}
#: Shorter training for the diffusion methods (`sedc.from_name`'s ``budget``: it replaces the
#: preset's fields except where a method fixes them), so that the report fits a two-core machine.
#: At preset cpu one SEDC model with GSF takes 11 min (kuramoto), 49 min (pendulum) and 61 min
#: (burgers) on one core (`python bench/sedc.py`); the main table trains seven learned methods
#: and the ablation seven models per system (``sedc-no-gsf`` takes ``sedc``'s weights from
#: before GSF). Every unit runs on one of these budgets: the kuramoto main table on
#: ``REDUCED`` like every other kuramoto table (its SEDC is then the same model as the noise
#: study's σ = 0 and DMD γ's γ = 1), and linear-check on ``LINEAR`` (``REDUCED``'s steps,
#: with the preset's three GSF rounds that its round-by-round table is about).
#: ``REDUCED`` (kuramoto, swing39, the oscillators, rank_deficient and nonaffine_mimo): 1000 diffusion and 1200 inverse steps,
#: one GSF round of 100 plans and at most 200 fine-tuning steps, instead of 2500, 3000, three
#: rounds of 300 and 400. ``LEAN`` (pendulum and burgers, whose horizon of 128 steps and
#: 128-cell state make each step 4-6× dearer): 600 / 800 steps, one GSF round of 50 plans
#: and 100 fine-tuning steps.
REDUCED: dict[str, Any] = {"train_steps": 1000, "inverse_steps": 1200, "gsf_rounds": 1, "gsf_samples": 100, "gsf_max_steps": 200}
LEAN: dict[str, Any] = {"train_steps": 600, "inverse_steps": 800, "gsf_rounds": 1, "gsf_samples": 50, "gsf_max_steps": 100}
LINEAR: dict[str, Any] = {"train_steps": 1000, "inverse_steps": 1200, "gsf_samples": 100, "gsf_max_steps": 200}
#: ``JELLY`` (the jellyfish: 3 073 observed channels, thirteen models, the published forms' U-Nets of
#: 70-143 M parameters): 400 diffusion and 600 inverse steps, one GSF round of 32 plans and at
#: most 60 fine-tuning steps.
JELLY: dict[str, Any] = {"train_steps": 400, "inverse_steps": 600, "gsf_rounds": 1, "gsf_samples": 32, "gsf_max_steps": 60}
BUDGETS: dict[str, dict[str, dict[str, Any]]] = {
    "cpu": {
        **{u: REDUCED for u in ("main-kuramoto", "main-swing39", "sweep", "dmd-gamma", "dmd-order", "ablate-kuramoto",
                               "noise-kuramoto", "rank-deficient", "nonaffine")},
        "linear-check": LINEAR,
        **{u: LEAN for u in ("main-pendulum", "main-burgers", "ablate-pendulum", "ablate-burgers", "noise-burgers")},
        **{f"additions-{n}": REDUCED for n in ("kuramoto", "swing39")},
        **{f"additions-{n}": LEAN for n in ("pendulum", "burgers")},
        "jellyfish": JELLY,
        "jellyfish-published": JELLY,
    },
}
#: Source folders whose files enter `code_version` (the report's own text and the paper's
#: numbers do not change a measured figure and are left out; nor does where the work runs,
#: `comparisons.executors`, whose executors the tests hold to the same numbers).
_CODE_PACKAGES = ("dynamics", "sedc", "classical", "comparisons")
_PRESENTATION = {"comparisons/report.py", "comparisons/paper.py", "comparisons/cli.py", "comparisons/__main__.py", "comparisons/plots.py",
                 "comparisons/executors.py"}


def code_version() -> str:
    """First 12 hex digits of the SHA-256 over every file of `_CODE_PACKAGES` (path and bytes,
    sorted by path; caches and the presentation modules left out)."""
    import importlib

    h = hashlib.sha256()
    for pkg in _CODE_PACKAGES:
        root = Path(importlib.import_module(pkg).__file__).parent
        for f in sorted(root.rglob("*")):
            rel = f"{pkg}/{f.relative_to(root).as_posix()}"
            if not f.is_file() or "__pycache__" in f.parts or f.suffix == ".pyc" or rel in _PRESENTATION:
                continue
            h.update(rel.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


@dataclass(frozen=True)
class Context:
    """What every unit runs with: ``out`` the report folder, the preset, seeds and default
    task count, worker processes ``jobs`` of ``threads`` torch threads, a progress sink, and
    the diffusion methods' torch ``device`` (None: the preset's, the CPU)."""

    out: Path
    preset: str
    seeds: list[int]
    n_tasks: int
    jobs: int
    threads: int
    progress: Callable[[str], None] | None
    device: str | None = None

    def tasks(self, unit: str) -> int:
        """Tasks of ``unit``: the budget's (`TASKS`) if it names one below ``n_tasks``, else ``n_tasks``."""
        return min(self.n_tasks, TASKS.get(self.preset, {}).get(unit, self.n_tasks))

    def budget(self, unit: str) -> dict[str, Any] | None:
        """The diffusion methods' training budget of ``unit`` (`BUDGETS`, with ``device`` when
        one is set), or None for the preset's own."""
        budget = BUDGETS.get(self.preset, {}).get(unit) or None
        return {**(budget or {}), "device": self.device} if self.device else budget

    def budget_flags(self, unit: str) -> str:
        """`` --budget FIELD=VALUE`` for each field of ``unit``'s budget ('' for none)."""
        return "".join(f" --budget {k}={v}" for k, v in (self.budget(unit) or {}).items())

    def common(self, unit: str) -> str:
        """The command-line options that reproduce ``unit``'s settings."""
        return f"--preset {self.preset} --seeds {','.join(map(str, self.seeds))} --tasks {self.tasks(unit)}{self.budget_flags(unit)}"

    def kw(self, unit: str) -> dict[str, Any]:
        return dict(preset=self.preset, seeds=self.seeds, n_tasks=self.tasks(unit), progress=self.progress,
                    jobs=self.jobs, threads=self.threads, budget=self.budget(unit))


@dataclass(frozen=True)
class Unit:
    """One resumable piece of the report: ``run(ctx) -> data`` (JSON-able), ``render(data) ->``
    markdown; ``section`` is the `SECTIONS` name it belongs to. ``findings(data, folder) ->``
    markdown computes further figures from what the run left in ``folder`` (its saved
    controls: per-task scores, medians), or from the system itself (a zero-control reference)."""

    name: str
    section: str
    run: Callable[[Context], dict[str, Any]]
    render: Callable[[dict[str, Any]], str]
    findings: Callable[[dict[str, Any], Path], str] | None = None


def _ratio(ours: float | None, theirs: float | None) -> str:
    if ours is None or theirs is None or theirs == 0:
        return "—"
    return f"{ours / theirs:.2g}×"


def _scores(folder: Path, methods: list[str], keys: tuple[str, ...] = ("target_loss", "energy", "y0", "yf")
            ) -> dict[str, dict[str, np.ndarray]]:
    """Per method of ``methods`` that left ``folder/controls/<method>.npz``: the arrays
    ``keys`` of it (first seed) — by default its per-task ``target_loss``, ``energy`` (B,) and
    the tasks ``y0``, ``yf`` (B, N); ``"u"`` gives the applied controls (B, T, M)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for m in methods:
        f = folder / "controls" / f"{m}.npz"
        if f.exists():
            z = load_controls(f)
            out[m] = {k: z[k] for k in keys if k in z}
    return out


def _medians(folder: Path, methods: list[str]) -> str:
    """One line: the median per-task target loss of each method (first seed)."""
    sc = _scores(folder, methods)
    if not sc:
        return ""
    return ("Median target loss over the tasks (a mean can be carried by a few tasks): "
            + ", ".join(f"{m} {np.median(v['target_loss']):.3g}" for m, v in sc.items()) + ".\n")


def _stepwise(folder: Path, rows: dict[str, str], alpha: float = 0.05) -> str:
    """A table of what each row changes against the row above it, over the same tasks (first
    seed): median per-task target loss and energy, and for each the two-sided Wilcoxon
    signed-rank test on the per-task pairs (``scipy.stats.wilcoxon``; identical pairs dropped).
    A change reads "lower" or "higher" only where p < ``alpha``, else "same" (p shown); equal
    arrays read "identical". ``rows``: label -> method, in table order. Empty when fewer than
    two rows left controls."""
    import scipy.stats

    sc = _scores(folder, list(rows.values()))
    labels = [k for k, m in rows.items() if m in sc]
    if len(labels) < 2:
        return ""

    def verdict(a: np.ndarray, b: np.ndarray) -> str:
        if np.array_equal(a, b):
            return "identical"
        p = scipy.stats.wilcoxon(b, a).pvalue
        word = ("lower" if np.median(b - a) < 0 else "higher") if p < alpha else "same"
        return f"{word} (p = {p:.2g})"

    lines = [f"Each row against the row above, per task (paired Wilcoxon signed-rank test, a change counted at p < {alpha}):", "",
             "| row | median target loss | target loss | median energy | energy |", "|---|---|---|---|---|"]
    first = sc[rows[labels[0]]]
    lines.append(f"| {labels[0]} | {np.median(first['target_loss']):.3g} | — | {np.median(first['energy']):.3g} | — |")
    for prev, label in zip(labels, labels[1:]):
        a, b = sc[rows[prev]], sc[rows[label]]
        lines.append(f"| {label} | {np.median(b['target_loss']):.3g} | {verdict(a['target_loss'], b['target_loss'])} | "
                     f"{np.median(b['energy']):.3g} | {verdict(a['energy'], b['energy'])} |")
    return "\n".join(lines) + "\n"


def _grid_medians(table: dict[str, Any], folder: Path) -> str:
    """A table of the median per-task target loss per row and method of a grid experiment."""
    rows = table["rows"]
    methods = list(next(iter(rows.values()))["methods"]) if rows else []
    lines = ["Median target loss over the tasks (first seed; a mean ± SE as large as the mean is carried by a few tasks):", "",
             "| row | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for label in rows:
        sc = _scores(folder / label, methods)
        lines.append(f"| {label} | " + " | ".join(f"{np.median(sc[m]['target_loss']):.3g}" if m in sc else "—" for m in methods) + " |")
    return "\n".join(lines) + "\n"


def _null_share(folder: Path, methods: list[str], B: np.ndarray) -> str:
    """One line: per method, the share of its saved controls ``u`` (B, T, M) in the null
    space of the input matrix ``B`` (N, M), ``‖P u‖ / ‖u‖`` over all tasks and steps with
    ``P`` the projector onto null(B) — the part of the control that moves nothing (0 for the
    least-norm control). Empty when ``B`` has full column rank."""
    V = scipy.linalg.null_space(B)  # (M, M - rank): an orthonormal basis of null(B)
    if V.shape[1] == 0:
        return ""
    parts = [f"{m} {np.linalg.norm(a['u'] @ V) / np.linalg.norm(a['u']):.2g}" if np.any(a["u"]) else f"{m} —"
             for m, a in _scores(folder, methods, ("u",)).items()]
    return ("Share of the controls that lies in the null space of B, ‖P u‖ / ‖u‖ over all tasks and steps (0 for the "
            "minimum-norm split): " + ", ".join(parts) + ".\n\n") if parts else ""


def _zero_line(summary: dict[str, Any]) -> str:
    """The page's line quoting `_zero_control` for a comparison's tasks."""
    return f"Reference: zero control (u = 0) on the same tasks has target loss {_zero_control(summary):.3g}.\n\n"


def _zero_control(summary: dict[str, Any]) -> float:
    """Mean target loss of u = 0 on the summary's tasks (`ControlSystem.tasks` of its seed)."""
    system = dynamics.make(summary["system"], **summary.get("params", {}))
    y0, yf = system.tasks(summary["n_tasks"], seed=summary["seed"])
    u = np.zeros((len(y0), system.horizon, system.control_dim))
    return float(evaluate(system, y0, yf, u)["target_loss"].mean())


# ------------------------------------------------------------------------------- units
def _main_unit(name: str) -> Unit:
    unit = f"main-{name}"

    def run(ctx: Context) -> dict[str, Any]:
        system = dynamics.make(name)
        applicable = registry.resolve("all", system)
        skip = LEFT_OUT.get(ctx.preset, {}).get(unit, ())
        methods = [m for m in MAIN_METHODS if m in applicable and m not in skip]
        n = ctx.tasks(unit)
        y0, yf = system.tasks(n, seed=ctx.seeds[0])
        size = experiments.default_train_size(system, ctx.preset)
        comp = compare(system, methods, size, y0, yf, seeds=ctx.seeds, preset=ctx.preset, out=ctx.out / unit,
                       progress=ctx.progress, jobs=ctx.jobs, threads=ctx.threads, budget=ctx.budget(unit))
        cmd = (f"python -m comparisons compare --system {name} --methods {','.join(methods)} "
               f"{ctx.common(unit)} --train-size {size}")
        return {"system": name, "command": cmd, "summary": comp.summary}

    def render(data: dict[str, Any]) -> str:
        summary = data["summary"]
        lines = [f"### {data['system']}", "", f"Command: `{data['command']}` — {summary['n_tasks']} tasks, "
                 f"{summary['train_size']} training trajectories.", "",
                 "| method | target loss (ours) | energy (ours) | paper target loss | paper energy | ours/paper (loss) | train s | plan s | status |",
                 "|---|---|---|---|---|---|---|---|---|"]
        ref = paper.MAIN.get(data["system"], {})
        for m, s in summary["methods"].items():
            p = ref.get(m)
            head = f"| {m} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | "
            head += f"{p[0]:.3g} | {p[1]:.3g} | {_ratio(s['target_loss'], p[0])} | " if p else "— | — | — | "
            lines.append(head + f"{s['train_seconds']:.1f} | {s['plan_seconds']:.2f} | {s['status']} |")
        return "\n".join(lines) + "\n"

    def findings(data: dict[str, Any], folder: Path) -> str:
        ms = data["summary"]["methods"]
        text = _zero_line(data["summary"]) + _medians(folder, list(ms)) + _energy_scale(name, data["summary"])
        sedc, dd = ms.get("sedc"), ms.get("decision-diffuser")
        if name in paper.CLAIMS and sedc and dd and sedc["status"] == dd["status"] == "ok" and dd["target_loss"]:
            change = 100 * (1 - sedc["target_loss"] / dd["target_loss"])
            text += (f"\nMeasured: SEDC's target loss is {abs(change):.1f} % {'lower' if change >= 0 else 'higher'} than "
                     f"DecisionDiffuser's ({sedc['target_loss']:.3g} against {dd['target_loss']:.3g}). The paper: {paper.CLAIMS[name]}.\n")
        return text

    return Unit(unit, "main", run, render, findings)


def _energy_scale(name: str, summary: dict[str, Any]) -> str:
    """The paper's energies against ours on one scale. Ours is J = Σ_t dt dx ‖u_t‖²; the
    paper does not define its own, and its figures sit near J / dt (Σ_t dx ‖u_t‖², the same
    controls without the time step) on some systems: per method with a paper figure, J / dt
    beside it and their ratio (1: the same scale), then the median ratio."""
    ref = paper.MAIN.get(name, {})
    system = dynamics.make(summary["system"], **summary.get("params", {}))
    rows, ratios = [], []
    for m, s in summary["methods"].items():
        if m in ref and s["status"] == "ok" and s["energy"] is not None:
            theirs = ref[m][1]
            ours = s["energy"] / system.dt
            ratios.append(ours / theirs)
            rows.append(f"| {m} | {s['energy']:.3g} | {ours:.3g} | {theirs:.3g} | {ours / theirs:.2g} |")
    if not rows:
        return ""
    return ("\nEnergy on the paper's scale: our J = Σ_t dt dx ‖u_t‖²; the paper's figures compared with J / dt "
            f"(dt = {system.dt:g}), the same controls without the time step. Median ratio (J / dt) ÷ paper over "
            f"{len(ratios)} methods: {np.median(ratios):.2g} (1: the paper's energy is J / dt).\n\n"
            "| method | J (ours) | J / dt | paper | (J / dt) ÷ paper |\n|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def _grid_with_paper(table: dict[str, Any], ref: Callable[[str, str], float | None]) -> str:
    lines = [experiments.grid_markdown(table), "Beside the paper (target loss, ours / paper):", "",
             "| row | method | ours | paper | ratio |", "|---|---|---|---|---|"]
    for label, row in table["rows"].items():
        for m, s in row["methods"].items():
            p = ref(label, m)
            lines.append(f"| {label} | {m} | {fmt(s['target_loss'], s['target_loss_se'])} | {'—' if p is None else f'{p:.3g}'} | {_ratio(s['target_loss'], p)} |")
    return "\n".join(lines) + "\n"


def _ablate_unit(name: str) -> Unit:
    unit = f"ablate-{name}"

    def run(ctx: Context) -> dict[str, Any]:
        return experiments.ablate(dynamics.make(name), ctx.out / unit, f"python -m comparisons ablate --system {name} {ctx.common(unit)}", **ctx.kw(unit))

    def render(table: dict[str, Any]) -> str:
        ref = paper.ABLATION[name]
        return f"### {name}\n\n" + _grid_with_paper(table, lambda label, m: ref.get(m, (None, None))[0 if label == "10%" else 1])

    def findings(table: dict[str, Any], folder: Path) -> str:
        ref = paper.ABLATION[name]
        lines = ["What each component does (target loss without it ÷ with it; > 1: the component helps), beside the paper's ratio, "
                 "and the energy change that DMD and GSF bring (full SEDC's energy ÷ the variant's without it, − 1):", "",
                 "| row | w/o DSD | w/o DMD | w/o GSF | DMD energy change | GSF energy change | paper: w/o DSD / DMD / GSF |",
                 "|---|---|---|---|---|---|---|"]
        for label, row in table["rows"].items():
            ms, i = row["methods"], 0 if label == "10%" else 1
            full = ms.get("sedc", {})
            ok = lambda m: ms.get(m, {}).get("status") == "ok" and full.get("status") == "ok"  # noqa: E731
            cell = lambda m: f"{ms[m]['target_loss'] / full['target_loss']:.3g}" if ok(m) and full["target_loss"] else "—"  # noqa: E731
            change = lambda m: (f"{100 * (full['energy'] / ms[m]['energy'] - 1):+.1f} %"  # noqa: E731
                                if ok(m) and ms[m]["energy"] else "—")
            theirs = " / ".join(f"{ref[m][i] / ref['sedc'][i]:.3g}" for m in ("sedc-no-dsd", "sedc-no-dmd", "sedc-no-gsf"))
            lines.append(f"| {label} | {cell('sedc-no-dsd')} | {cell('sedc-no-dmd')} | {cell('sedc-no-gsf')} | "
                         f"{change('sedc-no-dmd')} | {change('sedc-no-gsf')} | {theirs} |")
        return "\n".join(lines) + f"\n\nThe paper on GSF's energy: {paper.CLAIMS['gsf']}.\n\n" + _grid_medians(table, folder)

    return Unit(unit, "ablate", run, render, findings)


def _noise_unit(name: str) -> Unit:
    unit = f"noise-{name}"
    index = {"sigma=0": 0, "sigma=0.001": 1, "sigma=0.01": 2, "sigma=0.1": 3}

    def run(ctx: Context) -> dict[str, Any]:
        return experiments.noise(dynamics.make(name), ctx.out / unit, f"python -m comparisons noise --system {name} {ctx.common(unit)}", **ctx.kw(unit))

    def render(table: dict[str, Any]) -> str:
        return f"### {name}\n\n" + _grid_with_paper(table, lambda label, m: paper.NOISE[name][index[label]] if m == "sedc" else None)

    return Unit(unit, "noise", run, render, lambda table, folder: _grid_medians(table, folder))


def _additions_unit(name: str) -> Unit:
    unit = f"additions-{name}"

    def run(ctx: Context) -> dict[str, Any]:
        return experiments.additions(dynamics.make(name), ctx.out / unit,
                                     f"python -m comparisons additions --system {name} {ctx.common(unit)}", **ctx.kw(unit))

    def findings(table: dict[str, Any], folder: Path) -> str:
        return _stepwise(folder, {label: row["method"] for label, row in table["rows"].items()})

    return Unit(unit, "additions", run, lambda t: experiments.additions_markdown(t), findings)


def _robustness_unit(name: str) -> Unit:
    unit = f"robustness-{name}"

    def run(ctx: Context) -> dict[str, Any]:
        cmd = f"python -m comparisons robustness --system {name} {ctx.common(unit)}"
        return robustness.robustness(dynamics.make(name), ctx.out / unit, cmd, preset=ctx.preset, seed=ctx.seeds[0],
                                     n_tasks=ctx.tasks(unit), budget=ctx.budget(unit), progress=ctx.progress)

    def render(table: dict[str, Any]) -> str:
        return robustness.markdown(table) + f"\n![target loss against perturbation size]({unit}/robustness.png)\n"

    return Unit(unit, "robustness", run, render, robustness.findings)


def _sweep_run(ctx: Context) -> dict[str, Any]:
    return experiments.sweep(dynamics.make("kuramoto"), ["sedc"], ctx.out / "sweep",
                             f"python -m comparisons sweep --system kuramoto {ctx.common('sweep')}", **ctx.kw("sweep"))


def _gamma_run(ctx: Context) -> dict[str, Any]:
    return experiments.dmd_gamma(ctx.out / "dmd-gamma", f"python -m comparisons dmd-gamma {ctx.common('dmd-gamma')}", **ctx.kw("dmd-gamma"))


def _gamma_render(table: dict[str, Any]) -> str:
    index = {"gamma=1": 0, "gamma=2": 1, "gamma=4": 2}
    return _grid_with_paper(table, lambda label, m: paper.DMD_GAMMA[m][index[label]] if m in paper.DMD_GAMMA else None)


def _order_run(ctx: Context) -> dict[str, Any]:
    return experiments.dmd_order(ctx.out / "dmd-order", f"python -m comparisons dmd-order {ctx.common('dmd-order')}", **ctx.kw("dmd-order"))


def _order_findings(table: dict[str, Any], folder: Path) -> str:
    """Medians, and per row SEDC's mean target loss on the tasks whose target has |x1| > 1
    (where the x1^p term is strongest and the data thinnest) against the others'."""
    lines = [_grid_medians(table, folder), "SEDC's tasks split by the target's |x1|:", "",
             "| row | tasks with |x1(T)| > 1 | their mean | the others' mean | the others' median |", "|---|---|---|---|---|"]
    for label in table["rows"]:
        sc = _scores(folder / label, ["sedc"]).get("sedc")
        if sc is None:
            continue
        far, tl = np.abs(sc["yf"][:, 0]) > 1, sc["target_loss"]
        cells = [f"{f(tl[k]):.3g}" if k.any() else "—" for f, k in ((np.mean, far), (np.mean, ~far), (np.median, ~far))]
        lines.append(f"| {label} | {int(far.sum())} of {len(tl)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _dsd_unit(section: str, name: str) -> Unit:
    def run(ctx: Context) -> dict[str, Any]:
        system = dynamics.make(name)
        methods = ["sedc", "sedc-no-dsd"] + (["min-energy"] if isinstance(system, dynamics.LinearSystem) else ["oracle"])
        size = experiments.default_train_size(system, ctx.preset)
        y0, yf = system.tasks(ctx.tasks(section), seed=ctx.seeds[0])
        comp = compare(system, methods, size, y0, yf, seeds=ctx.seeds, preset=ctx.preset, out=ctx.out / section,
                       progress=ctx.progress, jobs=ctx.jobs, threads=ctx.threads, budget=ctx.budget(section))
        cmd = f"python -m comparisons compare --system {name} --methods {','.join(methods)} {ctx.common(section)} --train-size {size}"
        return {"system": name, "command": cmd, "summary": comp.summary}

    def render(data: dict[str, Any]) -> str:
        ms = data["summary"]["methods"]
        cut = ""
        if ms["sedc"]["status"] == "ok" and ms["sedc-no-dsd"]["status"] == "ok" and ms["sedc-no-dsd"]["target_loss"]:
            cut = f"Measured: DSD changes the target loss by {100 * (ms['sedc']['target_loss'] / ms['sedc-no-dsd']['target_loss'] - 1):+.1f} % against joint diffusion."
        return (f"## {name}: DSD against joint diffusion\n\nCommand: `{data['command']}`\n\n" + markdown_table(ms)
                + f"\nThe paper: {paper.CLAIMS[name]}. {cut}\n")

    def findings(data: dict[str, Any], folder: Path) -> str:
        ms = data["summary"]["methods"]
        system = dynamics.make(data["summary"]["system"], **data["summary"].get("params", {}))
        null = _null_share(folder, list(ms), np.asarray(system.B)) if isinstance(system, dynamics.LinearSystem) else ""
        return _zero_line(data["summary"]) + null + _medians(folder, list(ms))

    return Unit(section, section, run, render, findings)


def _linear_run(ctx: Context) -> dict[str, Any]:
    n = ctx.tasks("linear-check")
    return experiments.linear_check(
        dynamics.make("oscillator"), ctx.out / "linear-check",
        f"python -m comparisons linear-check --system oscillator --preset {ctx.preset} --seed {ctx.seeds[0]} --tasks {n}"
        + ctx.budget_flags("linear-check"),
        preset=ctx.preset, seed=ctx.seeds[0], n_tasks=n, progress=ctx.progress, jobs=ctx.jobs, threads=ctx.threads,
        budget=ctx.budget("linear-check"))


def _linear_render(table: dict[str, Any]) -> str:
    return ("## DMD's linear mode against the analytic minimum-energy control\n\n" + experiments.linear_check_markdown(table)
            + f"\nThe paper on GSF: {paper.CLAIMS['gsf']}.\n")


def _jellyfish_run(ctx: Context) -> dict[str, Any]:
    unit = "jellyfish"
    skip = LEFT_OUT.get(ctx.preset, {}).get(unit, ())
    methods = [m for m in experiments.JELLYFISH_METHODS if m not in skip]
    small = [m for m in experiments.JELLYFISH_SMALL if m not in skip]
    flags = "" if not skip else f" --methods {','.join(methods)} --small-methods {','.join(small)}"
    data = experiments.jellyfish(dynamics.make("jellyfish"), ctx.out / unit,
                                 f"python -m comparisons jellyfish {ctx.common(unit)}{flags}", methods=methods,
                                 small_methods=small, **ctx.kw(unit))
    return {**data, "left_out": list(skip)}


def _jellyfish_published_run(ctx: Context) -> dict[str, Any]:
    """The published forms that the ``jellyfish`` unit leaves out at this preset, on its tasks
    at 100 % of the data (none left out: nothing to run)."""
    unit = "jellyfish-published"
    methods = list(LEFT_OUT.get(ctx.preset, {}).get("jellyfish", ()))
    if not methods:
        return {"rows": {}, "command": "", "preset": ctx.preset, "seeds": ctx.seeds, "n_tasks": ctx.tasks(unit), "left_out": [],
                "unit": unit}
    data = experiments.jellyfish(dynamics.make("jellyfish"), ctx.out / unit,
                                 f"python -m comparisons jellyfish {ctx.common(unit)} --methods {','.join(methods)} "
                                 "--small-methods '' --reference-tasks 0", methods=methods, small_methods=[], reference_tasks=0,
                                 **ctx.kw(unit))
    return {**data, "left_out": [], "unit": unit}


def _jellyfish_render(table: dict[str, Any]) -> str:
    unit = table.get("unit", "jellyfish")
    if unit == "jellyfish-published" and not table["rows"]:
        return "### The published forms on the jellyfish\n\nNone left to this unit at this preset.\n"
    head = ("## The jellyfish: 2-D flow around a flapping body" if unit == "jellyfish" else
            "### The published forms on the jellyfish (the tasks above)")
    lines = [head, "",
             f"Command: `{table['command']}` — preset {table['preset']}, seeds {table['seeds']}, {table['n_tasks']} tasks"
             + (" (the reference row: the first of them)" if "reference" in table["rows"] else "")
             + ". Target loss on the observation (pooled, scaled u, v, p and θ); "
             "energy Σ dt u² [rad²/time]. The paper gives target loss only."
             + (f" The published forms {', '.join(table['left_out'])} (U-Nets tens of times larger) are in the next "
                "table, on the same tasks (unit jellyfish-published)." if table.get("left_out") else ""), "",
             "| row | train size | method | target loss | energy | paper target loss | ours/paper | parameters | train s | plan s | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, row in table["rows"].items():
        ref = paper.JELLYFISH.get(label, {})
        for m, s in row["methods"].items():
            p = ref.get(m)
            params = s.get("parameters")
            lines.append(f"| {label} | {row['train_size']} | {m} | {fmt(s['target_loss'], s['target_loss_se'])} | "
                         f"{fmt(s['energy'], s['energy_se'])} | {'—' if p is None else f'{p:.3g}'} | {_ratio(s['target_loss'], p)} | "
                         f"{'—' if not params else f'{params / 1e6:.2f} M'} | {s['train_seconds']:.0f} | {s['plan_seconds']:.1f} | {s['status']} |")
    figure = f"\n\n![vorticity under the first method's plan of task 0]({unit}/flow.png)\n"
    return "\n".join(lines) + figure


def _jellyfish_findings(table: dict[str, Any], folder: Path) -> str:
    """Zero control; SEDC against each peer per task (paired, two standard errors) in each row;
    each method's 20 % ÷ 100 % target loss beside the paper's; the reference tasks. For the
    published forms' unit, SEDC is the ``jellyfish`` unit's (the same tasks)."""
    rows = table["rows"]
    if not rows:
        return ""
    scores = {label: _scores(folder / label, list(row["methods"])) for label, row in rows.items()}
    if "sedc" not in scores.get("100%", {"sedc": None}):
        theirs = _scores(folder.parent / "jellyfish" / "100%", ["sedc"]).get("sedc")
        if theirs is not None and all(np.array_equal(theirs["yf"], v["yf"]) for v in scores["100%"].values()):
            scores["100%"] = {"sedc": theirs, **scores["100%"]}
    first = next(iter(scores.values()), {})
    text = ""
    if first:
        any_method = next(iter(first.values()))
        system = dynamics.make("jellyfish", **next(iter(rows.values())).get("params", {}))
        y0, yf = any_method["y0"], any_method["yf"]
        zero = evaluate(system, y0, yf, np.zeros((len(y0), system.horizon, system.control_dim)))["target_loss"]
        text += f"Reference: zero control (u = 0) on the same tasks has target loss {zero.mean():.3g} (median {np.median(zero):.3g}).\n\n"
    lines = ["SEDC in each execution against every other method of the same execution on the same tasks (the summary's "
             "paired test, `paired_verdict`: d = SEDC's target loss − the other's per task; beats / loses to beyond two "
             "standard errors of mean(d), else ties):", "", "| row | SEDC | against | verdict | mean(d) ± SE |", "|---|---|---|---|---|"]
    for label, sc in scores.items():
        for ours in (m for m in EXECUTIONS if m in sc):
            for m, v in sc.items():
                if m not in EXECUTIONS and execution_of(m) == execution_of(ours) and m not in TRUE_MODEL:
                    word, mean, se = paired_verdict(sc[ours]["target_loss"], v["target_loss"])
                    lines.append(f"| {label} | {ours} | {m} | {word} | {mean:.3g} ± {se:.2g} |")
    text += "\n".join(lines) + "\n\n" if len(lines) > 4 else ""
    if "100%" in rows and "20%" in rows:
        both = [m for m in rows["20%"]["methods"] if m in rows["100%"]["methods"]]
        cells = []
        for m in both:
            a, b = rows["20%"]["methods"][m], rows["100%"]["methods"][m]
            ours = f"{a['target_loss'] / b['target_loss']:.3g}" if a["status"] == b["status"] == "ok" and b["target_loss"] else "—"
            theirs = paper.JELLYFISH["20%"].get(m), paper.JELLYFISH["100%"].get(m)
            cells.append(f"{m} {ours}" + (f" (paper {theirs[0] / theirs[1]:.3g})" if None not in theirs else ""))
        text += "Target loss at 20 % ÷ at 100 % of the data: " + ", ".join(cells) + ".\n\n"
    ref = scores.get("reference", {}).get("gradient-oracle")
    if ref is not None:
        k = len(ref["target_loss"])
        info = rows["reference"]["methods"]["gradient-oracle"]
        parts = [f"{m} {v['target_loss'][:k].mean():.3g}" for m, v in scores.get("100%", {}).items()]
        try:
            rec = json.loads((folder / "reference" / "run.json").read_text())["results"][str(table["seeds"][0])]["gradient-oracle"]["info"]
            limit = int(1.25 * registry.GRADIENT_ORACLE_ITERATIONS.get(table["preset"], 50))
            at_limit = sum(e >= limit for e in rec["evaluations"])
            how = (f"; it stopped after {', '.join(map(str, rec['evaluations']))} evaluations (the limit: {limit}; on "
                   f"{at_limit} of {k} tasks the limit, not the gradient tolerance, ended the run) with the largest gradient "
                   f"component {', '.join(f'{g:.2g}' for g in rec['gradient_max'])} at the last")
        except (OSError, ValueError, KeyError, TypeError):
            how = ""
        text += (f"The true-model reference (`gradient-oracle`: L-BFGS through the solver from u = 0) on the first {k} tasks: "
                 f"target loss {ref['target_loss'].mean():.3g} (per task: {', '.join(f'{x:.3g}' for x in ref['target_loss'])}), "
                 f"energy {ref['energy'].mean():.3g}, {info['plan_seconds'] / max(k, 1):.0f} s per task{how}. The 100 % row's methods "
                 f"on those tasks: {', '.join(parts)}.\n")
    return text


UNITS: tuple[Unit, ...] = (
    *(_main_unit(n) for n in MAIN_SYSTEMS),
    *(_additions_unit(n) for n in ADDITIONS_SYSTEMS),
    Unit("sweep", "sweep", _sweep_run, lambda t: "## Sample efficiency (kuramoto)\n\n" + experiments.grid_markdown(t), _grid_medians),
    *(_ablate_unit(n) for n in ABLATE_SYSTEMS),
    Unit("dmd-gamma", "dmd-gamma", _gamma_run, lambda t: "## DMD and coupling γ (kuramoto)\n\n" + _gamma_render(t), _grid_medians),
    Unit("dmd-order", "dmd-order", _order_run,
         lambda t: "## DMD and nonlinearity order (oscillators)\n\n" + _grid_with_paper(t, lambda label, m: paper.DMD_ORDER[label].get(m)),
         _order_findings),
    _dsd_unit("rank-deficient", "rank_deficient"),
    _dsd_unit("nonaffine", "nonaffine_mimo"),
    *(_noise_unit(n) for n in NOISE_SYSTEMS),
    Unit("linear-check", "linear-check", _linear_run, _linear_render),
    *(_robustness_unit(n) for n in ROBUSTNESS_SYSTEMS),
    Unit("jellyfish", "jellyfish", _jellyfish_run, _jellyfish_render, _jellyfish_findings),
    Unit("jellyfish-published", "jellyfish", _jellyfish_published_run, _jellyfish_render, _jellyfish_findings),
)
SECTION_TITLES = {"main": "## Main comparison", "additions": "## SEDC as published, then the toolkit's additions one at a time",
                  "ablate": "## Ablation", "noise": "## Observation noise on training states",
                  "robustness": "## Robustness: process noise, parameter mismatch and an impulse in the plant"}


def select_units(names: tuple[str, ...]) -> list[Unit]:
    """The units of ``names`` (section names such as ``main``, or unit names such as
    ``main-kuramoto``), in report order; unknown names raise ValueError."""
    known = {u.name for u in UNITS} | set(SECTIONS)
    unknown = sorted(set(names) - known)
    if unknown:
        raise ValueError(f"unknown report section(s) {', '.join(unknown)}; expected some of {', '.join(SECTIONS)} "
                         f"or units {', '.join(u.name for u in UNITS)}")
    return [u for u in UNITS if u.name in names or u.section in names]


# ------------------------------------------------------------------------------- page
#: Methods that plan with the true model (the others learn from the data or, PID, are tuned on it).
TRUE_MODEL = ("nmpc", "oracle", "min-energy", "linear-mpc")


#: SEDC's executions in the main comparison, as the summary names them.
EXECUTIONS = {"sedc": "open loop", "sedc-cl": "closed loop"}


#: Methods that act on the measured state at every step (closed loop), besides every ``-cl``
#: form; every other method applies controls planned once from the start (open loop).
CLOSED_LOOP = ("pid", "bppo", "bc", "rdm", "nmpc", "learned-mpc", "linear-mpc", "sedc-mpc", "sedc-mpc-full", "sedc-mpc-learned")


def execution_of(method: str) -> str:
    """``"closed loop"`` for a method that measures the state at every step, else ``"open loop"``."""
    return "closed loop" if method.endswith("-cl") or method in CLOSED_LOOP else "open loop"


def paired_verdict(ours: np.ndarray, theirs: np.ndarray) -> tuple[str, float, float]:
    """The paired test of the page: per task d = ours − theirs (target loss); ``"beats"`` when
    mean(d) < −2 SE(d), ``"loses to"`` when mean(d) > 2 SE(d), else ``"ties"``; with mean(d)
    and SE(d) = std(d, ddof=1)/√B. Fewer than two tasks, or unequal task counts: ``"ties"``."""
    a, b = np.asarray(ours, dtype=np.float64), np.asarray(theirs, dtype=np.float64)
    if a.shape != b.shape or a.size < 2:
        return "ties", float("nan"), float("nan")
    d = a - b
    mean, se = float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size))
    if mean < -2 * se:
        return "beats", mean, se
    if mean > 2 * se:
        return "loses to", mean, se
    return "ties", mean, se


def _verdict(method: str, ms: dict[str, dict[str, Any]], scores: dict[str, dict[str, np.ndarray]]) -> str:
    """One execution of SEDC against the model-free methods of the same execution that ran, by
    `paired_verdict` on the per-task target loss of the saved controls."""
    tl = ms[method]["target_loss"]
    rivals = [m for m, s in ms.items() if m not in TRUE_MODEL and not m.startswith("sedc") and s["status"] == "ok"
              and execution_of(m) == execution_of(method)]
    if not rivals:
        return f"{tl:.3g}; no model-free method of this execution ran beside it"
    if method not in scores:
        return f"{tl:.3g}; not tested (its per-task scores are missing)"
    groups: dict[str, list[str]] = {"beats": [], "ties": [], "loses to": []}
    for m in rivals:
        if m not in scores:
            continue
        word, mean, se = paired_verdict(scores[method]["target_loss"], scores[m]["target_loss"])
        groups[word].append(f"{m} ({ms[m]['target_loss']:.3g}; d = {mean:.2g} ± {se:.2g})")
    parts = [f"{word} {', '.join(names)}" for word, names in groups.items() if names]
    return f"{tl:.3g}: " + "; ".join(parts) if parts else f"{tl:.3g}; its rivals' per-task scores are missing"


def verdicts(summaries: dict[str, Any], folders: dict[str, Path] | None = None) -> str:
    """Per system: SEDC in each execution against the model-free methods of the same execution
    (learned from the same data, or PID tuned on it) by the paired test `paired_verdict` over
    the tasks (the per-task scores of ``folders[system]/controls/``); then the true-model
    methods' target loss, and SEDC's energy against the oracle's."""
    lines = ["## Summary", "",
             "SEDC in each execution against the model-free methods of the same execution (open loop: controls planned "
             "once from the start; closed loop: acting on the measured state at every step), by a paired test over the "
             "tasks: d = SEDC's target loss − the other's, per task; SEDC *beats* a method when mean(d) < −2 SE(d), "
             "*loses to* it when mean(d) > 2 SE(d), and *ties* otherwise. Then the true-model methods, and SEDC's "
             "energy against the oracle's (the true-model minimum-energy solution that reaches the target).", ""]
    folders = folders or {}
    for name, summary in summaries.items():
        ms = summary["methods"]
        runs = [m for m in EXECUTIONS if m in ms and ms[m]["status"] == "ok"]
        if not runs:
            status = ms.get("sedc", {}).get("status", "absent")
            lines.append(f"- **{name}**: SEDC did not run ({status}).")
            continue
        scores = _scores(folders[name], list(ms), ("target_loss",)) if name in folders else {}
        text = "; ".join(f"SEDC {EXECUTIONS[m]} {_verdict(m, ms, scores)}" for m in runs) + "."
        best_tl = min(ms[m]["target_loss"] for m in runs)
        for m in (m for m in TRUE_MODEL if m in ms and ms[m]["status"] == "ok" and m != "oracle"):
            ml = ms[m]["target_loss"]
            text += (f" The true-model {m} ({execution_of(m)}) reaches {ml:.3g} ({'below' if ml < best_tl else 'above'} "
                     f"SEDC's best, at energy {ms[m]['energy']:.3g}).")
        oracle = ms.get("oracle")
        if oracle and oracle["status"] == "ok" and oracle["energy"]:
            text += (" SEDC's energy: " + ", ".join(f"{EXECUTIONS[m]} {ms[m]['energy'] / oracle['energy']:.2f}× the oracle's"
                                                   for m in runs)
                     + f" ({oracle['energy']:.3g}; oracle target loss {oracle['target_loss']:.2g}).")
        lines.append(f"- **{name}**: {text}")
    return "\n".join(lines) + "\n"


def _mpc_table(summaries: dict[str, Any]) -> str:
    """MPC against SEDC with timings, from the main comparison: the paper's MPC (a learned
    forward model) beside ``learned-mpc``; ``nmpc`` and the oracle as true-model references."""
    lines = ["## MPC against SEDC, with timings", "",
             "From the main comparison above. The paper's MPC plans with a forward model learned from the data, so its "
             "figures stand beside `learned-mpc`; `nmpc` (receding-horizon IPOPT on the true model) and the oracle are "
             "true-model references, with no paper figure. Seconds per task: (train + plan) ÷ tasks.", "",
             "| system | method | model | target loss | energy | s per task | paper (loss / energy / s) |",
             "|---|---|---|---|---|---|---|"]
    for name, summary in summaries.items():
        n = max(int(summary.get("n_tasks") or 1), 1)
        for m in ("learned-mpc", "nmpc", "oracle", "sedc", "sedc-cl"):
            s = summary["methods"].get(m)
            if s is None:
                continue
            p = paper.MPC.get(name, {}).get(m)
            ref = f"{p[0]:.3g} / {p[1]:.3g} / ~{p[2]:g}" if p else "—"
            model = "true" if m in TRUE_MODEL else "learned"
            lines.append(f"| {name} | {m} | {model} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | "
                         f"{(s['train_seconds'] + s['plan_seconds']) / n:.2f} | {ref} |")
    return "\n".join(lines) + "\n"


#: What the figures of a unit mean and why, written after looking at one run: unit -> (the
#: code version of that run, markdown). A reading of another code version is printed with a
#: warning that the numbers above may no longer fit it.
READINGS: dict[str, tuple[str, str]] = {
    "sweep": ("23dd1154e508", (
        "the target loss falls 190× from 50 to 5000 training trajectories (1.9e-4 → 1.0e-6), and from 1000 trajectories"
        " (20 %) on it is below the paper's full-data SEDC (8.9e-6). The 10 % and 100 % rows are the same models as the"
        " kuramoto ablation's full SEDC (same data, seed and budget) and agree with it to the last digit. Only SEDC "
        "runs here: the baselines' curves are not measured."
    )),
    "main-burgers": ("23dd1154e508", (
        "SEDC does not beat every baseline here. Open loop (8.4e-4) it is behind RDM (2.0e-4) and DecisionDiffuser "
        "(5.9e-4); closed loop (2.6e-4, median 1.2e-4) it is close to RDM (2.0e-4, median 1.0e-4), which also re-plans "
        "on the measured state, but not below it; and it spends the most energy of the learned methods that reach the "
        "target (0.61, 2.7× the oracle's 0.22). This is the budget's doing: 600 diffusion steps and one GSF round of 50"
        " plans, where at preset cpu's full training SEDC reaches 6.9e-4 open loop and 2.1e-5 closed loop (`python "
        "bench/sedc.py burgers`, outside this run). On burgers the input map is ill-conditioned (forcing at high "
        "wavenumbers is damped within one interval), so SEDC's convolutional inverse model is its weak part, and "
        "guidance gets no final descent steps there (they would find states the inverse model maps to cheap controls "
        "the plant does not follow; `SEDC.final_guidance_steps`), so the plans stay near the data's energy. Six tasks "
        "only: the SEs are wide (± 40 %)."
    )),
    "ablate-kuramoto": ("23dd1154e508", (
        "DSD is what makes SEDC work here: without it (joint diffusion of states and controls) the plans end further "
        "from the target than zero control (1.15 and 0.464 against 0.115) at 20-60× the energy, their generated "
        "controls not consistent with their states (the paper: 370-610× worse without DSD; here 10^5×). DMD helps at "
        "both sizes, clearest in the medians (7.6× at 10 %, 19× at 100 %; the paper 4.7× and 2.0× in means). GSF's one "
        "round of 100 plans lowers the median 1.7× at 10 % and changes nothing at 100 % (identical figures: its "
        "fine-tuning did not improve the validation loss, so the weights before it were kept), and it cannot lower the "
        "energy, which is the oracle's (1.709) for every variant with DSD; the paper's 13 % energy cut is of plans that"
        " spent twice its baselines' energy."
    )),
    "noise-kuramoto": ("23dd1154e508", (
        "the target loss grows with the noise on the training states at every step (means 1.1e-5, 3.4e-5, 3.2e-4, "
        "8.3e-2; medians 2.6e-8, 1.4e-6, 6.9e-5, 6.9e-2), close to the paper's at σ ≤ 0.01 (1.3×, 2.8×, 0.57×) and 26× "
        "above it at σ = 0.1, where the plans end near zero control's 0.115 at half the oracle's energy (0.78 against "
        "1.71). σ = 0.1 on both y_t and y_(t+1) is as large as what one step of the data's controls changes (dt·std(u) "
        "= 0.1·√2 per phase, from the card), so the inverse model, which reads u_t off that change, sees a "
        "signal-to-noise ratio near one and, as any regression on noisy inputs, shrinks its gain towards zero: smaller "
        "controls, not cheaper plans (not measured one component at a time). Burgers' energy falls by as much at σ = "
        "0.1 (−56 % against −55 % here) at a far smaller cost in target loss; why the two differ is not measured."
    )),
    "noise-burgers": ("23dd1154e508", (
        "noise on the training states up to σ = 0.01 costs little (means 2.9e-3, 2.7e-3, 4.0e-3, within their SEs of "
        "each other; medians 1.6e-3, 1.2e-3, 1.3e-3), σ = 0.1 costs 3.7× in the mean and 5.9× in the median (the paper:"
        " 7.1× from σ = 0 to 0.1). The energy falls as the noise grows (0.56 → 0.25 at σ = 0.1, −56 %): the plans do "
        "not get cheaper, the controls get smaller, as a regression whose inputs (here the noisy states the inverse "
        "model reads the control from) carry noise shrinks its gain towards zero; that is the textbook effect, not "
        "measured here one component at a time. The σ = 0 row (2000 trajectories, LEAN budget, 20 tasks) is 30× the "
        "paper's 9.8e-5 and 3.5× the main table's open-loop SEDC (8.4e-4 on its own 6 tasks; medians 1.6e-3 and "
        "6.8e-4)."
    )),
    "ablate-burgers": ("23dd1154e508", (
        "DSD is what makes SEDC work on burgers too: without it the plans end 10-15× further from the target (0.045 and"
        " 0.058, medians 0.034 and 0.041). DMD, at this budget (600 diffusion steps), hurts: w/o DMD is better at both "
        "sizes (1.1e-3 against 3.0e-3 at 10 %, 1.1e-3 against 5.8e-3 at 100 %; medians 5.1e-4 against 1.4e-3 and 3.5e-4"
        " against 9.4e-4), and its energy change is mixed: −16 % at 10 %, +38 % at 100 % (0.81 against 0.59; the main "
        "table's oracle spends 0.22). The paper has DMD 2.2-2.3× better. On kuramoto at 1000 steps DMD helps (3.3× at "
        "100 %, its ablation): DMD's two U-Nets and their product with y_c have more to learn than one U-Net, and 600 "
        "steps may be too few for them (a guess: no unit runs one system at two budgets). GSF's one round of 50 plans "
        "helps at 10 % (1.7×, energy −5 %) and changes nothing at 100 % (identical figures: its fine-tuning did not "
        "improve the validation loss, so the weights before it were kept). More data makes full SEDC's mean worse "
        "(5.8e-3 against 3.0e-3) but its median better (9.4e-4 against 1.4e-3): a few tasks carry the 100 % mean. The "
        "variants with DSD are 3-59× above the paper's: the short budget, and this toolkit's Burgers card, which fixes "
        "details the paper leaves open. Twenty tasks per row (`TASKS`): the SEs are 17-43 % of the means."
    )),
    "ablate-pendulum": ("23dd1154e508", (
        "on the pendulum only DSD changes the target loss: without it (joint diffusion) the plans end at 1.0e-3 to "
        "1.2e-3, zero control's level (8.8e-4 on the main table's tasks), 1.7-2.1×10^4 times above full SEDC. The three"
        " variants with DSD reach the same target loss to two digits (means 5.8e-8 to 5.9e-8, medians 1.1e-8), as does "
        "DecisionDiffuser in the main table (also a state plan plus an inverse model): the target loss is set by what "
        "they share, the inverse model's open-loop error, which closed-loop execution removes (2.6e-9, main table), not"
        " by the state plan, so DMD and GSF cannot show in it (the paper has them 1.8-3.2× better). What they change is"
        " the energy, and at this budget (600 steps, one GSF round of 50 plans) for the worse: DMD raises it by 45 % at"
        " 10 % of the data and 137 % at 100 % (full SEDC 0.0032 and 0.0067, w/o DMD 0.0022 and 0.0028), GSF by 0 % and "
        "13 % (the paper: a 13-38 % cut). So the main table's SEDC energy (1.97× the oracle's, where DecisionDiffuser "
        "spends 1.17×) is DMD's doing; why DMD's plans cost more here is not measured (their smoothness would say). "
        "More data raises the energy of every variant with DSD (the same 600 steps see each trajectory a tenth as "
        "often; whether that is the cause is not measured). Twenty tasks per row (`TASKS`)."
    )),
    "main-pendulum": ("23dd1154e508", (
        "SEDC beats every baseline in both executions, but open loop only by a hair: 4.58e-8 against DecisionDiffuser's"
        " 4.61e-8 (within one SE; medians 9.9e-9 and 1.1e-8); closed loop 2.6e-9. Both are four orders below the "
        "paper's 3.5e-4 (on these tasks zero control already reaches 8.8e-4). SEDC spends 1.97× the oracle's energy "
        "where DecisionDiffuser spends 1.17×: at this budget (600 steps, one GSF round of 50 plans) SEDC's additions "
        "raise the energy instead of lowering it, as on swing39; at preset cpu's full training (`python bench/sedc.py "
        "pendulum`, outside this run) SEDC spent 1.15×. The pendulum ablation attributes it to DMD: on its 20 tasks DMD"
        " raises full SEDC's energy by 45 % (500 trajectories) and 137 % (5000) at the same target loss. The offline-RL"
        " baselines (BC, BPPO) stay at zero control's level with nearly no control (energy ≤ 1.5e-5); the "
        "joint-diffusion ones end at or above it (1.3e-3, 9.7e-4) while spending 45-60× the oracle's energy. PID ends "
        "further from the targets than zero control (0.315) because they are not set-points: they are states the "
        "pendulum passes through as it falls from near upright (mean |θ_f| 4.4 rad, |θ̇_f| 3.4 rad/s), and a regulator "
        "that pulls θ to θ_f and damps θ̇ fights the swing. Its tuning knows it: every gain it tried did worse than no "
        "control on the training tasks (cost 0.18 against 7.5e-4), and it ended below the grid's lowest ω, at Kp = 0.31"
        " with no I or D, which still misses θ_f and θ̇_f about equally (`python bench/pid_tuning.py`, outside this "
        "run). A grid that includes zero gain would return zero control's 8.8e-4; not changed."
    )),
    "main-swing39": ("23dd1154e508", (
        "closed loop, SEDC beats every baseline by 300× (2.0e-9 against DecisionDiffuser's 6.0e-7). Open loop it does "
        "not: 7.8e-7 is 29 % above DecisionDiffuser's, where the paper has it 60.5 % below, and it spends more (4.29 "
        "against 3.67; the oracle 2.93). The open-loop error is uniform over the tasks (median 7.1e-7, SE 10 % of the "
        "mean), so it is the inverse models' one-step error accumulating over 32 steps rather than a few failed plans, "
        "and both methods share it; closed-loop execution corrects it at every step. At this budget (one GSF round of "
        "100 plans) SEDC's additions over DecisionDiffuser, DMD and GSF, buy nothing on swing39; which of the two costs"
        " the energy is not measured here (the ablation runs on burgers, kuramoto and pendulum). DiffPhyCon and "
        "AdaptDiffuser (joint diffusion) stay at zero control's level (0.166), as on kuramoto. The true-model NMPC is "
        "left out of this table at preset cpu (`LEFT_OUT`: the longest single method of the report); the oracle, one "
        "open-loop IPOPT solve per task, stays."
    )),
    "main-kuramoto": ("23dd1154e508", (
        "closed loop, SEDC beats every baseline (4.8e-9, RDM next at 9.9e-9: 2.0×); open loop, the paper's protocol, "
        "its mean 1.1e-5 is 1.3× the paper's 8.9e-6 and behind DecisionDiffuser's 3.5e-6 and RDM's 9.9e-9. RDM re-plans"
        " on the measured state, a closed-loop method, so the like-for-like comparison is SEDC closed loop; and the "
        "open-loop mean is carried by a few tasks (± 7.5e-6; median 2.6e-8 against DecisionDiffuser's 5.9e-7 and RDM's "
        "6.0e-9). Every method that reaches the target spends the oracle's energy (1.71): on these tasks guidance finds"
        " the minimum-energy plan, where the paper's SEDC spends half of its baselines'. DiffPhyCon and AdaptDiffuser, "
        "joint diffusion over states and controls, end beyond zero control's 0.115 (0.14 and 0.17): their generated "
        "controls are not consistent with their states, the failure DSD removes (the ablation's w/o DSD row). On the "
        "REDUCED budget of every kuramoto table, SEDC here is the same model as the noise study's σ = 0 row and DMD γ's"
        " γ = 1 (the same target loss to the last digit)."
    )),
    "dmd-gamma": ("23dd1154e508", (
        "the means are carried by one or two of the 50 tasks per cell (at γ = 4 one task of SEDC's has target loss "
        "2.0e-2 and makes the whole mean; at γ = 2 one of O1-only's, 2.0e-2), so the mean columns say little about "
        "which mode is better. The medians do: O1 + O2 is below O1 only at every γ (2.6e-8 against 6.0e-7, 3.8e-8 "
        "against 5.3e-8, 4.5e-8 against 5.6e-8), the paper's ordering, with the gap shrinking as γ grows, where the "
        "paper's widens. Both modes reach medians 100-1000× below the paper's means: these tasks and this budget (one "
        "GSF round) differ from the paper's. The few failed tasks were not looked into one by one."
    )),
    "rank-deficient": ("23dd1154e508", (
        "DSD reaches the target to 8.3e-6 (median 6.0e-6) at the analytic minimum energy (0.193 against 0.194: 0.5 % "
        "below it, the price of not reaching the target exactly); joint diffusion ends at 1.0e-2, −99.9 % for DSD where"
        " the paper claims over −70 %. The plant sees only u1 + u2. DSD's controls come from the inverse model plus the"
        " least-norm step (the null space of ∂y_(t+1)/∂u, found by probing), so they split u1 = u2: their share in B's "
        "null space is 2.8e-8 (above). Joint diffusion generates the split as well, and 52 % of its control's norm lies"
        " in the null space: of its energy 0.19, 27 % moves nothing, and the part that acts (0.14, below the minimum "
        "needed) does not produce the states it generated beside it, whose last one is the target (inpainted)."
    )),
    "nonaffine": ("23dd1154e508", (
        "DSD's lower target loss (0.019 against joint diffusion's 0.28, −93 %; the paper −38 %) does not mean it "
        "controls the system: its 0.019 is zero control's (above), at energy 0.0013 against the oracle's 0.173. The "
        "control enters as u1² − u2², so u and −u give the same transition, and for the data's symmetric U(−1, 1) "
        "controls the inverse model's regression target E[u | transition] is 0: DSD returns controls near zero. Joint "
        "diffusion, at this budget, generates controls that do not match its states and ends further away than doing "
        "nothing (energy 1.49). What would work is an inverse that picks one preimage (e.g. the least-norm solution of "
        "u1² − u2² = s); not built."
    )),
    "additions-kuramoto": ("e87c724e7989", (
        "`sedc-paper` misses the target (mean 0.115, median 1.3e-2) at 13.5× J*; its autoregressive MLP inverse model "
        "is its weak part (at preset cpu's full training its controls have RMSE 0.22 on true held-out trajectories, "
        "`python bench/sedc.py kuramoto --method sedc-paper`). The toolkit's inverse model cuts the median target loss"
        " to 1.9e-7 but spends more (25× J*): the paper's mean-shift guidance hardly moves the plan, so the controls "
        "follow the random data. Guidance on the clean estimate brings the energy to 3.6× J*, and the final descent "
        "steps to 1.00× at 2.9e-6. The projection and least-norm leave every control unchanged here (the data show "
        "full actuation and no control null space). GSF's fine-tuning scheme lowers the target loss (median 4.3e-8 → "
        "2.8e-8, p = 1e-4) at the same energy; the toolkit's sizes change neither at this budget (p = 0.39 and 0.32; "
        "the mean 1.4e-5 against 1.8e-6 is carried by a few tasks)."
    )),
    "additions-pendulum": ("e87c724e7989", (
        "`sedc-paper` hardly acts: energy 6.5e-6 (0.003 × J*) and target loss 7.5e-4, where no control at all gives 7.47e-4. Its "
        "U-Net widths scale with the diffused channels ({2, 4, 8} for the pendulum's two states, 34 k parameters), and"
        " the state plans it generates are not consistent with θ̇ = ω: the toolkit's inverse model, which recovers "
        "controls from transitions exactly, turns those inconsistencies into huge controls (target loss 19, energy "
        "2.2e5 × J*), and guidance on the clean estimate alone does not repair them. The projection onto the transition"
        " constraints learned from the data makes the plans reach the target (median 6.9e-8) at a high energy (median"
        " 115); the final descent steps cut the energy 400×; GSF changes neither significantly; the toolkit's sizes "
        "(U-Net base 16, 702 k parameters against 163 k) cut the median target loss 6× and the energy to 1.9× J*."
    )),
    "additions-swing39": ("e87c724e7989", (
        "`sedc-paper` spends about the optimum's energy (1.04× J*) but misses the target (0.49, median 0.41). The "
        "toolkit's inverse model alone changes the target loss little and spends 10.8× J*; guidance on the clean "
        "estimate brings that to 4.8×. What makes the plans reach the target is the projection (median 0.38 → 3.7e-7):"
        " nine controls drive eighteen states, and the angle rows of the transition (θ_{t+1} ≈ θ_t + Δt ω_t), learned"
        " from the data, are what a diffused plan violates. The final descent steps bring the energy to 1.44× J*; "
        "least-norm changes nothing (no control null space); GSF's scheme lowers the target loss (2.5e-7 → 2.1e-7, "
        "p = 1e-10) at the same energy. The toolkit's sizes are worse here on both counts (median 7.2e-7 at 1.51× J*, "
        "p < 1e-4), so `sedc` is not the best of these configurations on swing39 (on the pendulum the preset's sizes "
        "are the largest single gain; on kuramoto they change nothing). The widths are not the cause (the paper's "
        "base here is D = 18 against the preset's 16): the README's Benchmarks section gives the runs that change "
        "one of the preset's fields at a time, and the preset's learning rate 2e-3 is what costs the target loss."
    )),
    "additions-burgers": ("e87c724e7989", (
        "on ten tasks only the inverse addition changes a figure significantly: the convolutional inverse model "
        "raises the energy (median 0.35 → 0.54, p = 0.002; 1.9× → 2.8× J*); its median target loss falls from 1.4e-2"
        " to 6.5e-4, which over 10 pairs is not significant (p = 0.08). The means are carried by one task that every toolkit row misses "
        "(target loss 0.12, 0.05 and 0.18 for + inverse, + guidance and `sedc`). The projection, final steps and "
        "least-norm do not apply on burgers (the data show full actuation and no control null space, and the final "
        "steps are off where they would find states the inverse model maps to cheap controls the plant does not "
        "follow): their rows plan the same controls. Guidance on the clean estimate, GSF's scheme and the toolkit's "
        "sizes (640 k parameters against the paper's 32.2 M) change neither figure significantly at this budget."
    )),
    "linear-check": ("e87c724e7989", (
        "what the model learned comes first: sampled without guidance, SEDC's plans spend 5.95× J* before GSF and "
        "2.25×, 1.58×, 1.17× after rounds 1 to 3 (−62 %, −30 %, −26 % per round); DMD's linear mode (O1 alone) goes "
        "6.57× → 2.20× → 1.35× → 1.13×, and its controls' error against the analytic u* 1.71 → 0.85 → 0.50 → 0.31. "
        "That is the paper's claim (GSF lowers the energy round by round; the paper: −37.7 % and −13.0 % in the first "
        "round, 4.2 % and 2.0 % later) in the form a linear system allows, and here the third round still gains a "
        "quarter. The guided figures, labelled as such, are 1.0000 from round 0 for both: guidance with the final "
        "descent steps on the constraint-projected plan solves the convex minimum-energy problem by optimisation, so "
        "they say nothing about what GSF taught the model."
    )),
    "dmd-order": ("23dd1154e508", (
        "linear and quadratic work for all three variants (medians 2e-11 and 2e-7). The cubic row fails for all three "
        "alike, and not only on the few far targets (above: the tasks with |x1(T)| ≤ 1 still have median 7e-3). The "
        "cause is the inverse model, which the three variants share in kind, not the state plan. Measured outside this "
        "run by `python bench/inverse_conditioning.py` (the same data, 1000 steps, no GSF; `--system "
        "oscillator_quadratic` for the contrast): the cubic model's state plans are dynamically consistent "
        "(least-squares residual per transition 3.0e-9), and their exact controls would reach target loss 8.2e-7 at "
        "energy 0.222, the oracle's (0.220, `python -m comparisons compare --system oscillator_cubic --methods oracle "
        "--tasks 50`); but the inverse model errs by RMS 0.116 on the plans' transitions against 0.008 on true ones, "
        "because it reads the control off x1(t+1), which the control moves by only 0.005 per unit (inverse gain 2.1e3 "
        "per state unit on x1, where a least-squares inverse has 0.52): an inconsistency of 5e-5 in x1 becomes a "
        "control error of 0.1. The quadratic model has gain 50 there and plans ten times more consistent (3.0e-10), so "
        "its errors stay at 1e-3. The energy 0.138, below the oracle's, is that error: the controls are too small, not "
        "cheaper. Training the inverse model to be insensitive to such off-manifold changes (e.g. noise on y(t+1)) is "
        "the fix; not built."
    )),
}


def _reading(unit: str, version: str) -> str:
    """The unit's `READINGS` entry, headed by the code version it was written for."""
    written, text = READINGS[unit]
    stale = "" if written == version else f"; these numbers come from {version}, so it may no longer fit them"
    return f"**Reading** (written for code version {written}{stale}): {text}\n"


def _budget_text(budget: dict[str, Any] | None) -> str:
    return ", ".join(f"{k}={v}" for k, v in budget.items()) if budget else "preset"


def unit_settings(unit: Unit, ctx: Context) -> dict[str, Any]:
    """What this module sets for ``unit`` that can change its numbers, beside the code version
    (which leaves this module out): preset, seeds, tasks (`TASKS`), budget (`BUDGETS`), and for
    a main-table unit its methods (`MAIN_METHODS` less `LEFT_OUT`). A unit's record keeps them,
    and ``--resume`` reruns a unit whose settings differ from the record's."""
    settings: dict[str, Any] = {"preset": ctx.preset, "seeds": list(ctx.seeds), "n_tasks": ctx.tasks(unit.name),
                                "budget": ctx.budget(unit.name)}
    skip = LEFT_OUT.get(ctx.preset, {}).get(unit.name, ())
    if unit.section == "main":
        settings["methods"] = [m for m in MAIN_METHODS if m not in skip]
    elif skip:
        settings["left_out"] = list(skip)
    return settings


def _load_record(path: Path, settings: dict[str, Any], version: str) -> dict[str, Any] | None:
    if not path.exists():
        return None
    rec = json.loads(path.read_text())
    return rec if rec.get("settings") == settings and rec.get("code_version") == version else None


#: Minutes each unit took in the timed from-scratch run at code version 23dd1154e508 on a
#: two-core laptop CPU (one torch thread each, two units at a time; the page's per-unit
#: table). ``units_at_once > 1`` starts the longest first so that the last to finish is a
#: short one; nothing else reads them.
EXPECTED_MINUTES: dict[str, float] = {
    "main-burgers": 45.1, "ablate-burgers": 29.7, "main-swing39": 27.6, "dmd-order": 27.3, "ablate-pendulum": 26.8,
    "noise-burgers": 26.2, "main-pendulum": 21.7, "dmd-gamma": 18.5, "ablate-kuramoto": 17.4, "sweep": 17.1,
    "main-kuramoto": 15.4, "noise-kuramoto": 15.4, "linear-check": 10.0, "nonaffine": 6.5, "rank-deficient": 6.2,
}


def stderr_progress(msg: str) -> None:
    """A progress sink that prints ``msg`` to stderr (the command line's, and a unit worker's)."""
    print(msg, file=sys.stderr, flush=True)


def _run_unit(unit: Unit, ctx: Context, settings: dict[str, Any], version: str) -> dict[str, Any]:
    """Run ``unit``, store its record in ``ctx.out/units/`` and return it as stored."""
    if ctx.progress:
        ctx.progress(f"[report] {unit.name}")
    start = time.perf_counter()
    data = unit.run(ctx)
    rec = {"unit": unit.name, "settings": settings, "code_version": version, "seconds": time.perf_counter() - start,
           "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "node": node_name(),
           "data": data}
    path = ctx.out / "units" / f"{unit.name}.json"
    write_json(path, rec)
    return json.loads(path.read_text())  # the page renders what was stored, resumed or not


def _run_unit_worker(name: str, out: str, preset: str, seeds: list[int], n_tasks: int, jobs: int, threads: int,
                     settings: dict[str, Any], version: str, verbose: bool, device: str | None = None) -> dict[str, Any]:
    """`_run_unit` as a task of `report`'s executor (units are closures: the worker looks its
    unit up by name)."""
    ctx = Context(Path(out), preset, seeds, n_tasks, jobs, threads, stderr_progress if verbose else None, device)
    return _run_unit(select_units((name,))[0], ctx, settings, version)


def _run_unit_shipped(name: str, preset: str, seeds: list[int], n_tasks: int, threads: int, settings: dict[str, Any],
                      version: str, verbose: bool, device: str | None = None) -> dict[str, Any]:
    """A unit as a task on another machine (`Executor.remote`): run it in a temporary folder
    there and return ``{"record": ..., "files": {path: bytes}}``, every file it wrote, for
    `_keep_shipped` to write into the report folder here."""
    with tempfile.TemporaryDirectory(prefix=f"sedc-report-{name}-") as tmp:
        rec = _run_unit_worker(name, tmp, preset, seeds, n_tasks, 1, threads, settings, version, verbose, device)
        files = {f.relative_to(tmp).as_posix(): f.read_bytes() for f in sorted(Path(tmp).rglob("*")) if f.is_file()}
    return {"record": rec, "files": files}


def _keep_shipped(out: Path, name: str, shipped: dict[str, Any]) -> dict[str, Any]:
    """Write a shipped unit (`_run_unit_shipped`) into ``out``: its folder replaced whole, each
    file atomically, the unit's record last (a unit without its record reruns on --resume)."""
    record = f"units/{name}.json"
    if (out / name).is_dir():
        shutil.rmtree(out / name)
    for rel, data in shipped["files"].items():
        if rel != record:
            atomic_write(out / rel, lambda tmp, _d=data: Path(tmp).write_bytes(_d))
    write_json(out / record, shipped["record"])
    return json.loads((out / record).read_text())


class ReportIncomplete(RuntimeError):
    """Some units failed: ``failed`` maps each to the reason; the page at ``page`` holds the
    others, and ``report(..., resume=True)`` runs exactly the missing ones."""

    def __init__(self, page: Path, failed: dict[str, str]) -> None:
        self.page, self.failed = page, dict(failed)
        super().__init__(f"{len(failed)} report unit(s) failed ({'; '.join(f'{u}: {r}' for u, r in failed.items())}); "
                         f"{page} holds the others; --resume runs the missing ones")


def report(out: str | Path = "docs/results", preset: str = "cpu", seeds: list[int] = [0], n_tasks: int | None = None,
           sections: tuple[str, ...] = SECTIONS, progress: Callable[[str], None] | None = print, jobs: int = 1,
           threads: int = 1, resume: bool = False, units_at_once: int = 1, executor: Executor | None = None,
           device: str | None = None) -> Path:
    """Run the units of ``sections`` into ``out`` and write the page; returns its path.

    Without ``resume`` the folder is emptied first (it must be empty or hold an earlier report:
    ``timings.json`` or ``units/``) and every unit runs. With ``resume`` a unit whose record
    in ``out/units/`` has the same settings and `code_version` is kept, the others run (see
    the module docstring). ``jobs`` worker processes of ``threads`` torch threads run each
    comparison's methods. ``units_at_once > 1`` runs that many units side by side, each in a
    spawned process of its own (longest first, by `EXPECTED_MINUTES`); every unit's numbers
    are those it has alone, as each runs from its own seeds. On a two-core machine
    ``units_at_once=2, jobs=1, threads=1`` keeps both cores busy; ``jobs`` alone cannot (the
    sweep and the noise study train one method per row).

    ``executor`` (`comparisons.executors`, e.g. a `RayExecutor`; not beside ``units_at_once >
    1``) runs every unit as one task, longest first, its methods one after another inside it
    with the executor's torch threads; a unit that ran on another machine sends back the
    files it wrote (`_run_unit_shipped`). ``device`` (``"cuda"``) trains the diffusion methods
    there (a unit setting, in its budget). Each unit's record names the node it ran on.

    A unit that fails (its task raised, or its worker died on every try) is left out of the
    page, which says so; the others go on, and after the page is written `ReportIncomplete`
    names the failed units (``resume=True`` then runs exactly those)."""
    if isinstance(units_at_once, bool) or not isinstance(units_at_once, int) or units_at_once < 1:
        raise ValueError(f"units_at_once must be a positive int; got {units_at_once!r}")
    if executor is not None and units_at_once > 1:
        raise ValueError(f"units_at_once={units_at_once} beside an executor: the executor decides how many units run at once")
    out = Path(out)
    units = select_units(tuple(sections))
    if out.exists() and any(out.iterdir()) and not resume:
        if not ((out / "timings.json").exists() or (out / "units").is_dir()):
            raise ValueError(f"refusing to clear {out}: it is not empty and holds no earlier report (timings.json)")
        shutil.rmtree(out)
    (out / "units").mkdir(parents=True, exist_ok=True)
    n_tasks = n_tasks or experiments.TASKS[preset]
    ctx = Context(out, preset, list(seeds), n_tasks, jobs, threads, progress, device)
    version = code_version()
    records: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = {}
    pending: list[tuple[Unit, dict[str, Any]]] = []
    for unit in units:
        settings = unit_settings(unit, ctx)
        rec = _load_record(out / "units" / f"{unit.name}.json", settings, version) if resume else None
        if rec is None:
            pending.append((unit, settings))
        else:
            records[unit.name] = rec
            if progress:
                progress(f"[report] {unit.name}: kept ({rec['seconds'] / 60:.1f} min, finished {rec['finished']})")
    if executor is None and (units_at_once == 1 or len(pending) < 2):
        for u, st in pending:
            try:
                records[u.name] = _run_unit(u, ctx, st, version)
            except Exception as exc:  # noqa: BLE001 - a failed unit is left out of the page and reruns on --resume
                failed[u.name] = describe_exception(exc)
    else:
        pending.sort(key=lambda p: -EXPECTED_MINUTES.get(p[0].name, 0.0))
        ex = executor or LocalExecutor(min(units_at_once, len(pending)), threads)
        if ex.remote:
            tasks = [Task(u.name, _run_unit_shipped, (u.name, preset, list(seeds), n_tasks, ex.threads, st, version,
                                                      progress is not None, device), f"report {u.name}") for u, st in pending]
        else:
            tasks = [Task(u.name, _run_unit_worker, (u.name, str(out), preset, list(seeds), n_tasks, jobs, threads, st, version,
                                                     progress is not None, device), f"report {u.name}") for u, st in pending]
        with contextlib.closing(ex.run(tasks, progress)) as outcomes:
            for o in outcomes:
                if not o.ok:
                    failed[o.key] = o.error
                else:
                    records[o.key] = _keep_shipped(out, o.key, o.value) if ex.remote else o.value
    if resume:  # a partial rerun keeps the other units already on the page, marked by their code version
        for u in UNITS:
            path = out / "units" / f"{u.name}.json"
            if u.name not in records and u.name not in failed and path.exists():
                records[u.name] = json.loads(path.read_text())
        units = [u for u in UNITS if u.name in records or u.name in failed]
    page = write_page(out, [u for u in units if u.name in records], records, preset, seeds, n_tasks, version, failed)
    if failed:
        raise ReportIncomplete(page, failed)
    return page


def _wall_clock(records: dict[str, dict[str, Any]]) -> tuple[float, int]:
    """Seconds of wall clock in which at least one unit ran — the length of the union of the
    intervals ``[finished − seconds, finished]``, pauses between sittings left out — and the
    most units that ran at once."""
    ends = [datetime.datetime.fromisoformat(r["finished"]).timestamp() for r in records.values()]
    spans = sorted((b - r["seconds"], b) for r, b in zip(records.values(), ends))
    total, end = 0.0, -np.inf
    for a, b in spans:
        if b > end:
            total += b - max(a, end)
            end = b
    most = max((sum(a <= t < b for a, b in spans) for t, _ in spans), default=0)
    return total, most


def write_page(out: Path, units: list[Unit], records: dict[str, dict[str, Any]], preset: str, seeds: list[int],
               n_tasks: int, version: str, failed: dict[str, str] | None = None) -> Path:
    """Assemble ``out/README.md`` and ``out/timings.json`` from the records of ``units``;
    ``failed`` (unit -> reason) are named on the page, with the command that runs them."""
    failed = dict(failed or {})
    total = sum(r["seconds"] for r in records.values())
    wall, most = _wall_clock(records)
    by_section: dict[str, float] = {}
    for u in units:
        by_section[u.section] = by_section.get(u.section, 0.0) + records[u.name]["seconds"]
    seed_arg = ",".join(map(str, seeds))
    asked = [u for u in UNITS if u in units or u.name in failed]
    sel = "" if len(asked) == len(UNITS) else " --sections " + ",".join(u.name for u in asked)
    finished = sorted(r["finished"] for r in records.values()) or ["(none)"]
    stale = [u.name for u in units if records[u.name]["code_version"] != version]
    header = [
        "# Reproduction report", "",
        f"Regenerated by `python -m comparisons report --preset {preset} --seeds {seed_arg} --tasks {n_tasks}{sel}` "
        f"(code version {version}; units finished {finished[0]} to {finished[-1]}). The units took {total / 60:.1f} min "
        f"on this machine in all ({', '.join(f'{k} {v / 60:.1f} min' for k, v in by_section.items())}), during "
        f"{wall / 60:.1f} min of wall clock (the union of their run intervals; at most {most} at once: "
        "`--units-at-once N` runs N side by side).",
        "Every number below comes from those runs; the paper's numbers are quoted beside ours. The systems follow this "
        "toolkit's cards, which fix details the paper leaves open, so absolute numbers need not match.", "",
        *([f"This page holds {len(units)} of the report's {len(UNITS)} units; not on it yet: "
           f"{', '.join(u.name for u in UNITS if u not in units)}.", ""] if len(units) < len(UNITS) else []),
        *([f"Failed in this run, so not on the page: {'; '.join(f'{u}: {r}' for u, r in failed.items())}. The same "
           "command with `--resume` runs exactly these.", ""] if failed else []),
        *([f"**Stale units**: {', '.join(stale)} ran at an earlier code version (the table's last column) and have not "
           f"been rerun at {version}; their figures are those of that code, not of the current one.", ""] if stale else []),
        "Each unit's tasks, its diffusion methods' training budget (SEDCConfig fields replacing the preset's; "
        "'preset' = none), minutes, finishing time, the node it ran on and its code version:", "",
        "| unit | tasks | budget | minutes | finished | node | code version |", "|---|---|---|---|---|---|---|",
        *(f"| {u.name} | {records[u.name]['settings']['n_tasks']} | {_budget_text(records[u.name]['settings'].get('budget'))} | "
          f"{records[u.name]['seconds'] / 60:.1f} | {records[u.name]['finished']} | {records[u.name].get('node', '—')} | "
          f"{records[u.name]['code_version']} |" for u in units),
        "",
    ]
    mains = [u for u in units if u.section == "main"]
    summaries = {records[u.name]["data"]["system"]: records[u.name]["data"]["summary"] for u in mains}
    folders = {records[u.name]["data"]["system"]: out / u.name for u in mains}
    body = header + ([verdicts(summaries, folders)] if summaries else [])
    done: set[str] = set()
    for u in units:
        if u.section in SECTION_TITLES and u.section not in done:
            body.append(SECTION_TITLES[u.section] + "\n")
            done.add(u.section)
        body.append(u.render(records[u.name]["data"]))
        if u.findings is not None:
            body.append(u.findings(records[u.name]["data"], out / u.name))
        if u.name in READINGS:
            body.append(_reading(u.name, records[u.name]["code_version"]))
    if summaries:
        body.append(_mpc_table(summaries))
    page = out / "README.md"
    write_text(page, "\n".join(body))
    write_json(out / "timings.json", {"total_seconds": total, "wall_clock_seconds": wall, "sections": by_section,
                                      "units": {u.name: records[u.name]["seconds"] for u in units},
                                      "nodes": {u.name: records[u.name].get("node") for u in units},
                                      **({"failed": failed} if failed else {}),
                                      "preset": preset, "seeds": list(seeds), "n_tasks": n_tasks, "code_version": version})
    return page
