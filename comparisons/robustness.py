"""Robustness: every controller in a perturbed plant (process noise, parameter mismatch, an impulse).

Every method trains once, on the nominal system's data (``system.dataset(train_size, seed)``),
and is then run on the same tasks in one plant per perturbation (a row). A closed-loop method
runs its loop in the perturbed plant, step by step, measuring its state (`dynamics.Plant`); an
open-loop method's controls do not depend on the plant and are planned once. Every method's
applied controls are re-simulated in the row's plant with the row's noise and impulse, the same
draws for every method (common random numbers), and scored by target loss and energy as
everywhere else.

Perturbations (`Perturbation`), with the scales they are measured in fixed from the training
data (`scales`): per component ``s_i``, the RMS per-interval state change
``sqrt(mean_{n,t} (y_{t+1,i} - y_{t,i})²)``, and ``σ_i``, the standard deviation of the
training states.

* ``noise σ``: ``y_{t+1} = F(y_t, u_t) + σ · s ⊙ ε_t``, ``ε_t ~ N(0, I)`` per task and interval.
  The same ``ε`` serves every level (scaled), so the levels differ by size, not by draw.
* ``mismatch δ``: the plant's parameters are the model's times ``1 + δ``
  (`MISMATCH_PARAMETERS`: kuramoto γ, pendulum m and μ, burgers ν); the controllers keep the
  nominal model (``nmpc``) or the nominal data (the learned methods). swing39 has no damping
  parameter on its card (its constants come from the data file), so it has no mismatch rows.
* ``impulse a``: on arrival at step ``T // 2`` the state jumps by ``a · σ ⊙ ξ``,
  ``ξ ~ N(0, I)`` per task.

Methods (`METHODS`): ``sedc`` (open loop), ``sedc-cl``, ``rdm``, ``decision-diffuser-cl``,
``pid``, ``nmpc`` (the nominal model, receding), ``learned-mpc``, and SEDC warm-starting MPC
(`comparisons.hybrid`): ``sedc-mpc`` (nominal model, window ``ceil(T/4)``), ``sedc-mpc-full``
(nominal model, whole remaining horizon: the warm start alone), ``sedc-mpc-learned`` (the
learned forward model of ``learned-mpc``, same window). ``sedc``, ``sedc-cl`` and the
``sedc-mpc`` forms share one SEDC model and one open-loop plan per task; ``learned-mpc`` and
``sedc-mpc-learned`` share one forward model.

Outputs in ``out``: ``results.json`` (rows → methods → scores, time per task, solver iterations
per task where the method reports them), ``results.md`` (the tables, with the command),
``robustness.png`` (target loss against perturbation size per method),
``controls/<row>/<method>.npz`` (``y0``, ``yf``, ``u``, ``y``, ``target_loss``, ``energy``) and
``plants/<row>.npz`` (the row's noise ``w`` (B, T, N), impulse ``d`` (B, N), ``impulse_step``,
the plant's parameters as JSON), from which any re-simulation can be repeated.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

import dynamics
from dynamics.metrics import energy, target_loss

from . import methods as registry
from .experiments import score_cell
from .harness import _se, check_out, write_json, write_text
from .hybrid import SEDCMPC, default_window
from .readings import rank_direction

METHODS: tuple[str, ...] = ("sedc", "sedc-cl", "rdm", "decision-diffuser-cl", "pid", "nmpc", "learned-mpc",
                            "sedc-mpc", "sedc-mpc-full", "sedc-mpc-learned")
MISMATCH_PARAMETERS: dict[str, tuple[str, ...]] = {"kuramoto": ("gamma",), "pendulum": ("m", "mu"), "burgers": ("nu",)}
NOISE: tuple[float, ...] = (0.05, 0.1, 0.2)
MISMATCH: tuple[float, ...] = (-0.2, 0.2)
IMPULSE: tuple[float, ...] = (0.2,)
KINDS = ("nominal", "noise", "mismatch", "impulse")
#: Seed streams of the noise and impulse draws (with the run's seed).
NOISE_STREAM, IMPULSE_STREAM = 101, 102


@dataclass(frozen=True)
class Perturbation:
    """One row: ``kind`` in `KINDS` and its ``level`` (σ, δ or a; 0 for nominal)."""

    kind: str
    level: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"perturbation kind must be one of {', '.join(KINDS)}; got {self.kind!r}")
        if not math.isfinite(self.level) or (self.kind in ("noise", "impulse") and self.level < 0) or (self.kind == "mismatch" and self.level <= -1):
            raise ValueError(f"{self.kind} level must be finite, >= 0 for noise and impulse, > -1 for mismatch; got {self.level!r}")

    @property
    def label(self) -> str:
        """The row's name: ``nominal``, ``noise 0.1``, ``mismatch +20%``, ``impulse 0.2``."""
        if self.kind == "nominal":
            return "nominal"
        if self.kind == "mismatch":
            return f"mismatch {self.level * 100:+g}%"
        return f"{self.kind} {self.level:g}"

    @property
    def folder(self) -> str:
        """The row's folder name (no spaces or signs)."""
        return self.label.replace(" ", "_").replace("+", "p").replace("-", "m").replace("%", "pc")


def rows(system: dynamics.ControlSystem, noise: tuple[float, ...] = NOISE, mismatch: tuple[float, ...] = MISMATCH,
         impulse: tuple[float, ...] = IMPULSE) -> list[Perturbation]:
    """The rows of a run: nominal, then each noise, mismatch (where the system has
    `MISMATCH_PARAMETERS`) and impulse level."""
    out = [Perturbation("nominal")]
    out += [Perturbation("noise", float(s)) for s in noise]
    if system.name in MISMATCH_PARAMETERS:
        out += [Perturbation("mismatch", float(d)) for d in mismatch]
    out += [Perturbation("impulse", float(a)) for a in impulse]
    return out


def scales(data: dynamics.Trajectories) -> tuple[np.ndarray, np.ndarray]:
    """``(s, σ)``, each (N,): the RMS per-interval state change and the state standard
    deviation of the training data (module docstring); components that never move get 1."""
    d = np.diff(data.y, axis=1).reshape(-1, data.y.shape[-1])
    s = np.sqrt(np.mean(d**2, axis=0))
    sd = data.y.reshape(-1, data.y.shape[-1]).std(axis=0)
    return np.where(s > 0, s, 1.0), np.where(sd > 0, sd, 1.0)


def plant_system(system: dynamics.ControlSystem, delta: float) -> dynamics.ControlSystem:
    """``system`` with its `MISMATCH_PARAMETERS` scaled by ``1 + delta`` (ValueError where it has none)."""
    names = MISMATCH_PARAMETERS.get(system.name)
    if names is None:
        raise ValueError(f"system {system.name!r} has no mismatch parameters; expected one of {', '.join(MISMATCH_PARAMETERS)}")
    params = dict(system.params)
    for p in names:
        params[p] = params[p] * (1.0 + delta)
    return dynamics.make(system.name, **params)


def make_plant(system: dynamics.ControlSystem, perturbation: Perturbation, n_tasks: int, seed: int,
               scale: tuple[np.ndarray, np.ndarray]) -> dynamics.Plant:
    """The plant of one row for ``n_tasks`` tasks: its draws depend only on ``seed``, the row's
    kind and level (not on the method), so every method meets the same realisation."""
    s, sd = scale
    T, N = system.horizon, system.state_dim
    k = perturbation.kind
    if k == "nominal":
        return dynamics.Plant(system, label="nominal")
    if k == "noise":
        eps = np.random.default_rng([seed, NOISE_STREAM]).standard_normal((n_tasks, T, N))
        return dynamics.Plant(system, noise=perturbation.level * s * eps, label=perturbation.label)
    if k == "mismatch":
        return dynamics.Plant(plant_system(system, perturbation.level), label=perturbation.label)
    xi = np.random.default_rng([seed, IMPULSE_STREAM]).standard_normal((n_tasks, N))
    return dynamics.Plant(system, impulse=perturbation.level * sd * xi, impulse_step=max(1, T // 2), label=perturbation.label)


def score(plant: dynamics.Plant, y0: np.ndarray, yf: np.ndarray, u: np.ndarray) -> dict[str, Any]:
    """Re-simulate ``u`` (B, T, M) from ``y0`` in ``plant`` and score it against ``yf``:
    ``status`` ("ok", or a sentence), ``y``, ``target_loss`` and ``energy`` per task."""
    B = y0.shape[0]
    if u.shape != (B, plant.horizon, plant.control_dim) or not np.isfinite(u).all():
        bad = int((~np.isfinite(u).all(axis=(1, 2))).sum()) if u.shape[:1] == (B,) and u.ndim == 3 else B
        return {"status": f"failed: controls of shape {u.shape} with {bad} of {B} tasks non-finite"}
    with np.errstate(all="ignore"):
        y = plant.simulate(y0, u)
        tl, en = target_loss(y[:, -1], yf), energy(u, plant.dt, plant.dx)
    bad = ~(np.isfinite(y).all(axis=(1, 2)) & np.isfinite(tl))
    if bad.any():
        return {"status": f"diverged: the plant's states became non-finite for {int(bad.sum())} of {B} tasks", "y": y, "u": u}
    return {"status": "ok", "y": y, "u": u, "target_loss": tl, "energy": en}


class Controllers:
    """The trained parts of a run and how each method plans in a plant.

    `fit` trains every base model the listed methods need, once: ``sedc`` (shared by
    ``sedc``, ``sedc-cl`` and the ``sedc-mpc`` forms), ``decision-diffuser-cl``, ``rdm``,
    ``pid``, ``learned-mpc`` (shared with ``sedc-mpc-learned``); ``nmpc`` needs none.
    `plan(name, y0, yf, plant)` returns the method's `dynamics.Plan` in ``plant``."""

    BASES = {"sedc": "sedc", "sedc-cl": "sedc", "sedc-mpc": "sedc", "sedc-mpc-full": "sedc", "sedc-mpc-learned": "sedc",
             "rdm": "rdm", "decision-diffuser-cl": "decision-diffuser-cl", "pid": "pid", "nmpc": "nmpc", "learned-mpc": "learned-mpc"}

    def __init__(self, system: dynamics.ControlSystem, methods: list[str], preset: str, seed: int,
                 budget: dict[str, Any] | None = None) -> None:
        unknown = [m for m in methods if m not in self.BASES]
        if unknown:
            raise ValueError(f"robustness runs the methods {', '.join(METHODS)}; got {', '.join(unknown)}")
        self.system, self.methods, self.preset, self.seed, self.budget = system, list(methods), preset, seed, budget
        bases = {self.BASES[m] for m in methods} | ({"learned-mpc"} if "sedc-mpc-learned" in methods else set())
        self.bases = [b for b in ("sedc", "decision-diffuser-cl", "rdm", "pid", "nmpc", "learned-mpc") if b in bases]
        self.parts = {b: registry.build(b, system, preset, seed, budget) for b in self.bases}
        self.train_seconds: dict[str, float] = {}
        self._open_loop: tuple[Any, float] | None = None

    def fit(self, data: dynamics.Trajectories, progress: Callable[[str], None] | None = None) -> None:
        """Train every base model on ``data`` (timed)."""
        for b in self.bases:
            if progress:
                progress(f"[robustness {self.system.name}] training {b} ...")
            start = time.perf_counter()
            self.parts[b].fit(data)
            self.train_seconds[b] = time.perf_counter() - start
        if "sedc-mpc" in self.methods or "sedc-mpc-full" in self.methods or "sedc-mpc-learned" in self.methods:
            s, m = self.system, self.parts["sedc"]
            self.hybrids = {
                "sedc-mpc": lambda: SEDCMPC(s, "true", "auto", self.preset, self.seed, planner=m),
                "sedc-mpc-full": lambda: SEDCMPC(s, "true", None, self.preset, self.seed, planner=m),
                "sedc-mpc-learned": lambda: SEDCMPC(s, "learned", "auto", self.preset, self.seed, planner=m,
                                                    mpc=_windowed(self.parts["learned-mpc"], default_window(s))),
            }

    def open_loop(self, y0: np.ndarray, yf: np.ndarray) -> tuple[Any, float]:
        """SEDC's open-loop plan of the tasks and its seconds (computed once)."""
        if self._open_loop is None:
            start = time.perf_counter()
            p = self.parts["sedc"].plan(y0, yf, execution="open-loop")
            self._open_loop = (p, time.perf_counter() - start)
        return self._open_loop

    def plan(self, name: str, y0: np.ndarray, yf: np.ndarray, plant: dynamics.Plant) -> tuple[dynamics.Plan, float]:
        """The plan of method ``name`` executed in ``plant``, and its seconds (an open-loop
        plan's seconds are counted in every row it serves)."""
        part = self.parts[self.BASES[name]]
        if name == "sedc":
            return self.open_loop(y0, yf)
        if name.startswith("sedc-mpc"):
            p, sec = self.open_loop(y0, yf)
            start = time.perf_counter()
            q = self.hybrids[name]().plan(y0, yf, plant=plant, diffusion_plan=p)
            q.info["sedc_seconds"] = sec
            return q, sec + time.perf_counter() - start
        start = time.perf_counter()
        if name == "sedc-cl":
            q = part.plan(y0, yf, execution="closed-loop", plant=plant)
        else:
            q = part.plan(y0, yf, plant=plant)
        return q, time.perf_counter() - start


def _windowed(fitted: Any, window: int) -> Any:
    """A copy of a fitted `classical.LearnedMPC` that solves over ``window`` intervals (same model)."""
    out = copy.copy(fitted)
    out.window = int(window)
    return out


def _iterations(plan: dynamics.Plan) -> float | None:
    it = plan.info.get("iterations") if isinstance(plan.info, dict) else None
    return None if it is None else float(np.mean(it))


def robustness(system: dynamics.ControlSystem, out: str | Path, command: str, preset: str = "cpu", seed: int = 0,
               n_tasks: int = 50, train_size: int | None = None, methods: list[str] | tuple[str, ...] = METHODS,
               noise: tuple[float, ...] = NOISE, mismatch: tuple[float, ...] = MISMATCH, impulse: tuple[float, ...] = IMPULSE,
               budget: dict[str, Any] | None = None, progress: Callable[[str], None] | None = print) -> dict[str, Any]:
    """Run the robustness experiment (module docstring) and write its outputs to ``out``.

    Returns the table written to ``results.json``: ``rows`` (label → ``kind``, ``level``,
    ``methods`` (name → ``target_loss``, ``target_loss_se``, ``energy``, ``energy_se``,
    ``seconds_per_task``, ``iterations_per_task`` or None, ``status``, ``task_status``: the
    closed loop's per-task statuses that were not ok, counted)), ``train_seconds`` per base
    model, ``scales``."""
    from .experiments import default_train_size

    if isinstance(n_tasks, bool) or not isinstance(n_tasks, (int, np.integer)) or n_tasks < 2:
        raise ValueError(f"n_tasks must be an int >= 2 (standard errors need two); got {n_tasks!r}")
    out = check_out(out)
    methods = list(methods)
    for m in methods:
        method = registry.lookup(m)
        if method is not None and not method.applies(system):
            raise ValueError(f"method {m!r} does not apply to system {system.name!r}")
    train_size = default_train_size(system, preset) if train_size is None else int(train_size)
    perts = rows(system, noise, mismatch, impulse)
    ctrls = Controllers(system, methods, preset, seed, registry.check_budget(budget, preset))
    data = system.dataset(train_size, seed=seed)
    y0, yf = system.tasks(n_tasks, seed=seed)
    scale = scales(data)
    ctrls.fit(data, progress)
    table: dict[str, Any] = {
        "experiment": "robustness", "command": command, "system": system.name, "params": system.params, "preset": preset,
        "seed": seed, "n_tasks": n_tasks, "train_size": train_size, **({"budget": dict(budget)} if budget else {}),
        "methods": methods, "train_seconds": ctrls.train_seconds,
        "scales": {"step_rms": scale[0].tolist(), "state_sd": scale[1].tolist()},
        "impulse_step": max(1, system.horizon // 2), "mismatch_parameters": list(MISMATCH_PARAMETERS.get(system.name, ())),
        "rows": {},
    }
    for pert in perts:
        plant = make_plant(system, pert, n_tasks, seed, scale)
        _save_plant(out / "plants" / f"{pert.folder}.npz", plant)
        row: dict[str, Any] = {"kind": pert.kind, "level": pert.level, "folder": pert.folder, "methods": {}}
        for name in methods:
            try:
                plan, seconds = ctrls.plan(name, y0, yf, plant)
                res = score(plant, y0, yf, np.asarray(plan.u, dtype=np.float64))
            except Exception as exc:  # a method's failure is a result, not a crash
                from .executors import describe_exception

                plan, seconds, res = None, 0.0, {"status": f"failed: {describe_exception(exc)}"}
            entry = _entry(res, plan, seconds, n_tasks)
            row["methods"][name] = entry
            if "u" in res:
                _save_controls(out / "controls" / pert.folder / f"{name}.npz", y0, yf, res)
            if progress:
                tl = f"target loss {entry['target_loss']:.3g}, energy {entry['energy']:.3g}, " if entry["status"] == "ok" else ""
                progress(f"[robustness {system.name}] {pert.label} {name}: {tl}{entry['seconds_per_task']:.3g} s/task, {entry['status'][:80]}")
        table["rows"][pert.label] = row
        write_json(out / "results.json", table)
    write_text(out / "results.md", markdown(table))
    figure(table, out / "robustness.png")
    return table


def _entry(res: dict[str, Any], plan: Any, seconds: float, n: int) -> dict[str, Any]:
    task_status: dict[str, int] = {}
    if plan is not None:
        for s in plan.info.get("status", []) or []:
            if isinstance(s, str) and s not in ("ok", "Solve_Succeeded", "optimal"):
                key = s.split(" at step")[0].split(" at interval")[0]
                task_status[key] = task_status.get(key, 0) + 1
    its = plan.info.get("iterations") if plan is not None and isinstance(plan.info, dict) else None
    e: dict[str, Any] = {"status": res["status"], "seconds_per_task": seconds / n,
                         "iterations_per_task": None if plan is None else _iterations(plan), "task_status": task_status,
                         "iterations": None if its is None else [int(i) for i in its],
                         "sedc_seconds_per_task": None if plan is None or "sedc_seconds" not in plan.info else plan.info["sedc_seconds"] / n}
    if res["status"] == "ok":
        tl, en = res["target_loss"], res["energy"]
        e.update(target_loss=float(tl.mean()), target_loss_se=_se(tl), energy=float(en.mean()), energy_se=_se(en))
    else:
        e.update(target_loss=None, target_loss_se=None, energy=None, energy_se=None)
    return e


def _save_controls(path: Path, y0: np.ndarray, yf: np.ndarray, res: dict[str, Any]) -> None:
    from dynamics.data import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"y0": y0, "yf": yf, "u": res["u"], "y": res["y"]}
    if res["status"] == "ok":
        arrays.update(target_loss=res["target_loss"], energy=res["energy"])
    atomic_write(path, lambda f: np.savez(f, **arrays))


def _save_plant(path: Path, plant: dynamics.Plant) -> None:
    from dynamics.data import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    T, N = plant.horizon, plant.state_dim
    arrays = {"noise": plant.noise if plant.noise is not None else np.zeros((0, T, N)),
              "impulse": plant.impulse if plant.impulse is not None else np.zeros((0, N)),
              "impulse_step": np.array(plant.impulse_step or 0), "params": np.array(json.dumps(plant.system.params))}
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load_plant(path: str | Path, system_name: str) -> dynamics.Plant:
    """The plant a run saved in ``plants/<row>.npz`` (for re-simulating its controls)."""
    with np.load(path, allow_pickle=False) as z:
        params = json.loads(str(z["params"]))
        noise, impulse, step = z["noise"], z["impulse"], int(z["impulse_step"])
    return dynamics.Plant(dynamics.make(system_name, **params), noise=noise if len(noise) else None,
                          impulse=impulse if len(impulse) else None, impulse_step=step or None, label=Path(path).stem)


def markdown(table: dict[str, Any]) -> str:
    """The run's tables: target loss ± SE / energy per row and method; then MPC's solver
    iterations and time per task, cold against warm-started by SEDC."""
    methods = table["methods"]
    lines = [
        f"### Robustness: {table['system']}",
        "",
        f"Command: `{table['command']}` — preset {table['preset']}, seed {table['seed']}, {table['n_tasks']} tasks, "
        f"{table['train_size']} training trajectories (nominal plant). Cells: mean target loss ± SE / mean energy, "
        "re-simulated in the row's plant with the row's noise and impulse (the same draws for every method).",
        "",
        "| row | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for label, row in table["rows"].items():
        lines.append(f"| {label} | " + " | ".join(score_cell(row["methods"].get(m)) for m in methods) + " |")
    mpc = [m for m in ("nmpc", "sedc-mpc", "sedc-mpc-full", "learned-mpc", "sedc-mpc-learned") if m in methods]
    if mpc:
        lines += ["", "Solver iterations per task (IPOPT for the true-model MPCs, L-BFGS shared by the batch for the learned "
                  "ones) / seconds per task (the sedc-mpc forms include SEDC's open-loop plan, made once per task and counted in "
                  "every row):", "",
                  "| row | " + " | ".join(mpc) + " |", "|---|" + "---|" * len(mpc)]
        for label, row in table["rows"].items():
            cells = []
            for m in mpc:
                e = row["methods"].get(m)
                it = e.get("iterations_per_task") if e else None
                cells.append("" if e is None else f"{'' if it is None else f'{it:.1f}'} / {e['seconds_per_task']:.3g}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "Training seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in table["train_seconds"].items()) + "."]
    return "\n".join(lines) + "\n"


def figure(table: dict[str, Any], path: Path) -> Path:
    """Target loss against perturbation size per method: one panel per kind (noise σ,
    mismatch δ, impulse a), the nominal row at 0 in each."""
    from .plots import method_styles, plt, save_figure

    rows_ = table["rows"]
    nominal = rows_.get("nominal", {}).get("methods", {})
    kinds = [k for k in ("noise", "mismatch", "impulse") if any(r["kind"] == k for r in rows_.values())]
    fig, axes = plt.subplots(1, max(1, len(kinds)), figsize=(4.6 * max(1, len(kinds)), 3.8), squeeze=False)
    styles = method_styles(table["methods"])
    xlabel = {"noise": "process noise σ (× RMS step change)", "mismatch": "parameter mismatch δ", "impulse": "impulse a (× state SD)"}
    for ax, kind in zip(axes[0], kinds):
        pts = [(0.0, nominal)] + [(r["level"], r["methods"]) for r in rows_.values() if r["kind"] == kind]
        pts.sort(key=lambda p: p[0])
        for m in table["methods"]:
            xs = [x for x, ms in pts if ms.get(m, {}).get("status") == "ok"]
            ys = [ms[m]["target_loss"] for x, ms in pts if ms.get(m, {}).get("status") == "ok"]
            if xs:
                ax.plot(xs, ys, marker="o", label=m, **styles.get(m, {}))
        ax.set_yscale("log")
        ax.set_xlabel(xlabel[kind])
        ax.set_ylabel("target loss")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{table['system']}: target loss in perturbed plants ({table['n_tasks']} tasks)")
    fig.tight_layout()
    return save_figure(fig, path)


#: (warm-started, cold) pairs that `findings` compares.
PAIRS: tuple[tuple[str, str], ...] = (("sedc-mpc-full", "nmpc"), ("sedc-mpc", "nmpc"), ("sedc-mpc-learned", "learned-mpc"))


def _paired(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p value of ``a - b`` over tasks (1.0 when they never differ)."""
    from scipy.stats import wilcoxon

    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if not np.any(d != 0):
        return 1.0
    return float(wilcoxon(a, b).pvalue)


def _tl(folder: Path, row: dict[str, Any], method: str) -> np.ndarray | None:
    path = folder / "controls" / row["folder"] / f"{method}.npz"
    if not path.exists():
        return None
    with np.load(path) as z:
        return z["target_loss"] if "target_loss" in z.files else None


def findings(table: dict[str, Any], folder: Path, alpha: float = 0.05) -> str:
    """Where SEDC's warm start helps MPC and where not, per row, from the run's own data: a
    table of per-task solver iterations (true-model MPC; the learned MPC's batch shares its
    solves, so only its means are given, untested), seconds per task and per-task target loss,
    warm-started against cold, each difference named (its side that of the signed ranks,
    `comparisons.readings.rank_direction`) only when a paired two-sided Wilcoxon
    test over the tasks passes at level ``alpha`` ("=" otherwise)."""
    pairs = [(w, c) for w, c in PAIRS if w in table["methods"] and c in table["methods"]]
    if not pairs:
        return ""

    def verdict(a: np.ndarray, b: np.ndarray, low: str, high: str) -> str:
        p = _paired(a, b)
        word = (low if rank_direction(a, b) < 0 else high) if p < alpha else "="
        return f"{word} (p = {p:.2g})"

    lines = [f"Warm start against cold start, per row (paired Wilcoxon over the tasks, α = {alpha}; \"=\": no difference "
             "the test can tell):", "",
             "| row | warm-started | cold | iterations per task | seconds per task | target loss |", "|---|---|---|---|---|---|"]
    for label, row in table["rows"].items():
        for warm, cold in pairs:
            w, c = row["methods"].get(warm), row["methods"].get(cold)
            if not w or not c or w["status"] != "ok" or c["status"] != "ok":
                lines.append(f"| {label} | {warm} | {cold} | not compared: {(w or {}).get('status', 'absent')[:40]}, "
                             f"{(c or {}).get('status', 'absent')[:40]} | | |")
                continue
            it = "—"
            if w.get("iterations_per_task") is not None and c.get("iterations_per_task") is not None:
                it = f"{w['iterations_per_task']:.1f} vs {c['iterations_per_task']:.1f}"
                if w.get("iterations") and c.get("iterations") and warm != "sedc-mpc-learned":
                    it += " " + verdict(np.array(w["iterations"], dtype=float), np.array(c["iterations"], dtype=float), "fewer", "more")
                else:
                    it += " (shared by the batch)"
            a, b = _tl(folder, row, warm), _tl(folder, row, cold)
            tl = "—" if a is None or b is None else f"{a.mean():.3g} vs {b.mean():.3g} " + verdict(a, b, "lower", "higher")
            sec = f"{w['seconds_per_task']:.3g} vs {c['seconds_per_task']:.3g}"
            if w.get("sedc_seconds_per_task") is not None:
                sec += f" (MPC alone {w['seconds_per_task'] - w['sedc_seconds_per_task']:.3g})"
            lines.append(f"| {label} | {warm} | {cold} | {it} | {sec} | {tl} |")
    return "\n".join(lines) + "\n"
