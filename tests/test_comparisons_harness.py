"""The harness on its own: failures as statuses, scores recomputed from saved controls,
tasks files, figures and aggregation over seeds (with small stand-in controllers)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

import dynamics
from sedc import SEDC
from comparisons import cli, harness
from comparisons import methods as registry


class _Constant:
    """Applies the same constant control to every task (a deterministic stand-in)."""

    def __init__(self, system: dynamics.ControlSystem, value: float) -> None:
        self.system, self.value = system, value

    def fit(self, data: dynamics.Trajectories) -> "_Constant":
        return self

    def plan(self, y0: np.ndarray, yf: np.ndarray) -> dynamics.Plan:
        return dynamics.Plan(np.full((y0.shape[0], self.system.horizon, self.system.control_dim), self.value))


class _Raises(_Constant):
    def fit(self, data: dynamics.Trajectories) -> "_Raises":
        raise RuntimeError("this method fails on purpose")


class _WrongShape(_Constant):
    def plan(self, y0: np.ndarray, yf: np.ndarray) -> dynamics.Plan:
        return dynamics.Plan(np.zeros((y0.shape[0], 1, 1)))


@pytest.fixture()
def stand_ins():
    registry.register("const", lambda s, p, seed: _Constant(s, 0.1 * (seed + 1)))
    registry.register("fails", lambda s, p, seed: _Raises(s, 0.0))
    registry.register("wrong-shape", lambda s, p, seed: _WrongShape(s, 0.0))
    registry.register("huge", lambda s, p, seed: _Constant(s, 1e200))
    yield
    for name in ("const", "fails", "wrong-shape", "huge"):
        registry.unregister(name)


def test_failures_are_statuses_and_the_rest_run(stand_ins, tmp_path) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(3, seed=0)
    comp = harness.compare(system, ["fails", "const", "wrong-shape", "huge"], 8, y0, yf, out=tmp_path, progress=None)
    m = json.loads((tmp_path / "results.json").read_text())["methods"]
    assert m["fails"]["status"].startswith("failed: RuntimeError: this method fails on purpose")
    assert m["fails"]["target_loss"] is None
    assert "expected (3, 20, 1)" in m["wrong-shape"]["status"]
    assert m["huge"]["status"].startswith("diverged:")
    assert m["const"]["status"] == "ok" and np.isfinite(m["const"]["target_loss"])
    assert comp.results["const"][0].ok
    assert "fails on purpose" in (tmp_path / "results.md").read_text()


def test_scores_equal_independent_recomputation(stand_ins, tmp_path) -> None:
    system = dynamics.make("burgers")
    y0, yf = system.tasks(2, seed=1)
    harness.compare(system, ["const"], 4, y0, yf, out=tmp_path, progress=None)
    summary = json.loads((tmp_path / "results.json").read_text())
    assert set(summary) >= {"system", "params", "seed", "n_tasks", "train_size", "methods"}
    entry = summary["methods"]["const"]
    assert set(entry) >= {"target_loss", "target_loss_se", "energy", "energy_se", "train_seconds", "plan_seconds", "status"}
    with np.load(tmp_path / "controls" / "const.npz") as f:
        u, saved_y0, saved_yf = f["u"], f["y0"], f["yf"]
    # independent: explicit Euler written out here, not the package's simulator
    y = saved_y0.copy()
    dx, h = 1.0 / 129, 0.1 / 1000
    for t in range(10):
        for _ in range(1000):
            p = np.pad(y, ((0, 0), (1, 1)))
            y = y + h * (-(p[:, 2:] ** 2 - p[:, :-2] ** 2) / (4 * dx) + 0.01 * (p[:, 2:] - 2 * y + p[:, :-2]) / dx**2 + u[:, t])
    tl = np.mean((y - saved_yf) ** 2, axis=1)
    en = np.sum(0.1 * dx * u**2, axis=(1, 2))
    np.testing.assert_allclose(entry["target_loss"], tl.mean(), rtol=1e-9)
    np.testing.assert_allclose(entry["energy"], en.mean(), rtol=1e-12)
    np.testing.assert_allclose(entry["target_loss_se"], tl.std(ddof=1) / np.sqrt(2), rtol=1e-9)


def test_seeds_aggregate_across_seeds(stand_ins) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(4, seed=0)
    comp = harness.compare(system, ["const"], 8, y0, yf, seeds=[0, 1, 2], progress=None)
    entry = comp.summary["methods"]["const"]
    per_seed = [r.target_loss.mean() for r in comp.results["const"]]
    assert len(set(np.round(per_seed, 12))) == 3  # the method's seed changes its controls
    np.testing.assert_allclose(entry["target_loss"], np.mean(per_seed))
    np.testing.assert_allclose(entry["target_loss_se"], np.std(per_seed, ddof=1) / np.sqrt(3))
    assert comp.summary["seed"] == [0, 1, 2]


def test_tasks_file_evaluates_exactly_those_tasks(stand_ins, tmp_path, capsys) -> None:
    system = dynamics.make("kuramoto")
    y0 = np.random.default_rng(0).normal(size=(3, 8))
    yf = np.zeros((3, 8))
    np.savez(tmp_path / "tasks.npz", y0=y0, yf=yf)
    code = cli.main(["compare", "--system", "kuramoto", "--methods", "const", "--train-size", "4",
                     "--tasks-file", str(tmp_path / "tasks.npz"), "--out", str(tmp_path / "run"), "--quiet"])
    assert code == 0
    assert json.loads((tmp_path / "run" / "results.json").read_text())["n_tasks"] == 3
    with np.load(tmp_path / "run" / "controls" / "const.npz") as f:
        np.testing.assert_array_equal(f["y0"], y0)
        np.testing.assert_array_equal(f["yf"], yf)
        np.testing.assert_allclose(f["y"], system.simulate(y0, f["u"]))
    assert "| const |" in capsys.readouterr().out


def test_tasks_file_with_wrong_dimension_is_refused(stand_ins, tmp_path) -> None:
    np.savez(tmp_path / "bad.npz", y0=np.zeros((2, 3)), yf=np.zeros((2, 3)))
    with pytest.raises(SystemExit, match=r"y0 must have shape \(B, 8\)"):
        cli.main(["compare", "--system", "kuramoto", "--methods", "const", "--tasks-file", str(tmp_path / "bad.npz"), "--quiet"])


def test_unknown_method_is_a_clear_error(stand_ins, capsys) -> None:
    assert cli.main(["compare", "--system", "kuramoto", "--methods", "nope", "--quiet"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err


def _png_axes(path) -> list[dict]:
    with Image.open(path) as im:
        assert im.size[0] > 100 and im.size[1] > 100
        assert len(set(np.asarray(im.convert("L")).ravel().tolist())) > 5  # not blank
        return json.loads(im.text["Axes"])


def test_plots_are_png_with_labelled_axes(stand_ins, tmp_path) -> None:
    system = dynamics.make("kuramoto")
    y0, yf = system.tasks(3, seed=0)
    harness.compare(system, ["const", "fails"], 4, y0, yf, out=tmp_path, progress=None)
    for name in ("loss_vs_energy.png", "trajectories.png", "heatmaps.png"):
        axes = _png_axes(tmp_path / name)
        assert axes and all(a["xlabel"] and a["ylabel"] for a in axes)
        assert any(a["title"] for a in axes)


def test_parallel_jobs_give_the_results_of_one_process(stand_ins) -> None:
    """``jobs=2``: built-in methods run in two spawned workers (``sedc`` and ``sedc-cl`` still
    share one training), run-time registrations in this process; every control and score equals
    the one-process run."""
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(3, seed=0)
    names = ["sedc", "sedc-cl", "min-energy", "const", "fails"]
    one = harness.compare(system, names, 40, y0, yf, preset="smoke", progress=None)
    two = harness.compare(system, names, 40, y0, yf, preset="smoke", progress=None, jobs=2, threads=1)
    assert list(two.summary["methods"]) == names
    for name in names:
        a, b = one.results[name][0], two.results[name][0]
        assert a.status == b.status
        if a.ok:
            np.testing.assert_array_equal(a.u, b.u)
            np.testing.assert_array_equal(a.target_loss, b.target_loss)
    assert two.summary["methods"]["sedc-cl"]["shared_training"] == "sedc"
    with pytest.raises(ValueError, match="jobs must be a positive int"):
        harness.compare(system, names, 40, y0, yf, preset="smoke", progress=None, jobs=0)


def test_no_gsf_takes_sedc_weights_from_before_gsf() -> None:
    """``sedc-no-gsf`` after ``sedc`` takes the round-0 weights of ``sedc`` instead of training:
    its controls equal those of ``sedc-no-gsf`` trained alone, bit for bit, in one process and
    with ``jobs=2`` (where the two land in one worker); ``sedc`` itself is unchanged and its GSF
    round does change its weights here (40 fine-tuning steps; else the check could not fail)."""
    budget = {"gsf_max_steps": 40, "gsf_patience": 5}
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(3, seed=0)
    alone = harness.compare(system, ["sedc-no-gsf"], 40, y0, yf, preset="smoke", progress=None, budget=budget)
    full = harness.compare(system, ["sedc"], 40, y0, yf, preset="smoke", progress=None, budget=budget)
    for jobs in (1, 2):
        both = harness.compare(system, ["sedc", "sedc-no-gsf"], 40, y0, yf, preset="smoke", progress=None, jobs=jobs, budget=budget)
        shared = both.results["sedc-no-gsf"][0]
        assert shared.ok and shared.info["shared_training"] == "sedc before its GSF rounds"
        np.testing.assert_array_equal(shared.u, alone.results["sedc-no-gsf"][0].u)
        np.testing.assert_array_equal(shared.target_loss, alone.results["sedc-no-gsf"][0].target_loss)
        np.testing.assert_array_equal(both.results["sedc"][0].u, full.results["sedc"][0].u)
        assert shared.train_seconds < both.results["sedc"][0].train_seconds
    assert not np.array_equal(full.results["sedc"][0].u, alone.results["sedc-no-gsf"][0].u)
    assert both.summary["methods"]["sedc-no-gsf"]["shared_training"] == "sedc before its GSF rounds"
    with pytest.raises(ValueError, match="initial_copy needs a fitted SEDC model"):
        SEDC(system, preset="smoke").initial_copy()


# ---------------------------------------------------------------------- what a learned method may know
#: Learned methods: every diffusion method by name, and the classical ones that learn from data.
LEARNED = [*__import__("sedc").names(), "sedc-paper+inverse+guidance", "learned-mpc", "bc", "bppo"]


def _guarded(system: dynamics.ControlSystem, phase: dict[str, str], allowed: list[int]):
    """Context manager: the system's ``simulate``, ``step`` and ``casadi_step`` raise during
    ``phase["now"]`` in ("fit", "open-loop plan"), except ``simulate`` called by SEDC's GSF
    (`sedc.gsf.run_gsf` through `SEDC.simulate`), whose trajectories are appended to ``allowed``;
    a closed-loop plan may step its plant."""
    import contextlib
    import inspect

    @contextlib.contextmanager
    def guard():
        originals = {n: getattr(type(system), n) for n in ("simulate", "step", "casadi_step")}

        def make(name):
            def call(*args, **kw):
                now = phase["now"]
                callers = [(f.function, f.filename.replace("\\", "/")) for f in inspect.stack()[1:4]]
                from_gsf = name == "simulate" and callers[0][0] == "simulate" and callers[0][1].endswith("sedc/model.py") \
                    and callers[1][0] == "run_gsf" and callers[1][1].endswith("sedc/gsf.py")
                if now == "fit" and from_gsf:
                    allowed.append(int(np.shape(args[0])[0]))
                elif now in ("fit", "open-loop plan"):
                    raise AssertionError(f"{name} of the true system called during {now}")
                return originals[name](system, *args, **kw)
            return call

        for n in originals:
            setattr(system, n, make(n))
        try:
            yield
        finally:
            for n in originals:
                system.__dict__.pop(n, None)

    return guard()


@pytest.mark.parametrize("name", LEARNED)
def test_learned_methods_touch_the_simulator_only_for_gsf_rollouts(name: str) -> None:
    """DESIGN section 5: a learned method knows its data; in ``fit`` it may simulate only GSF's
    rollouts of its own generated controls, and an open-loop ``plan`` calls nothing (a closed-loop
    plan steps its plant). The harness counts the same rollouts (`harness.SimulatorAccess`) and
    reports them as the method's ``simulated_trajectories``."""
    system = dynamics.make("rank_deficient")
    data = system.dataset(24, seed=0)
    y0, yf = system.tasks(2, seed=0)
    ctrl = registry.build(name, system, preset="smoke", seed=0,
                          budget={"train_steps": 5, "inverse_steps": 5, "gsf_samples": 6, "gsf_max_steps": 2})
    phase, allowed = {"now": "fit"}, []
    with _guarded(system, phase, allowed):
        ctrl.fit(data)
        closed = getattr(getattr(ctrl, "config", None), "execution", "closed-loop") == "closed-loop"
        phase["now"] = "closed-loop plan" if closed or not hasattr(ctrl, "config") else "open-loop plan"
        ctrl.plan(y0, yf)
    rounds = getattr(getattr(ctrl, "config", None), "gsf_rounds", 0)
    assert sum(allowed) == (6 * rounds if rounds else 0)
    if hasattr(ctrl, "simulated_trajectories"):
        assert ctrl.simulated_trajectories == sum(allowed)
    r = harness.run_method(name, system, data, y0, yf, preset="smoke", trained={},
                           budget={"train_steps": 5, "inverse_steps": 5, "gsf_samples": 6, "gsf_max_steps": 2})
    assert r.ok and r.info["simulated_trajectories"] == sum(allowed)
    assert r.info["simulator_access"]["fit"]["step"] == 0 and r.info["simulator_access"]["fit"]["casadi_step"] == 0


def test_gsf_samples_open_loop_whatever_the_planning_settings() -> None:
    """GSF always plans open loop with a fixed batch: ``sedc-cl`` trained first hands ``sedc``
    (shared training) exactly the weights ``sedc`` trains alone, so their controls are equal bit
    for bit; a model with another ``plan_batch`` trains the same weights too."""
    system = dynamics.make("pendulum")
    y0, yf = system.tasks(3, seed=0)
    budget = {"gsf_samples": 40, "gsf_max_steps": 20, "gsf_patience": 5}
    alone = harness.compare(system, ["sedc"], 48, y0, yf, preset="smoke", progress=None, budget=budget)
    shared = harness.compare(system, ["sedc-cl", "sedc"], 48, y0, yf, preset="smoke", progress=None, budget=budget)
    assert shared.results["sedc"][0].info["shared_training"] == "sedc-cl"
    np.testing.assert_array_equal(shared.results["sedc"][0].u, alone.results["sedc"][0].u)
    small = harness.compare(system, ["sedc"], 48, y0, yf, preset="smoke", progress=None, budget={**budget, "plan_batch": 7})
    model_a = SEDC(system, preset="smoke", **budget).fit(system.dataset(48, seed=0))
    model_b = SEDC(system, preset="smoke", **{**budget, "plan_batch": 7}).fit(system.dataset(48, seed=0))
    for k, v in model_a.state().items():
        assert np.array_equal(v.numpy(), model_b.state()[k].numpy()), k
    assert small.results["sedc"][0].ok
    assert model_a.history["gsf"][0]["best_step"] > 0  # the GSF round did move the weights (else this test could not fail)


def test_results_json_reports_parameters_and_simulated_trajectories(tmp_path) -> None:
    """Every learned method's simulated-trajectory count (GSF's rollouts) and trainable
    parameter count are in results.json; the matched ablations are within 10 % of ``sedc``."""
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    names = ["sedc", "sedc-no-dmd", "sedc-no-dsd", "sedc-paper", "decision-diffuser", "pid"]
    harness.compare(system, names, 24, y0, yf, preset="smoke", out=tmp_path, progress=None, plots=False,
                    budget={"gsf_samples": 8})
    rows = json.loads((tmp_path / "results.json").read_text())["methods"]
    assert rows["sedc"]["simulated_trajectories"] == 8 and rows["decision-diffuser"]["simulated_trajectories"] == 0
    assert rows["sedc-paper"]["simulated_trajectories"] == 8
    for n in ("sedc-no-dmd", "sedc-no-dsd"):
        assert abs(rows[n]["parameters"] / rows["sedc"]["parameters"] - 1) <= 0.10
    assert "parameters" not in rows["pid"] and rows["pid"]["simulator_access"]["fit"]["step"] > 0  # PID tunes on its model
