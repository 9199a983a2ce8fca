"""The evaluation harness: every method trains on the same data and is scored on the same
tasks by re-simulating its applied controls ``plan.u`` in the true system.

Scores are DESIGN section 2's: per task the target loss ``mean_i (y_T[i] - yf[i])**2`` of the
re-simulated final state and the energy ``J = sum_t dt ||u_t||**2`` (domain L2 norm for PDE
fields), both from `dynamics.metrics`. A method reports the mean over tasks and its standard
error ``std(ddof=1) / sqrt(B)``; over several seeds the mean of the per-seed means and the
standard error across seeds.

A method that raises, returns controls of the wrong shape or non-finite values, or whose
re-simulation diverges, is recorded with a ``status`` sentence and no numbers; the other
methods still run.

``compare(..., jobs=N)`` trains and plans the methods in N worker processes (spawned, each with
``threads`` torch threads), ``compare(..., executor=RayExecutor(...))`` on a Ray cluster
(`comparisons.executors`). The unit of work is a task per (seed, group of methods that share
one training: ``sedc`` with ``sedc-cl`` and ``sedc-no-gsf``), so sharing still holds; every
method gets exactly the data, tasks and seed it would get in one process, and its controls are
the same (same seeds, one torch thread each). Methods added at run time with
`methods.register` travel to the workers when their factory pickles by reference, else they run
in the calling process after the tasks (`run_compares`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

import dynamics
from dynamics.data import atomic_write
from dynamics.metrics import evaluate

from . import methods as registry
from .executors import Executor, Task, chosen, describe_exception, picklable, worker_pool  # noqa: F401 (worker_pool: re-export)
from .trainings import TrainingStore, origin_of
from .trainings import active as active_trainings


@dataclass
class MethodResult:
    """One method on one seed: per-task scores (or a failure status) and timings.

    ``target_loss`` and ``energy`` are (B,) arrays (None when the method failed), ``u`` the
    applied controls (B, T, M), ``y`` their re-simulation (B, T+1, N; on an observed system
    the observations, (B, T+1, observation_dim)); ``train_seconds`` the seconds of ``fit``
    (for a shared training, those of the run that trained it); ``plan_seconds`` is the wall
    time of one ``plan`` call over all B tasks.
    """

    name: str
    status: str
    target_loss: np.ndarray | None = None
    energy: np.ndarray | None = None
    u: np.ndarray | None = None
    y: np.ndarray | None = None
    train_seconds: float = 0.0
    plan_seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the method ran (``status == "ok"``); a failed method carries no scores."""
        return self.status == "ok"


def _se(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    return float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0


def _failure(exc: BaseException) -> str:
    return f"failed: {describe_exception(exc)}"


class SimulatorAccess:
    """Counts a system's simulator use while active: ``with SimulatorAccess(system) as acc:``.

    ``simulate`` calls add their trajectories (the batch size) to ``counts["simulate"]``,
    ``step`` calls their transitions to ``counts["step"]``, and every ``casadi_step()`` build
    adds one to ``counts["casadi_step"]``. The wrappers are instance attributes, removed on
    exit; nothing else about the system changes. The harness measures every method's fit and
    plan this way (a learned method may simulate only GSF's rollouts of its own generated
    controls in fit, and a closed-loop plan steps its plant)."""

    METHODS = ("simulate", "step", "casadi_step")

    def __init__(self, system: dynamics.ControlSystem) -> None:
        self.system = system
        self.counts = {m: 0 for m in self.METHODS}

    def __enter__(self) -> "SimulatorAccess":
        for name in self.METHODS:
            original = getattr(type(self.system), name)

            def counted(*args: Any, _name: str = name, _f: Any = original, **kw: Any) -> Any:
                if _name == "casadi_step":
                    self.counts[_name] += 1
                elif args:
                    self.counts[_name] += int(np.shape(args[0])[0]) if np.ndim(args[0]) >= 1 else 1
                return _f(self.system, *args, **kw)

            setattr(self.system, name, counted)
        return self

    def __exit__(self, *exc: Any) -> None:
        for name in self.METHODS:
            self.system.__dict__.pop(name, None)


def _gsf_rounds(ctrl: Any) -> int:
    return int(getattr(getattr(ctrl, "config", None), "gsf_rounds", 0) or 0)


def run_method(
    name: str,
    system: dynamics.ControlSystem,
    data: dynamics.Trajectories,
    y0: np.ndarray,
    yf: np.ndarray,
    preset: str = "cpu",
    seed: int = 0,
    controller: Any = None,
    trained: dict[str, tuple[Any, float, str, int]] | None = None,
    budget: dict[str, Any] | None = None,
) -> MethodResult:
    """Build (unless ``controller`` is given), fit and plan one method; score it by
    re-simulation. Never raises for the method's own failures: they become the status.

    ``trained`` shares training between methods on the same data, keyed by the controllers'
    ``training_key()`` (full training) and ``initial_training_key()`` (round 0, before GSF):

    * a method whose training key is there (``sedc-cl`` after ``sedc``: they differ only in
      how they plan) adopts those weights (``adopt``); its ``train_seconds`` are that training's;
      a composite (``sedc-mpc-learned``: SEDC and a learned MPC) adopts its shared part and fits
      the rest (``fit_rest``), whose seconds are added; what a composite leaves for others is
      its ``shared_model()`` (the SEDC model), so ``sedc`` after ``sedc-mpc`` adopts it too;
    * a method whose initial key is there (``sedc-no-gsf`` after ``sedc``; the additions
      experiment's rows that differ only in how they sample) starts from that round-0 copy
      (``fit(data, start_from=…)``) and runs only its own GSF rounds: the same weights it would
      train from scratch (GSF draws from generators of its own); its ``train_seconds`` are the
      donor's up to round 0 plus its own GSF time;
    * otherwise it trains, and a model with an initial key leaves its round-0 copy
      (``initial_copy``) under that key.

    ``info["shared_training"]`` names the method whose training was taken. The simulator use
    of ``fit`` and ``plan`` is measured (`SimulatorAccess`) and kept in
    ``info["simulator_access"]``; ``info["simulated_trajectories"]`` is what the method's
    weights cost in simulated trajectories (a shared training's count included). ``budget``
    goes to `methods.build` (diffusion methods' config fields)."""
    B, T, M = y0.shape[0], system.horizon, system.control_dim
    shared, access = None, {}
    try:
        ctrl = controller if controller is not None else registry.build(name, system, preset, seed, budget)
        key = ctrl.training_key() if trained is not None and hasattr(ctrl, "training_key") else None
        init_key = ctrl.initial_training_key() if key is not None and hasattr(ctrl, "initial_training_key") else None
        if key is not None and key in trained:
            donor, train_seconds, shared, sims = trained[key]
            ctrl.adopt(donor)
            if hasattr(ctrl, "fit_rest"):  # a composite fits the parts the shared training does not hold
                start = time.perf_counter()
                with SimulatorAccess(system) as acc:
                    ctrl.fit_rest(data)
                access["fit"] = dict(acc.counts)
                train_seconds += time.perf_counter() - start
        else:
            start = time.perf_counter()
            sims, offset = 0, 0.0
            with SimulatorAccess(system) as acc:
                if init_key is not None and init_key in trained:
                    donor, offset, shared, sims = trained[init_key]
                    ctrl.fit(data, start_from=donor)
                elif init_key is not None:
                    def keep_round0(r: int, model: Any) -> None:
                        if r == 0 and init_key not in trained:
                            label = f"{name} before its GSF rounds" if _gsf_rounds(model) else name
                            trained[init_key] = (model.initial_copy(), time.perf_counter() - start, label, acc.counts["simulate"])

                    ctrl.fit(data, on_round=keep_round0)
                else:
                    ctrl.fit(data)
            access["fit"] = dict(acc.counts)
            sims += acc.counts["simulate"]
            train_seconds = offset + time.perf_counter() - start
            if key is not None:  # a composite shares its trained part (`shared_model`)
                trained[key] = (ctrl.shared_model() if hasattr(ctrl, "shared_model") else ctrl, train_seconds, name, sims)
        start = time.perf_counter()
        with SimulatorAccess(system) as acc:
            plan = ctrl.plan(y0, yf)
        access["plan"] = dict(acc.counts)
        plan_seconds = time.perf_counter() - start
    except Exception as exc:  # a method's failure is a result, not a crash
        return MethodResult(name, _failure(exc))
    u = np.asarray(plan.u, dtype=np.float64)
    info = dict(getattr(plan, "info", {}) or {})
    info["simulator_access"] = access
    info["simulated_trajectories"] = int(sims)
    history = info.get("history")
    if isinstance(history, dict) and history.get("gsf"):
        info["gsf"] = history["gsf"]  # per GSF round: energy, target loss, fine-tuning steps, validation losses
    if shared is not None:
        info["shared_training"] = shared
    if u.shape != (B, T, M):
        return MethodResult(name, f"failed: plan.u has shape {u.shape}, expected {(B, T, M)}", train_seconds=train_seconds, plan_seconds=plan_seconds, info=info)
    bad = ~np.isfinite(u).all(axis=(1, 2))
    if bad.any():
        return MethodResult(name, f"failed: non-finite controls for {int(bad.sum())} of {B} tasks", u=u, train_seconds=train_seconds, plan_seconds=plan_seconds, info=info)
    with np.errstate(all="ignore"):
        scores = evaluate(system, y0, yf, u)
    diverged = ~(np.isfinite(scores["y"]).all(axis=(1, 2)) & np.isfinite(scores["target_loss"]) & np.isfinite(scores["energy"]))
    if diverged.any():
        return MethodResult(name, f"diverged: re-simulated states, target loss or energy non-finite for {int(diverged.sum())} of {B} tasks", u=u, y=scores["y"], train_seconds=train_seconds, plan_seconds=plan_seconds, info=info)
    return MethodResult(name, "ok", scores["target_loss"], scores["energy"], u, scores["y"], train_seconds, plan_seconds, info)


def summarize(results: list[MethodResult]) -> dict[str, Any]:
    """The results.json entry of one method over one or several seeds.

    One seed: mean over tasks and its standard error. Several: mean of the per-seed means and
    the standard error across seeds. Any failed seed makes the entry's status that failure.
    """
    failed = [r for r in results if not r.ok]
    timing = {
        "train_seconds": float(np.mean([r.train_seconds for r in results])),
        "plan_seconds": float(np.mean([r.plan_seconds for r in results])),
    }
    shared = sorted({r.info["shared_training"] for r in results if r.info.get("shared_training")})
    if shared:
        timing["shared_training"] = ", ".join(shared)  # train_seconds are that method's training
    sims = [r.info["simulated_trajectories"] for r in results if "simulated_trajectories" in r.info]
    if sims:  # trajectories simulated for the weights (GSF's rollouts), the mean over seeds
        timing["simulated_trajectories"] = float(np.mean(sims)) if len(set(sims)) > 1 else sims[0]
        timing["simulator_access"] = results[0].info["simulator_access"]
    params = [r.info["parameters"]["total"] for r in results if isinstance(r.info.get("parameters"), dict)]
    if params:
        timing["parameters"] = params[0]
    if results[0].info.get("gsf"):  # the first seed's GSF rounds
        timing["gsf"] = results[0].info["gsf"]
    if failed:
        return {"target_loss": None, "target_loss_se": None, "energy": None, "energy_se": None, **timing, "status": failed[0].status}
    if len(results) == 1:
        r = results[0]
        return {
            "target_loss": float(r.target_loss.mean()), "target_loss_se": _se(r.target_loss),
            "energy": float(r.energy.mean()), "energy_se": _se(r.energy), **timing, "status": "ok",
        }
    tl = np.array([r.target_loss.mean() for r in results])
    en = np.array([r.energy.mean() for r in results])
    return {
        "target_loss": float(tl.mean()), "target_loss_se": _se(tl), "energy": float(en.mean()),
        "energy_se": _se(en), **timing, "status": "ok",
        "per_seed": [{"target_loss": float(a), "energy": float(b)} for a, b in zip(tl, en)],
    }


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    text = json.dumps(obj, indent=2, default=_jsonable)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_text(path: Path, text: str) -> None:
    """Write text atomically."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def _jsonable(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


#: File of the full task starts beside the methods' controls files of an observed system.
SHARED_STARTS = "y0.npy"


def save_controls(path: Path, result: MethodResult, y0: np.ndarray, yf: np.ndarray) -> None:
    """``controls/<method>.npz``: y0, yf, u, the re-simulated y, and per-task scores.

    Where the tasks' starts are full states wider than the targets (an observed system such
    as the jellyfish, whose y0 is a 49 153-component flow and whose y an observation
    trajectory), the starts are written once per folder as ``controls/y0.npy`` (float64; the
    same bytes for every method) instead of into each file, and the file keeps ``y_final``,
    the re-simulated final observations (B, observation_dim), instead of ``y`` (the T+1
    observations, T+1 times the size). `load_controls` reads both layouts."""
    arrays = {"yf": yf}
    observed = y0.shape[-1] != yf.shape[-1]
    if observed:
        starts = path.parent / SHARED_STARTS
        if not starts.exists() or not np.array_equal(np.load(starts), y0):
            atomic_write(starts, lambda tmp: np.save(tmp, np.asarray(y0, dtype=np.float64)))
    else:
        arrays["y0"] = y0
    for key in ("u", "y", "target_loss", "energy"):
        value = getattr(result, key)
        if value is not None:
            if key == "y" and observed:
                arrays["y_final"] = np.asarray(value)[:, -1]
            else:
                arrays[key] = value
    atomic_write(path, lambda tmp: np.savez(tmp, **arrays))


def load_controls(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a ``controls/<method>.npz`` (`save_controls`), with ``y0`` taken from the
    folder's shared ``y0.npy`` where the file has none (an observed system)."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    if "y0" not in arrays and (path.parent / SHARED_STARTS).exists():
        arrays["y0"] = np.load(path.parent / SHARED_STARTS)
    return arrays


def fmt(mean: float | None, se: float | None) -> str:
    """``1.23e-04 ± 4.5e-06`` (or ``—`` when missing)."""
    if mean is None:
        return "—"
    return f"{mean:.3g} ± {se:.2g}" if se else f"{mean:.3g}"


def markdown_table(summary: dict[str, dict[str, Any]], title: str = "") -> str:
    """The results table: method, target loss, energy (mean ± SE), trainable parameters,
    trajectories simulated for the weights, times, status."""
    lines = [f"### {title}", ""] if title else []
    lines += ["| method | target loss | energy | parameters | simulated | train s | plan s | status |",
              "|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        params = f"{s['parameters']:,}" if s.get("parameters") is not None else "—"
        sims = f"{s['simulated_trajectories']:g}" if s.get("simulated_trajectories") is not None else "—"
        lines.append(
            f"| {name} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | {params} | {sims} "
            f"| {s['train_seconds']:.1f}{'*' if s.get('shared_training') else ''} | {s['plan_seconds']:.2f} | {s['status']} |"
        )
    shared = {n: s["shared_training"] for n, s in summary.items() if s.get("shared_training")}
    if shared:
        lines += ["", "\\* trained once and shared: " + "; ".join(f"{n} uses the weights of {d}" for n, d in shared.items())
                  + " (they differ only in how they plan, or in how they sample after the same initial training: "
                  "the second then runs only its own GSF rounds)."]
    if any(s.get("simulated_trajectories") is not None for s in summary.values()):
        lines += ["", "parameters: trainable parameters; simulated: trajectories simulated in the true system to make "
                  "the method's weights (GSF's rollouts of its own generated controls; a closed-loop plan's plant steps "
                  "are not counted here)."]
    return "\n".join(lines) + "\n"


@dataclass
class Comparison:
    """Everything one ``compare`` run produced: per-seed results and the JSON summary."""

    system: dynamics.ControlSystem
    y0: np.ndarray
    yf: np.ndarray
    results: dict[str, list[MethodResult]]
    summary: dict[str, Any]


#: What a compare run writes into its folder, besides ``controls/<method>.npz``.
RUN_FILES = ("results.json", "results.md", "run.json")
#: The figures of `plots.plot_comparison`.
FIGURES = ("loss_vs_energy.png", "trajectories.png", "heatmaps.png")
#: A method whose training and planning took at least this long (seconds) has the figures
#: redrawn as soon as it finishes; quicker ones wait for the end of the run (or its
#: interruption), so that plotting never costs more than running.
PLOT_AFTER_SECONDS = 10.0
PRESETS = ("smoke", "cpu", "paper")


def check_out(out: str | os.PathLike) -> Path:
    """Make sure ``out`` is a folder this process can write, before any work: it may exist
    (a folder) or not (it is created). Raises ValueError for a file, a path below a file, or a
    folder that refuses a test file (read-only, no permission)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output folder {out} is a file; expected a folder (existing or to be created)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"output folder {out} cannot be written ({exc.strerror or exc}); expected a writable folder") from None
    return out


def _numpy_tasks(system: dynamics.ControlSystem, y0: Any, yf: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 NumPy copies of the tasks (arrays, tensors or lists): starts (B, N),
    targets (B, observation_dim), the state itself on every system but the jellyfish."""
    arrays = []
    for name, x in (("y0", y0), ("yf", yf)):
        x = system.check_states(x, name) if name == "y0" else system.check_observations(x, name)
        arrays.append(np.array(x.detach().cpu() if hasattr(x, "detach") else x, dtype=np.float64))
    if arrays[0].shape[0] != arrays[1].shape[0]:
        raise ValueError(f"y0 and yf must hold the same number of tasks; got {arrays[0].shape} and {arrays[1].shape}")
    return arrays[0], arrays[1]


def _check_seeds(seeds: Iterable[int]) -> list[int]:
    seeds = list(seeds)
    if not seeds or any(isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 0 for x in seeds):
        raise ValueError(f"seeds must be a non-empty list of non-negative ints; got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must not repeat; got {seeds!r}")
    return [int(x) for x in seeds]


def _json_round(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=_jsonable))


#: The start of the status of a method whose task did not finish (its worker died on every
#: try, or the task could not start there): not the method's own result, so ``--resume`` runs
#: it again (`RunStore.result`).
TASK_LOST = "failed: task did not finish: "
#: The entries of a result's ``info`` that run.json keeps (what the summary reads).
KEPT_INFO = ("shared_training", "simulated_trajectories", "simulator_access", "parameters", "gsf", "evaluations", "gradient_max")


class RunStore:
    """The folder of one compare run, kept up to date as methods finish.

    ``run.json`` records the run's settings (system, parameters, seeds, training size,
    preset, budget, a SHA-256 of the tasks), its methods and every finished (seed, method)
    result: status, times and per-task scores. Each finished method of the first seed also
    leaves ``controls/<method>.npz`` (y0, yf, u, y, target_loss, energy; an observed system's
    starts in ``controls/y0.npy``, see `save_controls`), and every method finished for all seeds has its row in ``results.json`` and ``results.md``. Every write is
    atomic, so an interrupted run leaves whole files.

    A fresh run (``resume=False``) first removes what an earlier compare run left in the
    folder — its ``results.json``, ``results.md``, ``run.json``, figures and the
    ``controls/<method>.npz`` of the methods it lists — and nothing else; a folder whose
    ``results.json`` is not a compare run's (an experiment grid's) is refused. With
    ``resume=True`` an earlier run of the same settings is continued: the requested methods
    run, except the (seed, method) results already recorded, which are kept; methods that
    finished earlier but are not requested now stay in the tables after the requested ones;
    an earlier method neither finished nor requested is dropped. Other settings raise
    ValueError naming the first that differs. Without an earlier run, resuming starts a fresh
    one. A method's failure is a result and is kept, except a task that did not finish
    (status `TASK_LOST`: its worker died), which runs again.
    """

    def __init__(self, out: str | os.PathLike, settings: dict[str, Any], names: list[str], resume: bool) -> None:
        self.out = check_out(out)
        self.settings = _json_round(settings)
        old = self._read(self.out / "run.json")
        if resume and old is not None:
            for key, value in self.settings.items():
                if old["settings"].get(key) != value:
                    raise ValueError(
                        f"cannot resume the run in {self.out}: it ran with {key} = {old['settings'].get(key)!r}, this one "
                        f"asks for {value!r}; resume with the same settings, or start afresh without --resume"
                    )
            seeds = [str(x) for x in self.settings["seeds"]]
            finished = [n for n in old["methods"] if all(n in old["results"].get(x, {}) for x in seeds)]
            self.names = list(names) + [n for n in finished if n not in names]
            self.records: dict[str, dict[str, Any]] = {
                x: {n: rec for n, rec in old["results"].get(x, {}).items() if n in self.names} for x in seeds}
            for name in set(old["methods"]) - set(self.names):  # partly run and not asked for again
                (self.out / "controls" / f"{name}.npz").unlink(missing_ok=True)
        else:
            self._clean(old)
            self.names, self.records = list(names), {}
        self._save()

    @staticmethod
    def _read(path: Path) -> dict[str, Any] | None:
        if not path.exists():
            return None
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return old if isinstance(old, dict) and {"settings", "methods", "results"} <= set(old) else None

    def _clean(self, old: dict[str, Any] | None) -> None:
        results = self.out / "results.json"
        listed = set(old["methods"]) if old else set()
        if results.exists():
            try:
                summary = json.loads(results.read_text())
            except ValueError:
                summary = None
            if not (isinstance(summary, dict) and isinstance(summary.get("methods"), dict) and "rows" not in summary):
                raise ValueError(f"{self.out} holds a results.json that is not a compare run's (an experiment grid's?); "
                                 "choose another output folder")
            listed |= set(summary["methods"])
        for name in (*RUN_FILES, *FIGURES):
            (self.out / name).unlink(missing_ok=True)
        for name in listed:
            (self.out / "controls" / f"{name}.npz").unlink(missing_ok=True)
        if listed:
            (self.out / "controls" / SHARED_STARTS).unlink(missing_ok=True)

    def _save(self) -> None:
        write_json(self.out / "run.json", {"settings": self.settings, "methods": self.names, "results": self.records})

    def result(self, seed: int, name: str, first: bool) -> MethodResult | None:
        """The recorded result of ``name`` for ``seed`` (with ``u`` and ``y`` from its controls
        file for the first seed), or None when it is missing."""
        rec = self.records.get(str(seed), {}).get(name)
        if rec is None or rec["status"].startswith(TASK_LOST):
            return None
        arr = lambda key: None if rec.get(key) is None else np.asarray(rec[key], dtype=np.float64)  # noqa: E731
        r = MethodResult(name, rec["status"], arr("target_loss"), arr("energy"), None, None, rec["train_seconds"],
                         rec["plan_seconds"], dict(rec.get("info") or {}))
        if first:
            path = self.out / "controls" / f"{name}.npz"
            try:
                with np.load(path, allow_pickle=False) as f:
                    r.u = f["u"] if "u" in f else None
                    r.y = f["y"] if "y" in f else None
            except (OSError, ValueError):
                return None  # the controls are gone: run the method again
        return r

    def add(self, seed: int, r: MethodResult, first: bool, y0: np.ndarray, yf: np.ndarray) -> None:
        """Record a finished result: its controls file (first seed), then run.json."""
        if first:
            save_controls(self.out / "controls" / f"{r.name}.npz", r, y0, yf)
        self.records.setdefault(str(seed), {})[r.name] = {
            "status": r.status, "train_seconds": r.train_seconds, "plan_seconds": r.plan_seconds,
            "info": {k: r.info[k] for k in KEPT_INFO if k in r.info},
            "target_loss": None if r.target_loss is None else r.target_loss.tolist(),
            "energy": None if r.energy is None else r.energy.tolist(),
        }
        self._save()


def _summary(system: dynamics.ControlSystem, seeds: list[int], y0: np.ndarray, train_size: int, preset: str,
             budget: dict[str, Any] | None, results: dict[str, list[MethodResult]]) -> dict[str, Any]:
    """results.json (DESIGN section 3) for the methods in ``results``."""
    return {
        "system": system.name,
        "params": system.params,
        "seed": seeds[0] if len(seeds) == 1 else seeds,
        "n_tasks": int(y0.shape[0]),
        "train_size": int(train_size),
        "preset": preset,
        **({"budget": dict(budget)} if budget else {}),
        "methods": {n: summarize(rs) for n, rs in results.items()},
    }


class CompareRun:
    """The bookkeeping of one `compare` run, apart from where its methods run: the validated
    settings, its `RunStore` (``out``), the results as they arrive (in any order of seeds and
    methods) and the tables and figures they make. `compare` drives one run; `run_compares`
    drives several on one executor (the rows of an experiment grid). The arguments are
    `compare`'s; ``executor`` (when given) says how the budget is checked in this process
    (`Executor.local_budget`), and ``label`` names the run in progress lines."""

    def __init__(self, system: dynamics.ControlSystem, method_names: Iterable[str] | str, train_size: int, y0: np.ndarray,
                 yf: np.ndarray, seeds: Iterable[int] = (0,), preset: str = "cpu", out: str | os.PathLike | None = None,
                 progress: Callable[[str], None] | None = print,
                 data_transform: Callable[[dynamics.Trajectories, int], dynamics.Trajectories] | None = None,
                 plots: bool = True, budget: dict[str, Any] | None = None, resume: bool = False,
                 executor: Executor | None = None, label: str | None = None,
                 trainings: TrainingStore | None = None) -> None:
        if not isinstance(system, dynamics.ControlSystem):
            raise ValueError(f"compare needs a dynamics.ControlSystem; got {type(system).__name__}")
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
        if isinstance(train_size, bool) or not isinstance(train_size, (int, np.integer)) or train_size < 1:
            raise ValueError(f"train_size must be a positive int; got {train_size!r}")
        y0, yf = _numpy_tasks(system, y0, yf)
        seeds = _check_seeds(seeds)
        names = registry.resolve(method_names, system)
        here = executor.local_budget(budget) if executor is not None else budget
        self.here = registry.check_budget(here, preset)  # the budget as models are built in this process
        self.budget = self.here if here is budget else dict(budget)  # what the tasks get
        for name in names:  # a settings error (ValueError) stops the run before anything trains
            try:
                registry.build(name, system, preset, seeds[0], self.here)
            except ValueError as exc:
                raise ValueError(f"method {name}: {exc}") from None
            except Exception:  # noqa: BLE001 - any other failure is the method's own, recorded when it runs
                pass
        settings = {"system": system.name, "params": system.params, "seeds": seeds, "train_size": int(train_size),
                    "preset": preset, "budget": self.budget, "n_tasks": int(y0.shape[0]),
                    "tasks_sha256": hashlib.sha256(np.ascontiguousarray(y0).tobytes() + np.ascontiguousarray(yf).tobytes()).hexdigest()}
        self.store = RunStore(out, settings, names, resume) if out is not None else None
        self.names = self.store.names if self.store is not None else names
        self.system, self.y0, self.yf, self.seeds, self.train_size = system, y0, yf, seeds, int(train_size)
        self.preset, self.progress, self.data_transform, self.plots = preset, progress, data_transform, plots
        self.label = label or system.name
        self.trainings = trainings if trainings is not None else active_trainings()
        self.origin = origin_of(self.trainings, out, self.label) if self.trainings is not None else self.label
        self._results: dict[str, dict[int, MethodResult]] = {n: {} for n in self.names}

    def results(self) -> dict[str, list[MethodResult]]:
        """The methods finished for every seed: name -> results in the order of the seeds."""
        return {n: [rs[s] for s in self.seeds] for n, rs in self._results.items() if len(rs) == len(self.seeds)}

    def todo(self, k: int) -> list[str]:
        """The methods still to run for the ``k``-th seed; those an earlier run finished
        (``resume``) are taken from its folder."""
        seed, todo = self.seeds[k], []
        for name in self.names:
            kept = self.store.result(seed, name, k == 0) if self.store is not None else None
            if kept is None:
                todo.append(name)
            else:
                self._results[name][seed] = kept
                if self.progress:
                    self.progress(f"[{self.system.name} seed {seed}] {name}: kept from the earlier run in {self.store.out} "
                                  f"(resume), {kept.status}")
        return todo

    def data(self, seed: int) -> dynamics.Trajectories:
        """The training data of ``seed`` (``system.dataset``, then ``data_transform``)."""
        data = self.system.dataset(self.train_size, seed=seed)
        return self.data_transform(data, seed) if self.data_transform is not None else data

    def finished(self, seed: int, r: MethodResult) -> None:
        """Record ``r`` for ``seed``: progress line, then on disk at once (`RunStore.add`, the
        tables, and the figures after a long method)."""
        self._results[r.name][seed] = r
        if self.progress:
            tl = f"target loss {r.target_loss.mean():.3g}, energy {r.energy.mean():.3g}, " if r.ok else ""
            self.progress(f"[{self.system.name} seed {seed}] {r.name}: {tl}train {r.train_seconds:.1f}s, plan {r.plan_seconds:.2f}s, {r.status}")
        if self.store is not None:
            self.store.add(seed, r, seed == self.seeds[0], self.y0, self.yf)
            self._write(figures=r.train_seconds + r.plan_seconds >= PLOT_AFTER_SECONDS, done=self.results())

    def trained(self, data: dynamics.Trajectories) -> dict[str, tuple[Any, float, str, int]]:
        """The mapping through which the methods of one seed share trainings (`run_method`):
        backed by the run's `TrainingStore` when it has one, else empty."""
        return self.trainings.trainings(self.system, data, self.origin) if self.trainings is not None else {}

    def run_here(self, seed: int, data: dynamics.Trajectories, names: list[str]) -> None:
        """Run ``names`` for ``seed`` in this process, one after another, sharing trainings."""
        trained = self.trained(data)  # trainings that later methods share
        for name in names:
            if self.progress:
                self.progress(f"[{self.system.name} seed {seed}] {name} ...")
            self.finished(seed, run_method(name, self.system, data, self.y0, self.yf, preset=self.preset, seed=seed,
                                           trained=trained, budget=self.budget))

    def run_inline(self) -> None:
        """Every method still to run, in this process, seed after seed."""
        for k, seed in enumerate(self.seeds):
            todo = self.todo(k)
            if todo:
                self.run_here(seed, self.data(seed), todo)

    def interrupted(self) -> None:
        """Tables and figures of what finished (after Ctrl-C)."""
        if self.store is not None:
            self._write(figures=True, done=self.results())

    def _write(self, figures: bool, done: dict[str, list[MethodResult]]) -> Comparison:
        summary = _summary(self.system, self.seeds, self.y0, self.train_size, self.preset, self.budget, done)
        comp = Comparison(self.system, self.y0, self.yf, done, summary)
        write_tables(comp, self.store.out)
        if figures and self.plots and any(rs[0].y is not None for rs in done.values()):
            from .plots import plot_comparison

            plot_comparison(comp, self.store.out)
        return comp

    def finish(self) -> Comparison:
        """The `Comparison`; with ``out``, its final tables and figures."""
        if self.store is not None:
            return self._write(figures=True, done=self.results())
        done = self.results()
        return Comparison(self.system, self.y0, self.yf, done,
                          _summary(self.system, self.seeds, self.y0, self.train_size, self.preset, self.budget, done))


def compare(
    system: dynamics.ControlSystem,
    method_names: Iterable[str] | str,
    train_size: int,
    y0: np.ndarray,
    yf: np.ndarray,
    seeds: Iterable[int] = (0,),
    preset: str = "cpu",
    out: str | os.PathLike | None = None,
    progress: Callable[[str], None] | None = print,
    data_transform: Callable[[dynamics.Trajectories, int], dynamics.Trajectories] | None = None,
    plots: bool = True,
    jobs: int = 1,
    threads: int = 1,
    budget: dict[str, Any] | None = None,
    resume: bool = False,
    executor: Executor | None = None,
    trainings: TrainingStore | None = None,
) -> Comparison:
    """Train every method on ``system.dataset(train_size, seed)`` and score it on the tasks.

    ``method_names`` is a list of method names or a comma-separated string (``"sedc,pid"``;
    ``"all"`` means every built-in method that applies, `comparisons.methods.resolve`), as on the command line. The tasks ``(y0, yf)``
    (B, N; yf (B, observation_dim) on an observed system) are the same for every seed and method; for each seed the training data and the
    methods' own seeds change. Methods that differ only in how they plan (``sedc`` and
    ``sedc-cl``) are trained once per seed and share the weights (see `run_method`).
    ``data_transform(data, seed)`` may alter the training data (observation noise, say)
    before every method sees it. ``budget``: `sedc.SEDCConfig` fields replacing the preset's in
    every diffusion method (`methods.build`); it is recorded in the summary.

    Where the methods run: ``executor`` (`comparisons.executors`; e.g. a `RayExecutor`), or a
    `LocalExecutor` of ``jobs`` worker processes with ``threads`` torch threads each (``jobs =
    1``: this process). Off this process the work is one task per (seed, group of methods
    sharing a training), see `run_compares`; the results are those of ``jobs = 1``.

    Everything is checked before any training: the tasks, the method names, the budget
    (`methods.check_budget`), every method's construction, and ``out`` (`check_out`).

    With ``out`` each finished method is on disk at once (`RunStore`: ``controls/<method>.npz``,
    its row in ``results.json`` and ``results.md``, ``run.json``), the figures follow (see
    `PLOT_AFTER_SECONDS`), and an interruption (``KeyboardInterrupt``) draws the figures of the
    finished methods before it propagates. ``resume=True`` continues an earlier run of the same
    settings in ``out``, running only the (seed, method) results it lacks.

    ``trainings`` (`comparisons.trainings.TrainingStore`; default: the store of an enclosing
    `comparisons.trainings.sharing` block, else none) shares trainings with other runs on the
    same data: a model trained there before is loaded instead of trained (its
    ``shared_training`` names the run it came from), and what this run trains is kept there.
    The numbers are those of a run without it.
    """
    with chosen(executor, jobs, threads) as ex:
        run = CompareRun(system, method_names, train_size, y0, yf, seeds, preset, out, progress, data_transform, plots,
                         budget, resume, ex, trainings=trainings)
        try:
            if ex.inline:
                run.run_inline()
            else:
                run_compares([run], ex, progress)
        except KeyboardInterrupt:
            run.interrupted()
            raise
    return run.finish()


def run_compares(runs: list[CompareRun], executor: Executor, progress: Callable[[str], None] | None = None) -> None:
    """Run what every run of ``runs`` still lacks on ``executor``, all at once: one `Task` per
    (run, seed, group of methods that share a training, `_groups`), the diffusion groups (the
    longest trainings) first; each run records its results as they arrive (`CompareRun.finished`).

    Methods registered at run time (`methods.register`) are unknown to a fresh worker process:
    one whose factory pickles by reference (a module-level function of a module the workers
    can import) travels with its task and is registered there; the others (lambdas, local
    functions) run in this process after the tasks. A task that fails (`Outcome.error`: its
    worker died, or it could not start there) gives each of its methods the status
    `TASK_LOST` + the reason (``--resume`` runs them again). ``progress``: the executor's line
    per finished task; the workers of a local pool also print a line as each method starts."""
    tasks: list[tuple[bool, Task]] = []
    here: list[tuple[CompareRun, int, dynamics.Trajectories, list[str]]] = []
    for i, run in enumerate(runs):
        for k, seed in enumerate(run.seeds):
            todo = run.todo(k)
            if not todo:
                continue
            data = run.data(seed)
            methods = {n: registry.lookup(n) for n in todo}
            extras = {n: m.factory for n, m in methods.items() if m.family == "extra" and picklable(m.factory)}
            shipped = [n for n in todo if methods[n].family != "extra" or n in extras]
            if len(shipped) < len(todo):
                here.append((run, seed, data, [n for n in todo if n not in shipped]))
            announce = f"[{run.system.name} seed {seed}]" if run.progress and not executor.remote else None
            for group in _groups(run.system, shipped, run.preset, seed, run.here):
                store = run.trainings if not executor.remote else None  # a store is a folder of this machine
                args = (run.system, group, data, run.y0, run.yf, run.preset, seed, announce, run.budget,
                        {n: extras[n] for n in group if n in extras}, store, run.origin)
                label = f"{run.label} seed {seed}: {', '.join(group)}"
                tasks.append((methods[group[0]].family != "diffusion", Task((i, seed, tuple(group)), _run_group, args, label)))
    with contextlib.closing(executor.run([t for _, t in sorted(tasks, key=lambda p: p[0])], progress)) as outcomes:
        for o in outcomes:
            i, seed, group = o.key
            for r in o.value if o.ok else [MethodResult(n, TASK_LOST + o.error) for n in group]:
                runs[i].finished(seed, r)
    for run, seed, data, names in here:
        run.run_here(seed, data, names)


def _groups(system: dynamics.ControlSystem, names: list[str], preset: str, seed: int,
            budget: dict[str, Any] | None = None) -> list[list[str]]:
    """Methods grouped by shared training (`run_method`: the same ``training_key`` or the same
    round-0 training, ``initial_training_key``), in first-seen order."""
    keyed: dict[str, list[str]] = {}
    groups: list[list[str]] = []
    for name in names:
        try:
            ctrl = registry.build(name, system, preset, seed, budget)
            keys = [ctrl.training_key()] if hasattr(ctrl, "training_key") else []
            if keys and hasattr(ctrl, "initial_training_key"):
                keys.append(ctrl.initial_training_key())
        except Exception:  # the failure is reported when the method runs
            keys = []
        group = next((keyed[k] for k in keys if k in keyed), None)
        if group is None:
            group = [name]
            groups.append(group)
        else:
            group.append(name)
        for k in keys:
            keyed.setdefault(k, group)
    return groups


def _run_group(system: dynamics.ControlSystem, names: list[str], data: dynamics.Trajectories, y0: np.ndarray,
               yf: np.ndarray, preset: str, seed: int, announce: str | None,
               budget: dict[str, Any] | None = None, extras: dict[str, registry.Factory] | None = None,
               trainings: TrainingStore | None = None, origin: str = "") -> list[MethodResult]:
    """A task: the methods of one group in order, sharing their training (through
    ``trainings``, a `TrainingStore`, when given; ``origin`` names the run in what it saves);
    ``extras`` are run-time registrations (name -> factory) to repeat in this worker first."""
    for name, factory in (extras or {}).items():
        if registry.lookup(name) is None:
            registry.register(name, factory)
    trained = trainings.trainings(system, data, origin) if trainings is not None else {}
    out = []
    for name in names:
        if announce is not None:
            print(f"{announce} {name} ...", file=sys.stderr, flush=True)
        out.append(run_method(name, system, data, y0, yf, preset=preset, seed=seed, trained=trained, budget=budget))
    return out


def write_tables(comp: Comparison, out: Path) -> None:
    """results.json and results.md of ``comp`` (atomic writes)."""
    write_json(out / "results.json", comp.summary)
    title = f"{comp.system.name}: {comp.summary['n_tasks']} tasks, {comp.summary['train_size']} training trajectories, preset {comp.summary['preset']}, seed {comp.summary['seed']}"
    write_text(out / "results.md", markdown_table(comp.summary["methods"], title))


def write_outputs(comp: Comparison, out: Path, plots: bool = True) -> None:
    """results.json, results.md, controls/<method>.npz (first seed) and the plots of a finished
    comparison (`compare` writes these itself as methods finish)."""
    out = check_out(out)
    write_tables(comp, out)
    for name, rs in comp.results.items():
        save_controls(out / "controls" / f"{name}.npz", rs[0], comp.y0, comp.yf)
    if plots:
        from .plots import plot_comparison

        plot_comparison(comp, out)
