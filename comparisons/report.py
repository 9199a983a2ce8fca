"""`report`: regenerate the reproduction page, every table beside the seed paper's numbers.

``python -m comparisons report --preset cpu`` runs the report's **units** (`UNITS`: one per
system of the main comparison, of the ablation and of the noise study; one for each other
experiment) into ``docs/results/<unit>/`` (results.json, results.md, plots) and writes
``docs/results/README.md``: per table the command, preset and seeds, our numbers, the paper's
and their ratio; a summary per system stating whether SEDC beats every baseline that ran, by
how much, and its energy against the true-model oracle; per unit, which models' GSF rounds kept
their fine-tuned weights and which discarded them (`gsf_line`); and the time every unit took.

Every number on the page comes from the units' runs; nothing is typed in except the paper's
values (`comparisons.paper`). The prose that reads a unit's figures lives in one file per unit,
``comparisons/readings/<unit>.md``, whose every figure is a template field filled from the
unit's results (`comparisons.readings`). The systems follow this toolkit's cards, which fix details the
paper leaves open, so absolute numbers need not match the paper's.

**Resuming.** Each finished unit leaves ``<out>/units/<unit>.json``: its data, its seconds,
when it finished, the settings (preset, seeds, tasks) and `code_version`, a hash of every
source file that can change a number. ``--resume`` keeps a unit whose record matches the
current settings and code and runs the rest, so a long report can be produced in several
sittings without mixing code versions; without it the folder is emptied and everything
runs. The page's time is the sum of the units' own seconds, all tries (`unit_seconds`). A unit that was interrupted
(Ctrl-C, SIGTERM, a kill) keeps its partial run beside the page's folder, and ``--resume``
continues it where the settings, code version and machine are the same: the methods it
finished are not trained again (`_run_unit`).

**Where.** Units run in this process, side by side in local processes (``--units-at-once``),
or as tasks on an executor (``--executor ray``; `report`): the numbers are the same. Each
unit's record names the node it ran on, and the page's per-unit table shows it. A unit that
fails is named on the page instead of shown, and ``--resume`` runs it.

**Planning.** `plan` (``--dry-run``) lists what a command would run or keep without running
or writing anything, with each unit's last measured minutes (`EXPECTED_MINUTES`), and
`plan_text` adds them up: the unit-minutes, and the wall clock of ``units_at_once`` workers as
`report` schedules them (`makespan`).

**Shared trainings.** Units train some of the same models on the same data: the kuramoto
main table's ``sedc`` is also the noise study's σ = 0, DMD γ's γ = 1 and the additions' last
row (2000 trajectories), the sweep's 10 % and 100 % rows are the ablation's (500 and 5000). The report keeps every diffusion training in ``<out>/.trainings/``
(`comparisons.trainings.TrainingStore`, keyed by the training's fields, the data, the code
version, the machine and the torch threads) and a unit that would train the same model again
loads it instead; its table marks the row ``*`` (trained once and shared) and names the unit
it came from, with that unit's training seconds. The numbers are those of training again
(the key holds everything that makes a training repeat bit for bit); a unit's minutes then
leave out the trainings it took from another. ``share_trainings=False``
(``--no-shared-trainings``) trains every model in its unit.

**Budget.** The main comparison runs SEDC as published and the methods of the paper's main
table as published, their closed-loop executions, then the toolkit's planner (`sedc` and the
``-toolkit`` peers), the learned-model MPC, the NMPC and the oracle (`MAIN_METHODS`;
`LEFT_OUT` moves three of the jellyfish's published forms to a unit of their own at preset
cpu); SEDC's variants appear in the ablation and the additions. `TASKS` may give a unit fewer tasks than the preset's (the
burgers oracle takes minutes per task), and `BUDGETS` shortens its diffusion methods' training
(`LEAN` for burgers, `JELLY` for the jellyfish); the page names each unit's tasks and budget, and its command
reproduces them (``--budget FIELD=VALUE``). The page's per-unit table gives what each unit
took where it last ran; the README says what the whole page took when it was last timed from
an empty folder, and at which code version.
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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import scipy.linalg
import scipy.stats

import dynamics
from dynamics.data import atomic_write
from dynamics.metrics import evaluate

from . import experiments, paper, readings, robustness, tables
from . import methods as registry
from .executors import Executor, LocalExecutor, Task, describe_exception, machine_name, node_name
from .harness import compare, fmt, load_controls, markdown_table, write_json, write_text
from .trainings import TrainingStore, sharing

SECTIONS = ("main", "additions", "sweep", "ablate", "dmd-gamma", "dmd-order", "rank-deficient", "nonaffine", "noise", "linear-check",
            "robustness", "jellyfish")
MAIN_SYSTEMS = ("pendulum", "kuramoto", "burgers", "swing39")
ABLATE_SYSTEMS = ("burgers", "kuramoto", "pendulum")
NOISE_SYSTEMS = ("kuramoto", "burgers")
ROBUSTNESS_SYSTEMS = ("kuramoto", "pendulum")
#: Systems of the additions experiment (sedc-paper to sedc, one addition at a time).
ADDITIONS_SYSTEMS = ("kuramoto", "pendulum", "swing39", "burgers")
#: Methods of the main comparison, in the table's order: SEDC as published (`sedc-paper`) and the
#: peers as published (the paper's main table), each diffusion method also in its closed-loop
#: execution where it has one (the same model re-planning on the measured state); the
#: baselines (PID, BPPO, BC); then the toolkit's planner: `sedc` and the peers with it
#: (``-toolkit``); then MPC on a forward model learned from the data (the paper's MPC), and the
#: true-model NMPC and oracle (references: the MPC table and the summary's energy ratio). Those
#: that do not apply to a system are left out.
MAIN_METHODS = ("sedc-paper", "sedc-paper-cl", "decision-diffuser", "decision-diffuser-cl", "diffphycon", "adaptdiffuser", "rdm",
                "pid", "bppo", "bc",
                "sedc", "sedc-cl", "decision-diffuser-toolkit", "decision-diffuser-toolkit-cl", "diffphycon-toolkit",
                "adaptdiffuser-toolkit", "rdm-toolkit",
                "learned-mpc", "nmpc", "oracle")
#: How the main table labels a method's form (`form_of`).
FORMS = {"published": "as published", "baseline": "baseline", "toolkit": "toolkit planner", "learned-model": "learned model",
         "true-model": "true model"}
#: Tasks per unit where a preset's default (`experiments.TASKS`) would not fit the report's budget.
#: Burgers alone gets fewer, for the oracle's cost: its IPOPT solve takes minutes per task on
#: one core (the main-burgers table's time per task), and the LEAN ablation and noise study plan
#: every model on 20 tasks (planning a burgers model takes seconds per task on one core, ten
#: models a unit; the tables give each one's time). The jellyfish experiment plans on 20 tasks
#: (the issue's count: each task's start is a simulated flow, and its reference, L-BFGS through
#: the solver, takes minutes per task). Every other unit plans on the preset's 50.
TASKS: dict[str, dict[str, int]] = {"cpu": {"main-burgers": 6, "ablate-burgers": 20, "noise-burgers": 20,
                                           "additions-burgers": 10, "jellyfish": 20, "jellyfish-published": 20}}
#: Main-table methods a preset leaves out of a unit. On the jellyfish the published forms size
#: their U-Nets {1, 2, 4} × D with D = 256 channels (`sedc.config.SIZE_CAP`), tens of times
#: sedc's parameters and several times its training time per step (the README's jellyfish
#: experiment quotes both). The ``jellyfish`` unit keeps
#: one published form, the decision diffuser (the paper's second jellyfish table is SEDC against
#: it), and leaves the others to the unit ``jellyfish-published``, on the same tasks, so that
#: each unit fits one sitting.
LEFT_OUT: dict[str, dict[str, tuple[str, ...]]] = {"cpu": {"jellyfish": ("sedc-paper", "adaptdiffuser", "diffphycon")}}
#: Shorter training for the diffusion methods (`sedc.from_name`'s ``budget``: it replaces the
#: preset's fields except where a method fixes them), where the preset's would not fit a sitting
#: on a two-core machine. Every unit of kuramoto, the pendulum, swing39, the oscillators,
#: rank_deficient, nonaffine_mimo and the linear check runs at the preset itself: the preset's
#: budget, or the system's own budget of it where `sedc.SYSTEM_BUDGETS` gives one (kuramoto and
#: the pendulum: 1000 diffusion and 500 inverse steps, three GSF rounds of 200 plans and at most
#: 100 fine-tuning steps). Units that train the same model on the same data share it
#: (`comparisons.trainings`): kuramoto's main-table ``sedc`` is the noise study's σ = 0, DMD
#: γ's γ = 1 and the additions' last row, its ``sedc-paper`` the additions' first; the sweep's
#: 10 % and 100 % rows are the ablation's full SEDC (500 and 5000 trajectories, where the
#: other tables train on 2000); the pendulum's and swing39's main tables likewise lend their
#: models to their additions. Two systems keep shorter budgets, because at the preset one of
#: their published forms alone trains for longer than a sitting on one core: burgers
#: (``LEAN``: its 128-cell state makes each step 4-6× dearer than on the small systems, and
#: the published forms are U-Nets of 16-127 M parameters, whose training seconds on ``LEAN``'s
#: 600 steps, against the preset's 2500, the main-burgers table gives) and the jellyfish
#: (``JELLY``). ``LEAN``: 600 diffusion and 800 inverse steps, one GSF round of 50 plans and at
#: most 100 fine-tuning steps, instead of the preset's 2500, 3000, three rounds of 150
#: (burgers' budget) and 400.
LEAN: dict[str, Any] = {"train_steps": 600, "inverse_steps": 800, "gsf_rounds": 1, "gsf_samples": 50, "gsf_max_steps": 100}
#: ``JELLY`` (the jellyfish: 3 073 observed channels, thirteen models, the published forms' U-Nets of
#: 70-143 M parameters): 400 diffusion and 600 inverse steps, one GSF round of 32 plans and at
#: most 60 fine-tuning steps.
JELLY: dict[str, Any] = {"train_steps": 400, "inverse_steps": 600, "gsf_rounds": 1, "gsf_samples": 32, "gsf_max_steps": 60}
BUDGETS: dict[str, dict[str, dict[str, Any]]] = {
    "cpu": {
        **{u: LEAN for u in ("main-burgers", "ablate-burgers", "noise-burgers", "additions-burgers")},
        "jellyfish": JELLY,
        "jellyfish-published": JELLY,
    },
}
#: Source folders whose files enter `code_version` (the report's own text and the paper's
#: numbers do not change a measured figure and are left out; nor does where the work runs,
#: `comparisons.executors`, whose executors the tests hold to the same numbers, nor whether a
#: training is loaded from `comparisons.trainings`' store, which the tests hold to the numbers
#: of training again, nor how `comparisons.tables` words a table).
_CODE_PACKAGES = ("dynamics", "sedc", "classical", "comparisons")
_PRESENTATION = {"comparisons/report.py", "comparisons/paper.py", "comparisons/cli.py", "comparisons/__main__.py", "comparisons/plots.py",
                 "comparisons/executors.py", "comparisons/readings.py", "comparisons/trainings.py",
                 "comparisons/tables.py"}
#: Folders of prose whose files never change a number (the readings).
_PRESENTATION_FOLDERS = ("comparisons/readings/",)


def code_version() -> str:
    """First 12 hex digits of the SHA-256 over every file of `_CODE_PACKAGES` (path and
    content, sorted by path; caches, the presentation modules and the readings left out). A
    Python file enters as its code only (`code_text`: no docstrings, comments or blank lines),
    so a change to what a docstring says keeps every result; any other file enters as its bytes."""
    import importlib

    h = hashlib.sha256()
    for pkg in _CODE_PACKAGES:
        root = Path(importlib.import_module(pkg).__file__).parent
        for f in sorted(root.rglob("*")):
            rel = f"{pkg}/{f.relative_to(root).as_posix()}"
            if (not f.is_file() or "__pycache__" in f.parts or f.suffix == ".pyc" or rel in _PRESENTATION
                    or rel.startswith(_PRESENTATION_FOLDERS)):
                continue
            h.update(rel.encode())
            h.update(code_text(f.read_text()).encode() if f.suffix == ".py" else f.read_bytes())
    return h.hexdigest()[:12]


def code_text(source: str) -> str:
    """``source`` (Python) without its docstrings (the first string statement of the module and
    of each class and function), its comments, trailing blanks and blank lines: what
    `code_version` hashes. Two sources that differ only in those give the same text."""
    import ast
    import io
    import tokenize

    lines = source.splitlines(keepends=True)
    offsets = [0]
    for line in lines:
        offsets.append(offsets[-1] + len(line))

    def at(lineno: int, utf8_col: int) -> int:  # ast counts columns in UTF-8 bytes, tokenize in characters
        return offsets[lineno - 1] + len(lines[lineno - 1].encode()[:utf8_col].decode())

    spans: list[tuple[int, int]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                spans.append((at(first.lineno, first.col_offset), at(first.end_lineno, first.end_col_offset)))
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            spans.append((offsets[tok.start[0] - 1] + tok.start[1], offsets[tok.end[0] - 1] + tok.end[1]))
    text = source
    for start, end in sorted(spans, reverse=True):
        text = text[:start] + text[end:]
    return "\n".join(line.rstrip() for line in text.splitlines() if line.strip()) + "\n"


@dataclass(frozen=True)
class Context:
    """What every unit runs with: ``out`` the report folder, the preset, seeds and default
    task count, worker processes ``jobs`` of ``threads`` torch threads, a progress sink, the
    diffusion methods' torch ``device`` (None: the preset's, the CPU), and ``resume``: continue
    the unit's interrupted run in its folder, keeping the methods it finished (`_run_unit`
    sets it; a `Unit` that is not ``resumable`` ignores it)."""

    out: Path
    preset: str
    seeds: list[int]
    n_tasks: int
    jobs: int
    threads: int
    progress: Callable[[str], None] | None
    device: str | None = None
    resume: bool = False
    trainings: TrainingStore | None = None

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
        """The keywords of an experiment grid (`experiments.run_grid`) for ``unit``."""
        return dict(preset=self.preset, seeds=self.seeds, n_tasks=self.tasks(unit), progress=self.progress,
                    jobs=self.jobs, threads=self.threads, budget=self.budget(unit), resume=self.resume)


@dataclass(frozen=True)
class Unit:
    """One resumable piece of the report: ``run(ctx) -> data`` (JSON-able), ``render(data) ->``
    markdown; ``section`` is the `SECTIONS` name it belongs to. ``findings(data, folder) ->``
    markdown computes further figures from what the run left in ``folder`` (its saved
    controls: per-task scores, medians), or from the system itself (a zero-control reference).
    ``resumable``: ``run`` honours ``ctx.resume`` (its comparisons keep the (seed, method)
    results an interrupted run of it left, `harness.RunStore`); the linear check and the
    robustness study do not, and always start afresh."""

    name: str
    section: str
    run: Callable[[Context], dict[str, Any]]
    render: Callable[[dict[str, Any]], str]
    findings: Callable[[dict[str, Any], Path], str] | None = None
    resumable: bool = True


def _ratio(ours: float | None, theirs: float | None) -> str:
    if ours is None or theirs is None or theirs == 0:
        return "—"
    return f"{ours / theirs:.2g}×"


def _scores(folder: Path, methods: list[str], keys: tuple[str, ...] = ("target_loss", "energy", "y0", "yf")
            ) -> dict[str, dict[str, np.ndarray]]:
    """Per method of ``methods`` whose ``folder/controls/<method>.npz`` holds every array of
    ``keys``: those arrays (first seed) — by default its per-task ``target_loss``, ``energy``
    (B,) and the tasks ``y0``, ``yf`` (B, N); ``"u"`` gives the applied controls (B, T, M). A
    method that failed saves no scores and is left out."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for m in methods:
        f = folder / "controls" / f"{m}.npz"
        if f.exists():
            z = load_controls(f)
            if all(k in z for k in keys):
                out[m] = {k: z[k] for k in keys}
    return out


def _medians(folder: Path, methods: list[str]) -> str:
    """One line: the median per-task target loss of each method (first seed)."""
    sc = _scores(folder, methods, ("target_loss",))
    if not sc:
        return ""
    return ("Median target loss over the tasks (a mean can be carried by a few tasks): "
            + ", ".join(f"{m} {np.median(v['target_loss']):.3g}" for m, v in sc.items()) + ".\n")


def _stepwise(folder: Path, rows: dict[str, str], alpha: float = 0.05) -> str:
    """A table of what each row changes against the row above it, over the same tasks (first
    seed): median per-task target loss and energy, and for each the two-sided Wilcoxon
    signed-rank test on the per-task pairs (``scipy.stats.wilcoxon``; identical pairs dropped).
    A change reads "lower" or "higher" (the side of the signed ranks, `readings.rank_direction`)
    only where p < ``alpha``, else "same" (p shown); equal
    arrays read "identical". ``rows``: label -> method, in table order. Empty when fewer than
    two rows left controls."""
    import scipy.stats

    sc = _scores(folder, list(rows.values()), ("target_loss", "energy"))
    labels = [k for k, m in rows.items() if m in sc]
    if len(labels) < 2:
        return ""

    def verdict(a: np.ndarray, b: np.ndarray) -> str:
        if np.array_equal(a, b):
            return "identical"
        p = scipy.stats.wilcoxon(b, a).pvalue
        word = ("lower" if readings.rank_direction(b, a) < 0 else "higher") if p < alpha else "same"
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
        sc = _scores(folder / label, methods, ("target_loss",))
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


def _zero_line(summary: dict[str, Any], folder: Path | None = None) -> str:
    """The page's line quoting `_zero_control` for a comparison's tasks."""
    return f"Reference: zero control (u = 0) on the same tasks has target loss {_zero_control(summary, folder):.3g}.\n\n"


def _zero_control(summary: dict[str, Any], folder: Path | None = None) -> float:
    """Mean target loss of u = 0 on the summary's tasks (`ControlSystem.tasks` of its seed; of
    the first seed where it ran several, which draws the tasks every seed's models plan)."""
    system = dynamics.make(summary["system"], **summary.get("params", {}))
    seed = summary["seed"][0] if isinstance(summary["seed"], list) else summary["seed"]
    y0, yf = system.tasks(summary["n_tasks"], seed=seed)
    return float(zero_control(system, y0, yf, folder).mean())


def zero_control(system: dynamics.ControlSystem, y0: np.ndarray, yf: np.ndarray, folder: Path | None = None) -> np.ndarray:
    """Per-task target loss (B,) of u = 0 from starts ``y0`` (B, N) to targets ``yf`` (B, N or
    the observation's size), re-simulated in ``system``. With ``folder``, kept in
    ``folder/zero_control.json`` under a hash of the system, its parameters and the tasks, so a
    page rewritten from the same runs does not simulate them again (the jellyfish's take
    minutes)."""
    key = hashlib.sha256(json.dumps([system.name, system.params], sort_keys=True, default=str).encode()
                         + np.ascontiguousarray(y0, dtype=np.float64).tobytes()
                         + np.ascontiguousarray(yf, dtype=np.float64).tobytes()).hexdigest()[:16]
    path = folder / "zero_control.json" if folder is not None else None
    kept = json.loads(path.read_text()) if path is not None and path.exists() else {}
    if key in kept:
        return np.asarray(kept[key], dtype=np.float64)
    u = np.zeros((len(y0), system.horizon, system.control_dim))
    zero = np.asarray(evaluate(system, y0, yf, u)["target_loss"], dtype=np.float64)
    if path is not None and path.parent.exists():
        write_json(path, {**kept, key: zero.tolist()})
    return zero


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
                       progress=ctx.progress, jobs=ctx.jobs, threads=ctx.threads, budget=ctx.budget(unit),
                       resume=ctx.resume)
        cmd = (f"python -m comparisons compare --system {name} --methods {','.join(methods)} "
               f"{ctx.common(unit)} --train-size {size}")
        return {"system": name, "command": cmd, "summary": comp.summary}

    def render(data: dict[str, Any]) -> str:
        summary = data["summary"]
        lines = [f"### {data['system']}", "", f"Command: `{data['command']}` — {summary['n_tasks']} tasks, "
                 f"{summary['train_size']} training trajectories; our figures are means {tables.se_text(summary.get('seed', 0))}. "
                 "The paper's figures stand beside the open-loop rows "
                 "of its methods (its diffusion methods plan open loop) and beside its closed-loop baselines.", "",
                 "| method | form | execution | target loss (ours) | energy (ours) | paper target loss | paper energy | "
                 "ours/paper (loss) | train s | plan s | status |",
                 "|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, s in summary["methods"].items():
            p = paper_main(data["system"], m)
            head = (f"| {m} | {FORMS[form_of(m)]} | {execution_of(m)} | {fmt(s['target_loss'], s['target_loss_se'])} | "
                    f"{fmt(s['energy'], s['energy_se'])} | ")
            head += f"{p[0]:.3g} | {p[1]:.3g} | {_ratio(s['target_loss'], p[0])} | " if p else "— | — | — | "
            lines.append(head + f"{s['train_seconds']:.1f} | {s['plan_seconds']:.2f} | {s['status']} |")
        return "\n".join(lines) + "\n"

    def findings(data: dict[str, Any], folder: Path) -> str:
        ms = data["summary"]["methods"]
        text = _zero_line(data["summary"], folder) + _medians(folder, list(ms)) + _energy_scale(name, data["summary"])
        dd = ms.get("decision-diffuser")
        for key, label in (("sedc-paper", "SEDC as published"), ("sedc", "The toolkit's SEDC")):
            sedc = ms.get(key)
            if name in paper.CLAIMS and sedc and dd and sedc["status"] == dd["status"] == "ok" and dd["target_loss"] > 0 and sedc["target_loss"] > 0:
                text += (f"\nMeasured: {label}: target loss {tables.change(sedc['target_loss'], dd['target_loss'])} than "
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

    return Unit(unit, "robustness", run, render, robustness.findings, resumable=False)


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
        sc = _scores(folder / label, ["sedc"], ("target_loss", "yf")).get("sedc")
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
                       progress=ctx.progress, jobs=ctx.jobs, threads=ctx.threads, budget=ctx.budget(section),
                       resume=ctx.resume)
        cmd = f"python -m comparisons compare --system {name} --methods {','.join(methods)} {ctx.common(section)} --train-size {size}"
        return {"system": name, "command": cmd, "summary": comp.summary}

    def render(data: dict[str, Any]) -> str:
        ms = data["summary"]["methods"]
        cut = ""
        if ms["sedc"]["status"] == "ok" and ms["sedc-no-dsd"]["status"] == "ok" and ms["sedc-no-dsd"]["target_loss"] > 0 and ms["sedc"]["target_loss"] > 0:
            cut = f"Measured: DSD's target loss is {tables.change(ms['sedc']['target_loss'], ms['sedc-no-dsd']['target_loss'])} than joint diffusion's."
        return (f"## {name}: DSD against joint diffusion\n\nCommand: `{data['command']}`\n\n" + markdown_table(ms)
                + f"\nThe paper: {paper.CLAIMS[name]}. {cut}\n")

    def findings(data: dict[str, Any], folder: Path) -> str:
        ms = data["summary"]["methods"]
        system = dynamics.make(data["summary"]["system"], **data["summary"].get("params", {}))
        null = _null_share(folder, list(ms), np.asarray(system.B)) if isinstance(system, dynamics.LinearSystem) else ""
        return _zero_line(data["summary"], folder) + null + _medians(folder, list(ms))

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


def same_tasks(a: np.ndarray, b: np.ndarray, rtol: float = 1e-10) -> bool:
    """Whether two arrays of task states (B, N) hold the same tasks: equal shapes and
    ``max |a − b| ≤ rtol · max |a|``. Simulated tasks (the jellyfish's) made from the same seed
    on two CPU models differ by the solver's round-off (about 1e-14 of the states' scale),
    which this tolerates; another seed or task count differs at the states' own scale."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.max(np.abs(a - b), initial=0.0) <= rtol * np.max(np.abs(a), initial=0.0))


def _jellyfish_findings(table: dict[str, Any], folder: Path) -> str:
    """Zero control; SEDC against each peer per task (paired, two standard errors) in each row;
    each method's 20 % ÷ 100 % target loss beside the paper's; the reference tasks. For the
    published forms' unit, SEDC is the ``jellyfish`` unit's, where both units' targets are the
    same tasks (`same_tasks`: the jellyfish's tasks are simulated, and two CPU models round the
    solver's last bits differently)."""
    rows = table["rows"]
    if not rows:
        return ""
    scores = {label: _scores(folder / label, list(row["methods"])) for label, row in rows.items()}
    if "sedc" not in scores.get("100%", {"sedc": None}):
        theirs = _scores(folder.parent / "jellyfish" / "100%", ["sedc"]).get("sedc")
        if theirs is not None and all(same_tasks(theirs["yf"], v["yf"]) for v in scores["100%"].values()):
            scores["100%"] = {"sedc": theirs, **scores["100%"]}
    first = next(iter(scores.values()), {})
    text = ""
    if first:
        any_method = next(iter(first.values()))
        system = dynamics.make("jellyfish", **next(iter(rows.values())).get("params", {}))
        y0, yf = any_method["y0"], any_method["yf"]
        zero = zero_control(system, y0, yf, folder)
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
    Unit("linear-check", "linear-check", _linear_run, _linear_render, resumable=False),
    *(_robustness_unit(n) for n in ROBUSTNESS_SYSTEMS),
    Unit("jellyfish", "jellyfish", _jellyfish_run, _jellyfish_render, _jellyfish_findings),
    Unit("jellyfish-published", "jellyfish", _jellyfish_published_run, _jellyfish_render, _jellyfish_findings),
)
SECTION_TITLES = {"main": "## Main comparison", "additions": "## SEDC as published, then the toolkit's additions one at a time",
                  "ablate": "## Ablation", "noise": "## Observation noise on training states",
                  "robustness": "## Robustness: process noise, parameter mismatch and an impulse in the plant"}


def select_units(names: tuple[str, ...], units: tuple[str, ...] = ()) -> list[Unit]:
    """The units of ``names`` (section names such as ``main``, or unit names such as
    ``main-kuramoto``; a name that is both, ``jellyfish``, is its whole section) and the units
    named exactly in ``units`` (unit names only: ``("jellyfish",)`` is that one unit, not its
    section), in report order; unknown names raise ValueError."""
    known = {u.name for u in UNITS} | set(SECTIONS)
    unknown = sorted(set(names) - known)
    if unknown:
        raise ValueError(f"unknown report section(s) {', '.join(unknown)}; expected some of {', '.join(SECTIONS)} "
                         f"or units {', '.join(u.name for u in UNITS)}")
    unknown = sorted(set(units) - {u.name for u in UNITS})
    if unknown:
        raise ValueError(f"unknown report unit(s) {', '.join(unknown)}; expected some of {', '.join(u.name for u in UNITS)}")
    return [u for u in UNITS if u.name in names or u.section in names or u.name in units]


def _selected(sections: tuple[str, ...] | None, units: tuple[str, ...]) -> list[Unit]:
    """The units `report` and `plan` take: those of ``sections`` (None: every section, or none
    where ``units`` names some) and the units ``units`` names (`select_units`)."""
    return select_units(tuple(SECTIONS if sections is None and not units else sections or ()), tuple(units))


# ------------------------------------------------------------------------------- page
#: Methods that plan with the true model (the others learn from the data or, PID, are tuned on it).
TRUE_MODEL = ("nmpc", "oracle", "min-energy", "linear-mpc")


#: SEDC's forms and executions in the main comparison, as the summary names them.
EXECUTIONS = {"sedc-paper": "as published, open loop", "sedc-paper-cl": "as published, closed loop", "sedc": "open loop",
              "sedc-cl": "closed loop"}


#: Methods that act on the measured state at every step (closed loop), besides every ``-cl``
#: form; every other method applies controls planned once from the start (open loop).
CLOSED_LOOP = ("pid", "bppo", "bc", "rdm", "rdm-toolkit", "nmpc", "learned-mpc", "linear-mpc", "sedc-mpc", "sedc-mpc-full", "sedc-mpc-learned")


def execution_of(method: str) -> str:
    """``"closed loop"`` for a method that measures the state at every step, else ``"open loop"``."""
    return "closed loop" if method.endswith("-cl") or method in CLOSED_LOOP else "open loop"


def form_of(method: str) -> str:
    """A main-table method's form (a key of `FORMS`): ``"published"`` for `sedc-paper` and the
    peers as published, ``"toolkit"`` for `sedc` and the ``-toolkit`` peers, ``"baseline"`` for
    PID, BPPO and BC, ``"learned-model"`` for `learned-mpc`, ``"true-model"`` for `TRUE_MODEL`."""
    base = method.removesuffix("-cl")
    if method in TRUE_MODEL:
        return "true-model"
    if base == "learned-mpc":
        return "learned-model"
    if base in ("pid", "bppo", "bc"):
        return "baseline"
    if base == "sedc" or base.endswith("-toolkit") or (base.startswith("sedc") and not base.startswith("sedc-paper")):
        return "toolkit"
    return "published"


def paper_main(system: str, method: str) -> tuple[float, float] | None:
    """The paper's main-table (target loss, energy) beside ``method``'s row: the paper's figure
    of the method it is a form of (`sedc-paper` and `sedc` both beside the paper's SEDC, a
    ``-toolkit`` peer beside the published peer), only where the row runs the execution the
    paper ran (its diffusion methods open loop but RDM; its baselines closed loop)."""
    base = method.removesuffix("-toolkit")
    base = "sedc" if base == "sedc-paper" else base
    if method.endswith("-cl") or base not in paper.MAIN.get(system, {}):
        return None
    return paper.MAIN[system][base]


def paired_verdict(ours: np.ndarray, theirs: np.ndarray) -> tuple[str, float, float]:
    """The paired test of the page: per task d = ours − theirs (target loss); ``"beats"`` when
    mean(d) < −2 SE(d), ``"loses to"`` when mean(d) > 2 SE(d), else ``"ties"``; with mean(d)
    and SE(d) = std(d, ddof=1)/√B. ``"not tested"`` (mean and SE nan) for fewer than two tasks,
    unequal task counts, or a score that is not finite (a diverged task)."""
    a, b = np.asarray(ours, dtype=np.float64), np.asarray(theirs, dtype=np.float64)
    if a.shape != b.shape or a.size < 2 or not (np.isfinite(a).all() and np.isfinite(b).all()):
        return "not tested", float("nan"), float("nan")
    d = a - b
    mean, se = float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size))
    if mean < -2 * se:
        return "beats", mean, se
    if mean > 2 * se:
        return "loses to", mean, se
    return "ties", mean, se


def _verdict(method: str, ms: dict[str, dict[str, Any]], scores: dict[str, dict[str, np.ndarray]],
             tested: list[int] | None = None) -> str:
    """One execution of SEDC against the model-free methods of the same execution that ran, by
    `paired_verdict` on the per-task target loss of the saved controls. SEDC as published
    (``sedc-paper``) meets the published peers and the baselines; the toolkit's SEDC meets
    every model-free method, the ``-toolkit`` peers included. For each comparison that reached
    a verdict other than "not tested", its number of tasks is appended to ``tested`` where
    given."""
    tl = ms[method]["target_loss"]
    published = method.startswith("sedc-paper")
    rivals = [m for m, s in ms.items() if m not in TRUE_MODEL and not m.startswith("sedc") and s["status"] == "ok"
              and execution_of(m) == execution_of(method) and not (published and form_of(m) == "toolkit")]
    if not rivals:
        return f"{tl:.3g}; no model-free method of this execution ran beside it"
    if method not in scores:
        return f"{tl:.3g}; not tested (its per-task scores are missing)"
    groups: dict[str, list[str]] = {"beats": [], "ties": [], "loses to": [], "not tested": []}
    for m in rivals:
        if m not in scores:
            continue
        word, mean, se = paired_verdict(scores[method]["target_loss"], scores[m]["target_loss"])
        if tested is not None and word != "not tested":
            tested.append(int(np.asarray(scores[m]["target_loss"]).size))
        groups[word].append(f"{m} ({ms[m]['target_loss']:.3g}; d = {mean:.2g} ± {se:.2g})")
    parts = [f"{word} {', '.join(names)}" for word, names in groups.items() if names]
    return f"{tl:.3g}: " + "; ".join(parts) if parts else f"{tl:.3g}; its rivals' per-task scores are missing"


def _two_se_level(n: int) -> float:
    """The false-alarm rate of `paired_verdict` over n tasks for normal, truly tied d:
    P(|T| > 2) = 2 sf_t(2; n − 1), T Student's t with n − 1 degrees of freedom (4.55 % as
    n → ∞, 5.1 % at n = 50, 10.2 % at n = 6)."""
    return float(2 * scipy.stats.t.sf(2.0, n - 1))


def verdicts(summaries: dict[str, Any], folders: dict[str, Path] | None = None) -> str:
    """Per system: SEDC in each execution against the model-free methods of the same execution
    (learned from the same data, or PID tuned on it) by the paired test `paired_verdict` over
    the tasks (the per-task scores of ``folders[system]/controls/``); then the true-model
    methods' target loss, and SEDC's energy against the oracle's; last, how many paired tests
    the summary made and their false-alarm rate at each task count (`_two_se_level`), none
    corrected for the others."""
    lines = ["## Summary", "",
             "SEDC in each execution against the model-free methods of the same execution (open loop: controls planned "
             "once from the start; closed loop: acting on the measured state at every step), by a paired test over the "
             "tasks: d = SEDC's target loss − the other's, per task; SEDC *beats* a method when mean(d) < −2 SE(d), "
             "*loses to* it when mean(d) > 2 SE(d), and *ties* otherwise (on the saved controls: the first seed's "
             "where several seeds ran). SEDC as published (`sedc-paper`) meets the "
             "published peers and the baselines; the toolkit's SEDC meets every model-free method, the peers with the "
             "toolkit's planner (`-toolkit`) included. Then the true-model methods, and SEDC's "
             "energy against the oracle's (the true-model minimum-energy solution that reaches the target).", ""]
    folders = folders or {}
    tested: list[int] = []
    for name, summary in summaries.items():
        ms = summary["methods"]
        runs = [m for m in EXECUTIONS if m in ms and ms[m]["status"] == "ok"]
        if not runs:
            status = ms.get("sedc", {}).get("status", "absent")
            lines.append(f"- **{name}**: SEDC did not run ({status}).")
            continue
        scores = _scores(folders[name], list(ms), ("target_loss",)) if name in folders else {}
        text = "; ".join(f"SEDC {EXECUTIONS[m]} {_verdict(m, ms, scores, tested)}" for m in runs) + "."
        best_tl = min(ms[m]["target_loss"] for m in runs)
        for m in (m for m in TRUE_MODEL if m in ms and ms[m]["status"] == "ok" and m != "oracle"):
            ml = ms[m]["target_loss"]
            text += (f" The true-model {m} ({execution_of(m)}) reaches {ml:.3g} ({'below' if ml < best_tl else 'above'} "
                     f"SEDC's best, at energy {ms[m]['energy']:.3g}).")
        oracle = ms.get("oracle")
        if oracle and oracle["status"] == "ok" and oracle["energy"]:
            text += (f" SEDC's energy against the oracle's {oracle['energy']:.3g} (oracle target loss "
                     f"{oracle['target_loss']:.2g}): "
                     + ", ".join(f"{EXECUTIONS[m]} {ms[m]['energy'] / oracle['energy']:#.3g}×" for m in runs) + ".")
        lines.append(f"- **{name}**: {text}")
    if tested:
        counts = sorted(set(tested), reverse=True)
        levels = ", ".join(f"{100 * _two_se_level(n):.2g} % over {n} tasks" for n in counts)
        lines += ["", f"Each verdict is one test. For two methods whose scores truly tie, it reads as a win or a loss "
                      f"with probability P(|t| > 2), t with n − 1 degrees of freedom over n tasks (for normal d): "
                      f"{levels}. The summary makes {len(tested)} such tests and corrects none for the others, so a few "
                      f"of its verdicts near two standard errors could read otherwise on other tasks."]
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
        for m in ("learned-mpc", "nmpc", "oracle", "sedc-paper", "sedc", "sedc-cl"):
            s = summary["methods"].get(m)
            if s is None:
                continue
            key = "sedc" if m in ("sedc-paper", "sedc") else m  # the paper's SEDC beside both open-loop SEDC rows
            p = paper.MPC.get(name, {}).get(key)
            ref = f"{p[0]:.3g} / {p[1]:.3g} / ~{p[2]:g}" if p else "—"
            model = "true" if m in TRUE_MODEL else "learned"
            lines.append(f"| {name} | {m} | {model} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | "
                         f"{(s['train_seconds'] + s['plan_seconds']) / n:.2f} | {ref} |")
    return "\n".join(lines) + "\n"


def gsf_models(data: dict[str, Any]) -> list[tuple[str, list[dict[str, Any]]]]:
    """Every model in a unit's record ``data`` that ran GSF rounds, as ``(label, rounds)``:
    ``rounds`` is its ``history["gsf"]`` as the harness saved it (one dict per round, with
    ``best_step``, ``finetune_steps`` and ``validation_size``; rounds that had too few usable
    plans to fine-tune on are left out); ``label`` names the method
    (``data["summary"]["methods"][m]``), the row and method (``data["rows"][r]["methods"][m]``:
    ``"sedc at 100%"``) or the row alone (the additions' ``data["rows"][r]``). Methods of one
    row whose rounds are identical (one model planned two ways: ``sedc`` and ``sedc-cl``) share
    one label, joined by ``/``. In the record's order."""
    found: list[tuple[str | None, str, list[dict[str, Any]]]] = []

    def rounds(entry: Any) -> list[dict[str, Any]] | None:
        """The rounds that fine-tuned (a round with fewer than two usable plans has no ``best_step``)."""
        g = entry.get("gsf") if isinstance(entry, dict) else None
        tuned = [r for r in g if isinstance(r, dict) and "best_step" in r] if isinstance(g, list) else []
        return tuned or None

    for m, entry in ((data.get("summary") or {}).get("methods") or {}).items():
        if g := rounds(entry):
            found.append((None, m, g))
    for r, row in (data.get("rows") or {}).items():
        if not isinstance(row, dict):
            continue
        if g := rounds(row):
            found.append((None, r, g))
        for m, entry in (row.get("methods") or {}).items():
            if g := rounds(entry):
                found.append((r, m, g))
    groups: dict[tuple[str | None, str], tuple[list[str], list[dict[str, Any]]]] = {}
    for row, name, recs in found:
        key = (row, json.dumps(recs, sort_keys=True, default=str))
        groups.setdefault(key, ([], recs))[0].append(name)
    return [("/".join(names) + ("" if row is None else f" at {row}"), recs) for (row, _), (names, recs) in groups.items()]


def gsf_line(data: dict[str, Any]) -> str:
    """The page's line on what the unit's GSF rounds did (`gsf_models`): a round is *kept*
    when a fine-tuning step beat the round's starting weights on its validation trajectories
    (``best_step`` > 0: the model goes on from that step's weights) or when it ran without a
    validation check (``best_step`` None: its last step's weights), else *discarded* (the
    starting weights are restored, and the model plans as its training before the round left
    it). Empty where no model ran GSF."""
    models = gsf_models(data)
    if not models:
        return ""

    def kept(r: dict[str, Any]) -> bool:
        return r.get("best_step") is None or r["best_step"] > 0

    def one(label: str, recs: list[dict[str, Any]]) -> str:
        if len(recs) > 1:
            return f"{label} ({sum(map(kept, recs))} of {len(recs)} rounds kept)"
        r = recs[0]
        if not kept(r):
            return label
        if r.get("best_step") is None:
            return f"{label} (no validation check)"
        return f"{label} (best at step {r['best_step']} of {r.get('finetune_steps')})"

    kept_by = [one(lbl, recs) for lbl, recs in models if any(map(kept, recs))]
    dropped = [one(lbl, recs) for lbl, recs in models if not any(map(kept, recs))]
    parts = ([f"kept by {', '.join(kept_by)}"] if kept_by else []) + (
        [f"every round discarded by {', '.join(dropped)}"] if dropped else [])
    return ("**GSF** (from each model's training history; a round is kept when one of its fine-tuning steps "
            "beats the round's starting weights on its validation trajectories, else discarded, and the model "
            "plans with the weights it had before the round): " + "; ".join(parts) + ".\n")


def _reading(unit: str, record: dict[str, Any], folder: Path) -> str:
    """The unit's reading (`comparisons.readings`: ``comparisons/readings/<unit>.md``) with its
    figures filled from ``record``'s data and the saved controls in ``folder``; headed by the
    code version its words were written for, with a warning where the record is of another.
    Empty where the unit has no reading."""
    loaded = readings.load(unit)
    if loaded is None:
        return ""
    written, template = loaded
    text, _ = readings.fill(template, readings.namespace(record["data"], folder))
    stale = ("" if written == record["code_version"] else
             f"; its figures are this run's ({record['code_version']}), its words were written for {written}'s and may no longer fit them")
    return f"**Reading** (`comparisons/readings/{unit}.md`, written for code version {written}{stale}): {text}\n"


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


#: Minutes each unit took on a two-core AMD EPYC (AVX2 or AVX-512: the page's machine column; one torch thread each, mostly two units at a
#: time; a resumed unit's earlier tries included), as the page's ``timings.json`` holds them,
#: each at the code version of the page's last column (7a1b48e2e4ee or 4e5a55e8b00f). ``units_at_once > 1`` and an executor start the longest
#: first so that the last to finish is a short one; nothing else reads them.
EXPECTED_MINUTES: dict[str, float] = {
    "additions-burgers": 114.2, "main-burgers": 81.1, "main-swing39": 63.5,
    "robustness-pendulum": 46.8, "additions-pendulum": 67.8, "dmd-order": 63.1, "jellyfish": 77.0,
    "ablate-pendulum": 49.4, "jellyfish-published": 64.4, "ablate-burgers": 11.6,
    "main-pendulum": 30.7, "additions-swing39": 84.2, "linear-check": 14.8, "noise-burgers": 11.0,
    "rank-deficient": 14.1, "nonaffine": 14.8, "robustness-kuramoto": 11.3,
    "additions-kuramoto": 11.3, "sweep": 17.9, "main-kuramoto": 17.1, "noise-kuramoto": 9.6,
    "dmd-gamma": 9.5, "ablate-kuramoto": 7.4,
}


#: Units that each need about half of a 24 GiB machine's memory (the jellyfish's training:
#: side by side, the kernel killed one of them for memory). With
#: ``units_at_once > 1`` on this machine's executor they never run beside each other
#: (`Task.group`); each still runs beside any other unit.
MEMORY_HEAVY: frozenset[str] = frozenset({"jellyfish", "jellyfish-published"})
#: Units that can train the same model on the same data (`comparisons.trainings`), by the
#: system they train on: their main table, additions, ablation and noise study, and on
#: kuramoto the sweep and DMD γ. With ``units_at_once > 1`` the units of one group never run
#: beside each other (`unit_group`), so that a later one loads what an earlier one saved
#: instead of training the same model at the same time. Which units share which trainings,
#: and that none shares across groups, is what `python bench/report_trainings.py` prints. The
#: linear check and the robustness studies train outside `harness.run_method` and share
#: nothing; the jellyfish's two units are one group for their memory too (`MEMORY_HEAVY`).
TRAINING_GROUPS: dict[str, tuple[str, ...]] = {
    "kuramoto": ("main-kuramoto", "additions-kuramoto", "sweep", "ablate-kuramoto", "dmd-gamma", "noise-kuramoto"),
    "pendulum": ("main-pendulum", "additions-pendulum", "ablate-pendulum"),
    "burgers": ("main-burgers", "additions-burgers", "ablate-burgers", "noise-burgers"),
    "swing39": ("main-swing39", "additions-swing39"),
    "jellyfish": ("jellyfish", "jellyfish-published"),
}


def unit_group(name: str) -> str | None:
    """The `Task.group` of unit ``name`` when units run side by side: its `TRAINING_GROUPS`
    key, else ``"memory"`` for a `MEMORY_HEAVY` unit, else None (no constraint). Units of one
    group run one after another, longest first, while other groups' units fill the other
    workers."""
    group = next((g for g, members in TRAINING_GROUPS.items() if name in members), None)
    return group if group is not None else ("memory" if name in MEMORY_HEAVY else None)


def stderr_progress(msg: str) -> None:
    """A progress sink that prints ``msg`` to stderr (the command line's, and a unit worker's)."""
    print(msg, file=sys.stderr, flush=True)


#: The file in a unit's folder while the unit runs: what started the run (`_started`), when
#: (``since``, seconds since the epoch) and the seconds of the earlier tries it continues
#: (``earlier_seconds``). A finished run removes it; an interrupted one keeps it in its
#: partial folder (`_run_unit`).
STARTED = ".unit-started.json"


def _started(unit: Unit, settings: dict[str, Any], version: str) -> dict[str, Any]:
    """What a partial run of ``unit`` must have been started with to be continued: the unit,
    its settings, `code_version` and the machine (`executors.machine_name`: training differs
    by CPU model)."""
    return {"unit": unit.name, "settings": settings, "code_version": version, "machine": machine_name()}


def _continuable(folder: Path, started: dict[str, Any]) -> dict[str, Any] | None:
    """The `STARTED` file of the interrupted run in ``folder`` when that run was started with
    ``started`` (`_started`), else None (no such file, or another unit, settings, code or machine)."""
    try:
        info = json.loads((folder / STARTED).read_text())
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) and {k: info.get(k) for k in started} == started else None


def _stop_partial(folder: Path, partial: Path, started: dict[str, Any], resumable: bool) -> None:
    """Move the interrupted run in ``folder`` to ``partial`` (replacing an older one), its try's
    seconds added to its ``earlier_seconds``, when ``resumable`` and it was started with
    ``started``; otherwise remove it. Its try ended at its newest file's time."""
    if partial.exists():
        shutil.rmtree(partial)
    info = _continuable(folder, started) if resumable else None
    if info is None:
        shutil.rmtree(folder)
        return
    last = max((f.stat().st_mtime for f in folder.rglob("*") if f.is_file() and f.name != STARTED),
               default=float(info["since"]))
    info["earlier_seconds"] = float(info.get("earlier_seconds", 0.0)) + max(0.0, last - float(info["since"]))
    write_json(folder / STARTED, info)
    folder.rename(partial)


def _run_unit(unit: Unit, ctx: Context, settings: dict[str, Any], version: str) -> dict[str, Any]:
    """Run ``unit`` in ``ctx.out/<unit>``, store its record in ``ctx.out/units/`` and return it
    as stored.

    What an earlier run of the unit left in that folder (the saved controls its record on the
    page describes) is moved aside to ``ctx.out/.<unit>.previous`` first and removed once the
    new record is stored. If the run raises or is interrupted (Ctrl-C, SIGTERM), the earlier
    folder is put back, so the page's folder and record still agree, and the interrupted run
    is kept in ``ctx.out/.<unit>.partial``. If the process was killed outright, the next run
    of the unit finds the partial run by its `STARTED` file, keeps it the same way and uses
    the aside folder as the earlier run. The unit's comparisons share trainings through
    ``ctx.trainings`` (`comparisons.trainings.sharing`).

    A `Unit.resumable` unit continues a partial run started with the same `_started` (unit,
    settings, `code_version`, machine): the (seed, method) results it finished are kept and
    only the rest run (``ctx.resume``). Any other partial run is dropped and the unit starts
    afresh. The record's ``seconds`` are this try's; a continued run's record adds
    ``earlier_seconds``, those of the tries before it."""
    if ctx.progress:
        ctx.progress(f"[report] {unit.name}")
    folder, aside, partial = ctx.out / unit.name, ctx.out / f".{unit.name}.previous", ctx.out / f".{unit.name}.partial"
    started = _started(unit, settings, version)
    if (folder / STARTED).exists():  # an earlier try was killed outright: the folder holds its partial run
        _stop_partial(folder, partial, started, unit.resumable)
    if aside.is_dir():  # ... and the aside folder is what the record describes
        if folder.exists():
            shutil.rmtree(folder)
    elif folder.is_dir():
        folder.rename(aside)
    earlier, resume = 0.0, False
    if partial.is_dir():
        info = _continuable(partial, started) if unit.resumable else None
        if info is not None:
            partial.rename(folder)
            earlier, resume = float(info.get("earlier_seconds", 0.0)), True
            if ctx.progress:
                ctx.progress(f"[report] {unit.name}: continuing the interrupted run of {earlier / 60:.1f} min")
        else:
            shutil.rmtree(partial)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / STARTED, {**started, "since": time.time(), "earlier_seconds": earlier})
    start = time.perf_counter()
    try:
        with sharing(ctx.trainings):
            data = unit.run(replace(ctx, resume=resume))
        rec = {"unit": unit.name, "settings": settings, "code_version": version, "seconds": time.perf_counter() - start,
               **({"earlier_seconds": earlier} if resume else {}),
               "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "node": node_name(),
               "machine": started["machine"], "jobs": ctx.jobs, "threads": ctx.threads, "data": data}
        path = ctx.out / "units" / f"{unit.name}.json"
        write_json(path, rec)
    except BaseException:
        if folder.exists():
            _stop_partial(folder, partial, started, unit.resumable)
        if aside.is_dir():
            aside.rename(folder)
        raise
    (folder / STARTED).unlink(missing_ok=True)
    if aside.is_dir():
        shutil.rmtree(aside)
    return json.loads(path.read_text())  # the page renders what was stored, resumed or not


def _run_unit_worker(name: str, out: str, preset: str, seeds: list[int], n_tasks: int, jobs: int, threads: int,
                     settings: dict[str, Any], version: str, verbose: bool, device: str | None = None,
                     trainings: TrainingStore | None = None) -> dict[str, Any]:
    """`_run_unit` as a task of `report`'s executor (units are closures: the worker looks its
    unit up by name)."""
    ctx = Context(Path(out), preset, seeds, n_tasks, jobs, threads, stderr_progress if verbose else None, device,
                  trainings=trainings)
    return _run_unit(select_units((), (name,))[0], ctx, settings, version)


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
           sections: tuple[str, ...] | None = None, progress: Callable[[str], None] | None = print, jobs: int = 1,
           threads: int = 1, resume: bool = False, units_at_once: int = 1, executor: Executor | None = None,
           device: str | None = None, units: tuple[str, ...] = (), share_trainings: bool = True) -> Path:
    """Run the units of ``sections`` and ``units`` (`select_units`; ``sections=None`` is every
    section, or none when ``units`` names some) into ``out`` and write the page; returns its path.

    Without ``resume`` the folder is emptied first (it must be empty or hold an earlier report:
    ``timings.json`` or ``units/``) and every unit runs. With ``resume`` a unit whose record
    in ``out/units/`` has the same settings and `code_version` is kept, the others run (see
    the module docstring). ``jobs`` worker processes of ``threads`` torch threads run each
    comparison's methods. ``units_at_once > 1`` runs that many units side by side, each in a
    spawned process of its own (longest first, by `EXPECTED_MINUTES`; the units of one
    `TRAINING_GROUPS` group one after another, `unit_group`); every unit's numbers are those
    it has alone, as each runs from its own seeds. On a two-core machine
    ``units_at_once=2, jobs=1, threads=1`` keeps both cores busy; ``jobs`` alone cannot (the
    sweep and the noise study train one method per row).

    ``executor`` (`comparisons.executors`, e.g. a `RayExecutor`; not beside ``units_at_once >
    1``) runs every unit as one task, longest first, its methods one after another inside it
    with the executor's torch threads; a unit that ran on another machine sends back the
    files it wrote (`_run_unit_shipped`). ``device`` (``"cuda"``) trains the diffusion methods
    there (a unit setting, in its budget). Each unit's record names the node it ran on.

    A unit that fails (its task raised, or its worker died on every try) is left out of the
    page, which says so; the others go on, and after the page is written `ReportIncomplete`
    names the failed units (``resume=True`` then runs exactly those).

    ``share_trainings``: units on this machine share the diffusion trainings they have in
    common through ``out/.trainings/`` (the module docstring); a unit shipped to another
    machine trains its own."""
    if isinstance(units_at_once, bool) or not isinstance(units_at_once, int) or units_at_once < 1:
        raise ValueError(f"units_at_once must be a positive int; got {units_at_once!r}")
    if executor is not None and units_at_once > 1:
        raise ValueError(f"units_at_once={units_at_once} beside an executor: the executor decides how many units run at once")
    out = Path(out)
    selected = _selected(sections, units)
    if out.exists() and any(out.iterdir()) and not resume:
        if not ((out / "timings.json").exists() or (out / "units").is_dir()):
            raise ValueError(f"refusing to clear {out}: it is not empty and holds no earlier report (timings.json)")
        shutil.rmtree(out)
    (out / "units").mkdir(parents=True, exist_ok=True)
    n_tasks = n_tasks or experiments.TASKS[preset]
    version = code_version()
    store = TrainingStore(out / ".trainings", version) if share_trainings else None
    ctx = Context(out, preset, list(seeds), n_tasks, jobs, threads, progress, device, trainings=store)
    records: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = {}
    pending: list[tuple[Unit, dict[str, Any]]] = []
    for unit in selected:
        settings = unit_settings(unit, ctx)
        rec = _load_record(out / "units" / f"{unit.name}.json", settings, version) if resume else None
        if rec is None:
            pending.append((unit, settings))
        else:
            records[unit.name] = rec
            if progress:
                progress(f"[report] {unit.name}: kept ({unit_seconds(rec) / 60:.1f} min, finished {rec['finished']})")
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
                                                     progress is not None, device, store), f"report {u.name}",
                          unit_group(u.name)) for u, st in pending]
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
        selected = [u for u in UNITS if u.name in records or u.name in failed]
    page = write_page(out, [u for u in selected if u.name in records], records, preset, seeds, n_tasks, version, failed)
    if failed:
        raise ReportIncomplete(page, failed)
    return page


def makespan(minutes: list[float], groups: list[str | None], workers: int) -> float:
    """Wall-clock minutes of running jobs of ``minutes`` on ``workers`` slots as the report's
    local executor does (`comparisons.executors.LocalExecutor`): in the given order, each free
    slot takes the first waiting job whose group (``groups``, None for none) has no job
    running. With one slot it is the sum; with enough slots and no groups, the longest job."""
    if workers < 1:
        raise ValueError(f"workers must be a positive int; got {workers!r}")
    if len(minutes) != len(groups):
        raise ValueError(f"minutes and groups must have one entry per job; got {len(minutes)} and {len(groups)}")
    waiting = list(zip(minutes, groups))
    running: list[tuple[float, str | None]] = []  # (end, group)
    now = 0.0
    while waiting or running:
        busy = {g for _, g in running if g is not None}
        i = next((i for i, (_, g) in enumerate(waiting) if g is None or g not in busy), None)
        if len(running) < workers and i is not None:
            m, g = waiting.pop(i)
            running.append((now + m, g))
            continue
        end = min(e for e, _ in running)
        now = end
        running = [(e, g) for e, g in running if e != end]
    return now


@dataclass(frozen=True)
class PlannedUnit:
    """One unit of a report as `plan` sees it before anything runs: ``kept`` when ``--resume``
    would keep its record, its tasks and budget (None: the preset's), and ``minutes``, the
    `EXPECTED_MINUTES` figure times the seeds (preset cpu only; None where no figure was measured)."""

    name: str
    kept: bool
    tasks: int
    budget: dict[str, Any] | None
    minutes: float | None


def plan(out: str | Path = "docs/results", preset: str = "cpu", seeds: list[int] = [0], n_tasks: int | None = None,
         sections: tuple[str, ...] | None = None, units: tuple[str, ...] = (), resume: bool = False,
         device: str | None = None) -> list[PlannedUnit]:
    """What `report` with these arguments would run, without running or writing anything: the
    units it selects (`select_units`), in report order, each kept (``resume`` and a record in
    ``out/units/`` with the same settings and `code_version`) or to run, with its tasks, budget
    and expected minutes. The minutes are `EXPECTED_MINUTES` (what the unit took at preset
    cpu with seed 0 on a two-core AMD EPYC, one torch thread) times ``len(seeds)`` (every seed
    trains its own models and plans every task). No figure is scaled to other settings: a
    unit whose tasks, budget or device differ from the page's, or any preset but cpu, gets None."""
    out = Path(out)
    selected = _selected(sections, units)
    n_tasks = n_tasks or experiments.TASKS[preset]
    version = code_version() if resume else ""
    ctx = Context(out, preset, list(seeds), n_tasks, 1, 1, None, device)
    page = Context(out, "cpu", [0], experiments.TASKS["cpu"], 1, 1, None)
    planned = []
    for unit in selected:
        settings = unit_settings(unit, ctx)
        kept = resume and _load_record(out / "units" / f"{unit.name}.json", settings, version) is not None
        same = preset == "cpu" and device is None and settings["n_tasks"] == page.tasks(unit.name) \
            and settings["budget"] == page.budget(unit.name)
        minutes = EXPECTED_MINUTES.get(unit.name) if same else None
        planned.append(PlannedUnit(unit.name, kept, settings["n_tasks"], settings["budget"],
                                   None if minutes is None else minutes * len(seeds)))
    return planned


def plan_text(planned: list[PlannedUnit], units_at_once: int = 1) -> str:
    """`plan`'s units as a plain-text table (unit, kept or runs, tasks, budget, expected
    minutes), then the unit-minutes of those that run and the wall clock of running them
    ``units_at_once`` at a time, longest first, one `TRAINING_GROUPS` group at a time
    (`makespan`, as `report` schedules them), and with two at a time where ``units_at_once``
    is 1. Units without a figure are counted and named, not guessed."""
    width = max([len(p.name) for p in planned] + [4])
    lines = [f"{'unit':{width}s}  {'':5s}  {'tasks':>5s}  {'minutes':>7s}  budget"]
    for p in planned:
        mins = "-" if p.kept else ("?" if p.minutes is None else f"{p.minutes:.1f}")
        lines.append(f"{p.name:{width}s}  {'kept' if p.kept else 'runs':5s}  {p.tasks:5d}  {mins:>7s}  {_budget_text(p.budget)}")
    run = sorted((p for p in planned if not p.kept), key=lambda p: -EXPECTED_MINUTES.get(p.name, 0.0))
    known = [p for p in run if p.minutes is not None]
    unknown = [p.name for p in run if p.minutes is None]
    total = sum(p.minutes for p in known)
    lines.append("")
    lines.append(f"{len(planned) - len(run)} kept, {len(run)} to run: {total:.1f} unit-minutes "
                 f"({total / 60:.1f} h of one core; each unit's last measured time, comparisons.report.EXPECTED_MINUTES: a two-core AMD EPYC, "
                 "one torch thread per unit)")
    for n in sorted({units_at_once, 2} if units_at_once == 1 and len(known) > 1 else {units_at_once}):
        wall = makespan([p.minutes for p in known], [unit_group(p.name) for p in known], n)
        lines.append(f"wall clock with --units-at-once {n}: {wall:.1f} min ({wall / 60:.1f} h), longest first, "
                     "one training group at a time")
    if unknown:
        lines.append(f"no measured minutes for {len(unknown)} unit(s) at these settings (other preset, tasks, budget "
                     f"or device), left out of the sums: {', '.join(unknown)}")
    return "\n".join(lines)


def unit_seconds(record: dict[str, Any]) -> float:
    """A unit's own seconds, all tries: the record's ``seconds`` (its last try) plus the
    ``earlier_seconds`` of the interrupted tries that try continued (0 where none). The
    methods an earlier try finished were kept, not run again, so the last try alone
    understates what the unit cost."""
    return float(record["seconds"]) + float(record.get("earlier_seconds", 0.0))


def _minutes_text(record: dict[str, Any]) -> str:
    """The units table's minutes: all tries (`unit_seconds`), how they split where an earlier
    try was continued, e.g. ``59.0 (44.5 + 14.5 earlier)``, and ``--jobs N`` where the unit ran
    N worker processes side by side (its minutes are then wall clock, not one process's; the
    record's ``jobs``, absent from records made before the field)."""
    earlier = float(record.get("earlier_seconds", 0.0))
    text = f"{unit_seconds(record) / 60:.1f}"
    text += f" ({record['seconds'] / 60:.1f} + {earlier / 60:.1f} earlier)" if earlier > 0 else ""
    return text + (f", --jobs {int(record['jobs'])}" if int(record.get("jobs") or 1) > 1 else "")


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
    total = sum(unit_seconds(r) for r in records.values())
    wall, most = _wall_clock(records)
    by_section: dict[str, float] = {}
    for u in units:
        by_section[u.section] = by_section.get(u.section, 0.0) + unit_seconds(records[u.name])
    seed_arg = ",".join(map(str, seeds))
    asked = [u for u in UNITS if u in units or u.name in failed]
    sel = "" if len(asked) == len(UNITS) else " --units " + ",".join(u.name for u in asked)
    finished = sorted(r["finished"] for r in records.values()) or ["(none)"]
    stale = [u.name for u in units if records[u.name]["code_version"] != version]
    header = [
        "# Reproduction report", "",
        f"Regenerated by `python -m comparisons report --preset {preset} --seeds {seed_arg} --tasks {n_tasks}{sel}` "
        f"(code version {version}; units finished {finished[0]} to {finished[-1]}). The units took {total / 60:.1f} min "
        f"on this machine in all ({', '.join(f'{k} {v / 60:.1f} min' for k, v in by_section.items())}; a unit's time "
        "includes the earlier tries that a resumed run continued), during "
        f"{wall / 60:.1f} min of wall clock (the union of their last tries' run intervals; at most {most} at once: "
        "`--units-at-once N` runs N side by side).",
        "Every number below comes from those runs; the paper's numbers are quoted beside ours. Each unit's reading "
        "(`comparisons/readings/<unit>.md`) has every figure filled from that unit's results. The systems follow this "
        "toolkit's cards, which fix details the paper leaves open, so absolute numbers need not match.", "",
        *([f"This page holds {len(units)} of the report's {len(UNITS)} units; not on it yet: "
           f"{', '.join(u.name for u in UNITS if u not in units)}.", ""] if len(units) < len(UNITS) else []),
        *([f"Failed in this run, so not on the page: {'; '.join(f'{u}: {r}' for u, r in failed.items())}. The same "
           "command with `--resume` runs exactly these.", ""] if failed else []),
        *([f"**Stale units**: {', '.join(stale)} ran at an earlier code version (the table's last column) and have not "
           f"been rerun at {version}; their figures are those of that code, not of the current one. "
           f"`python -m comparisons report --preset {preset} --seeds {seed_arg} --tasks {n_tasks} --resume --units "
           f"{','.join(stale)}` reruns exactly them ({sum(unit_seconds(records[u]) for u in stale) / 60:.1f} min of their own when "
           "they last ran).", ""] if stale else []),
        "Each unit's tasks, its diffusion methods' training budget (SEDCConfig fields replacing the preset's; "
        "'preset' = none), minutes (all tries; `--jobs N` where it ran N worker processes side by side, whose "
        "minutes are wall clock), finishing time, the node it ran on, that node's CPU and PyTorch (`executors.machine_name`: "
        "the same code and seeds can train to other weights on another CPU model; '—' where the record predates the field) "
        "and its code version:", "",
        "| unit | tasks | budget | minutes | finished | node | machine | code version |", "|---|---|---|---|---|---|---|---|",
        *(f"| {u.name} | {records[u.name]['settings']['n_tasks']} | {_budget_text(records[u.name]['settings'].get('budget'))} | "
          f"{_minutes_text(records[u.name])} | {records[u.name]['finished']} | {records[u.name].get('node', '—')} | "
          f"{records[u.name].get('machine', '—')} | {records[u.name]['code_version']} |" for u in units),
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
        gsf = gsf_line(records[u.name]["data"])
        if gsf:
            body.append(gsf)
        reading = _reading(u.name, records[u.name], out / u.name)
        if reading:
            body.append(reading)
    if summaries:
        body.append(_mpc_table(summaries))
    page = out / "README.md"
    write_text(page, "\n".join(body))
    write_json(out / "timings.json", {"total_seconds": total, "wall_clock_seconds": wall, "sections": by_section,
                                      "units": {u.name: unit_seconds(records[u.name]) for u in units},
                                      "nodes": {u.name: records[u.name].get("node") for u in units},
                                      **({"failed": failed} if failed else {}),
                                      "preset": preset, "seeds": list(seeds), "n_tasks": n_tasks, "code_version": version})
    return page
