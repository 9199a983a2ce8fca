"""The harness on its own: failures as statuses, scores recomputed from saved controls,
tasks files, figures and aggregation over seeds (with small stand-in controllers)."""

from __future__ import annotations

import json
import re
from pathlib import Path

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


def test_tasks_file_with_wrong_dimension_is_refused(stand_ins, tmp_path, capsys) -> None:
    np.savez(tmp_path / "bad.npz", y0=np.zeros((2, 3)), yf=np.zeros((2, 3)))
    assert cli.main(["compare", "--system", "kuramoto", "--methods", "const", "--tasks-file", str(tmp_path / "bad.npz"),
                     "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert re.search(r"y0 must have shape \(B, 8\)", capsys.readouterr().err)
    assert not (tmp_path / "run").exists()  # refused before anything was written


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


def test_a_training_store_shares_trainings_between_runs_with_the_same_numbers(tmp_path) -> None:
    """`TrainingStore`: a second run on the same data loads what the first trained (in this
    process and in spawned workers) and gets its controls bit for bit, naming the run it came
    from and that run's training seconds; a ``sedc-no-gsf`` alone starts from the stored
    round-0 copy; another version, other data or a damaged entry trains afresh, with the
    numbers of a run without the store."""
    from comparisons.trainings import TrainingStore, data_digest, sharing

    budget = {"gsf_max_steps": 40, "gsf_patience": 5}
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(3, seed=0)
    names = ["sedc", "sedc-cl", "rdm"]
    plain = harness.compare(system, names, 40, y0, yf, preset="smoke", progress=None, budget=budget)
    store = TrainingStore(tmp_path / ".trainings", "v1")
    first = harness.compare(system, names, 40, y0, yf, preset="smoke", progress=None, budget=budget, out=tmp_path / "first",
                            plots=False, trainings=store)
    entries = sorted(p.name for p in store.folder.iterdir())
    assert len(entries) == 4 and not [e for e in entries if e.startswith(".tmp-")]  # sedc, its round 0, rdm, its round 0
    for jobs in (1, 2):
        with sharing(store):
            again = harness.compare(system, names, 40, y0, yf, preset="smoke", progress=None, budget=budget,
                                    out=tmp_path / f"again{jobs}", plots=False, jobs=jobs, threads=1)
        for name in names:
            a, b = first.results[name][0], again.results[name][0]
            np.testing.assert_array_equal(a.u, plain.results[name][0].u)
            np.testing.assert_array_equal(b.u, a.u)
            np.testing.assert_array_equal(b.target_loss, a.target_loss)
            assert b.info["shared_training"] == f"{'sedc' if name == 'sedc-cl' else name} of first"
            assert b.train_seconds == pytest.approx(a.train_seconds)
        assert again.summary["methods"]["rdm"]["shared_training"] == "rdm of first"
    no_gsf = harness.compare(system, ["sedc-no-gsf"], 40, y0, yf, preset="smoke", progress=None, budget=budget, trainings=store)
    alone = harness.compare(system, ["sedc-no-gsf"], 40, y0, yf, preset="smoke", progress=None, budget=budget)
    assert no_gsf.results["sedc-no-gsf"][0].info["shared_training"] == "sedc before its GSF rounds of first"
    np.testing.assert_array_equal(no_gsf.results["sedc-no-gsf"][0].u, alone.results["sedc-no-gsf"][0].u)
    # another code version, other data, a damaged entry: trained afresh, the same numbers as without a store
    other = harness.compare(system, ["sedc"], 40, y0, yf, preset="smoke", progress=None, budget=budget,
                            trainings=TrainingStore(store.folder, "v2"))
    assert "shared_training" not in other.results["sedc"][0].info
    np.testing.assert_array_equal(other.results["sedc"][0].u, plain.results["sedc"][0].u)
    data = system.dataset(40, seed=0)
    assert data_digest(data) == data_digest(system.dataset(40, seed=0)) != data_digest(system.dataset(41, seed=0))
    more = harness.compare(system, ["sedc"], 41, y0, yf, preset="smoke", progress=None, budget=budget, trainings=store)
    assert "shared_training" not in more.results["sedc"][0].info
    for entry in store.folder.iterdir():
        (entry / "model" / "model.safetensors").write_bytes(b"damaged")
    damaged = harness.compare(system, ["sedc"], 40, y0, yf, preset="smoke", progress=None, budget=budget, trainings=store)
    assert damaged.results["sedc"][0].ok and "shared_training" not in damaged.results["sedc"][0].info
    np.testing.assert_array_equal(damaged.results["sedc"][0].u, plain.results["sedc"][0].u)
    # the retrained model replaced the damaged entry: the next run loads it, and nothing is left aside
    repaired = harness.compare(system, ["sedc"], 40, y0, yf, preset="smoke", progress=None, budget=budget, trainings=store)
    assert "shared_training" in repaired.results["sedc"][0].info
    np.testing.assert_array_equal(repaired.results["sedc"][0].u, plain.results["sedc"][0].u)
    assert not [p for p in store.folder.iterdir() if p.name.startswith((".damaged-", ".tmp-"))]
    with pytest.raises(ValueError, match="TrainingStore needs a non-empty version string"):
        TrainingStore(tmp_path, "")


def test_gsf_rounds_from_a_stored_round0_copy_give_the_in_process_controls(tmp_path) -> None:
    """An additions row with GSF rounds of its own, started from the round-0 copy that an
    earlier run left in the store (a resumed unit's later try), ends with the controls it gets
    from the in-process copy of one uninterrupted run."""
    from comparisons.trainings import TrainingStore

    budget = {"gsf_max_steps": 40, "gsf_patience": 5}
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(3, seed=0)
    donor, row = "sedc-paper+inverse", "sedc-paper+inverse+guidance+projection+final-steps+least-norm+gsf"
    one_run = harness.compare(system, [donor, row], 40, y0, yf, preset="smoke", progress=None, budget=budget)
    store = TrainingStore(tmp_path / ".trainings", "v1")
    harness.compare(system, [donor], 40, y0, yf, preset="smoke", progress=None, budget=budget, trainings=store)
    later = harness.compare(system, [row], 40, y0, yf, preset="smoke", progress=None, budget=budget, trainings=store)
    a, b = one_run.results[row][0], later.results[row][0]
    assert a.info["shared_training"] == f"{donor} before its GSF rounds"
    assert b.info["shared_training"] == f"{donor} before its GSF rounds of rank_deficient"
    assert b.info["gsf"] and len(b.info["gsf"]) == len(a.info["gsf"])
    np.testing.assert_array_equal(b.u, a.u)
    np.testing.assert_array_equal(b.target_loss, a.target_loss)


# ---------------------------------------------------------------------- what a learned method may know
#: Learned methods: every diffusion method by name, and the classical ones that learn from data.
LEARNED = [*__import__("sedc").names(), "sedc-paper+inverse+guidance", "learned-mpc", "bc", "bppo"]


def _guarded(system: dynamics.ControlSystem, phase: dict[str, str], allowed: list[int]):
    """Context manager: the system's ``simulate``, ``step`` and ``casadi_step`` raise during
    ``phase["now"]`` in ("fit", "open-loop plan"), except ``simulate`` called by SEDC's GSF
    (`sedc.gsf.run_gsf` through `SEDC.simulate` and `ControlSystem.simulate_observed`), whose trajectories are appended to ``allowed``;
    a closed-loop plan may step its plant."""
    import contextlib
    import inspect

    @contextlib.contextmanager
    def guard():
        originals = {n: getattr(type(system), n) for n in ("simulate", "step", "casadi_step")}

        def make(name):
            def call(*args, **kw):
                now = phase["now"]
                # the frames above this call, less `ControlSystem.simulate_observed` (SEDC simulates
                # observations, which on every system but the jellyfish are the states)
                callers = [(f.function, f.filename.replace("\\", "/")) for f in inspect.stack()[1:6]
                           if not (f.function == "simulate_observed" and f.filename.replace("\\", "/").endswith("dynamics/base.py"))]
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
    system = dynamics.make("oscillator")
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


# ----------------------------------------------------------------------------- results that survive
class _Counted(_Constant):
    """Counts its trainings (to see what a resumed run skips) and can look at the output folder."""

    fits: list[str] = []

    def __init__(self, system: dynamics.ControlSystem, value: float, look=None) -> None:
        super().__init__(system, value)
        self.look = look

    def fit(self, data: dynamics.Trajectories) -> "_Counted":
        _Counted.fits.append("fit")
        if self.look is not None:
            self.look()
        return self


@pytest.fixture()
def counted():
    _Counted.fits = []
    registry.register("counted", lambda s, p, seed: _Counted(s, -0.05))
    yield _Counted.fits
    registry.unregister("counted")


def test_method_string_is_not_split_into_letters(stand_ins) -> None:
    """``compare(system, "pid", ...)`` runs pid (it used to run 'p', 'i', 'd'); a comma-separated
    string is a list of methods, as on the command line; an unknown name stops before training."""
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    assert list(harness.compare(system, "pid", 8, y0, yf, preset="smoke", progress=None).summary["methods"]) == ["pid"]
    assert list(harness.compare(system, "const, min-energy", 8, y0, yf, progress=None).summary["methods"]) == ["const", "min-energy"]
    with pytest.raises(ValueError, match=r"unknown method 'pdi'"):
        harness.compare(system, "pdi", 8, y0, yf, progress=None)


def test_compare_accepts_lists_as_tasks(stand_ins) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    a = harness.compare(system, ["const"], 8, y0, yf, progress=None).results["const"][0]
    b = harness.compare(system, ["const"], 8, y0.tolist(), yf.tolist(), progress=None).results["const"][0]
    np.testing.assert_array_equal(a.target_loss, b.target_loss)
    np.testing.assert_array_equal(a.y, b.y)


def _unwritable_folder(tmp_path) -> "Path | None":
    """A folder this process cannot write: a read-only one, or (for root, whom modes do not
    stop) a read-only mount; None if there is none."""
    import os
    from pathlib import Path

    ro = tmp_path / "read-only"
    ro.mkdir()
    ro.chmod(0o555)
    for candidate in (ro, Path("/sys"), Path("/proc/sys")):
        try:
            (candidate / ".probe").write_text("x")
            (candidate / ".probe").unlink()
        except OSError:
            return candidate
    os.chmod(ro, 0o755)
    return None


def test_out_that_is_a_file_is_refused_before_any_work(counted, tmp_path) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    (tmp_path / "taken").write_text("a file")
    with pytest.raises(ValueError, match=r"output folder .*taken is a file; expected a folder"):
        harness.compare(system, ["counted"], 8, y0, yf, out=tmp_path / "taken", progress=None)
    with pytest.raises(ValueError, match=r"output folder .*taken/sub cannot be written"):
        harness.compare(system, ["counted"], 8, y0, yf, out=tmp_path / "taken" / "sub", progress=None)
    assert counted == []  # nothing trained


def test_out_that_is_read_only_is_refused_before_any_work(counted, tmp_path) -> None:
    folder = _unwritable_folder(tmp_path)
    if folder is None:
        pytest.skip("no unwritable folder on this machine")
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    with pytest.raises(ValueError, match=r"output folder .* cannot be written .*expected a writable folder"):
        harness.compare(system, ["counted"], 8, y0, yf, out=folder, progress=None)
    assert counted == []


def test_each_method_is_on_disk_as_soon_as_it_finishes(stand_ins, tmp_path) -> None:
    """While the second method trains, the first one's row, controls and run record are there."""
    seen = {}

    def look() -> None:
        summary = json.loads((tmp_path / "results.json").read_text())
        with np.load(tmp_path / "controls" / "const.npz") as f:
            seen.update(rows=list(summary["methods"]), u=f["u"].copy(), files=sorted(f.files))
        seen["md"] = (tmp_path / "results.md").read_text()

    registry.register("peek", lambda s, p, seed: _Counted(s, 0.0, look))
    try:
        comp = harness.compare(dynamics.make("oscillator"), ["const", "peek"], 8, *dynamics.make("oscillator").tasks(2, seed=0),
                               out=tmp_path, progress=None)
    finally:
        registry.unregister("peek")
    assert seen["rows"] == ["const"] and "| const |" in seen["md"] and "| peek |" not in seen["md"]
    assert {"y0", "yf", "u", "y", "target_loss", "energy"} <= set(seen["files"])
    np.testing.assert_array_equal(seen["u"], comp.results["const"][0].u)


def test_resume_runs_only_what_is_missing(counted, stand_ins, tmp_path) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(3, seed=0)
    first = harness.compare(system, ["counted", "const"], 8, y0, yf, seeds=[0, 1], out=tmp_path, progress=None)
    assert counted == ["fit", "fit"]  # one training per seed
    lines: list[str] = []
    again = harness.compare(system, ["counted", "const", "min-energy"], 8, y0, yf, seeds=[0, 1], out=tmp_path,
                            progress=lines.append, resume=True)
    assert counted == ["fit", "fit"]  # nothing trained again
    assert sum("kept from the earlier run" in line for line in lines) == 4 and any("min-energy ..." in line for line in lines)
    for name in ("counted", "const"):
        assert again.summary["methods"][name] == first.summary["methods"][name]
        np.testing.assert_array_equal(again.results[name][0].u, first.results[name][0].u)
    assert json.loads((tmp_path / "results.json").read_text())["methods"]["min-energy"]["status"] == "ok"
    with pytest.raises(ValueError, match=r"cannot resume the run in .*: it ran with train_size = 8, this one asks for 9"):
        harness.compare(system, ["counted"], 9, y0, yf, seeds=[0, 1], out=tmp_path, progress=None, resume=True)
    with pytest.raises(ValueError, match=r"it ran with tasks_sha256"):
        harness.compare(system, ["counted"], 8, yf, y0, seeds=[0, 1], out=tmp_path, progress=None, resume=True)


def test_reused_folder_is_cleaned_of_another_run(counted, stand_ins, tmp_path) -> None:
    """A fresh run removes what an earlier compare left (stale controls of methods it no longer
    runs, its figures) and nothing else; a folder holding a grid's results is refused."""
    system = dynamics.make("kuramoto")
    y0, yf = system.tasks(2, seed=0)
    harness.compare(system, ["const", "counted"], 4, y0, yf, out=tmp_path, progress=None)
    assert (tmp_path / "controls" / "counted.npz").exists() and (tmp_path / "heatmaps.png").exists()
    (tmp_path / "notes.txt").write_text("mine")
    harness.compare(system, ["const"], 4, y0, yf, out=tmp_path, progress=None, plots=False)
    assert sorted(p.name for p in (tmp_path / "controls").iterdir()) == ["const.npz"]
    assert not (tmp_path / "heatmaps.png").exists() and (tmp_path / "notes.txt").read_text() == "mine"
    assert list(json.loads((tmp_path / "results.json").read_text())["methods"]) == ["const"]
    grid = tmp_path / "grid"
    grid.mkdir()
    (grid / "results.json").write_text(json.dumps({"experiment": "sweep", "rows": {}}))
    with pytest.raises(ValueError, match=r"holds a results.json that is not a compare run's"):
        harness.compare(system, ["const"], 4, y0, yf, out=grid, progress=None)


def test_every_output_file_has_the_same_permissions(stand_ins, tmp_path) -> None:
    """JSON, Markdown, NPZ and PNG files all get the mode of a plainly written file (the
    temporary files of atomic writes are 0600; PNGs were 0644)."""
    from dynamics.data import file_mode

    system = dynamics.make("kuramoto")
    harness.compare(system, ["const"], 4, *system.tasks(2, seed=0), out=tmp_path, progress=None)
    modes = {p.relative_to(tmp_path).as_posix(): p.stat().st_mode & 0o777 for p in tmp_path.rglob("*") if p.is_file()}
    assert {"results.json", "results.md", "run.json", "controls/const.npz", "trajectories.png", "heatmaps.png"} <= set(modes)
    assert set(modes.values()) == {file_mode()}, modes


# ----------------------------------------------------------------------------- figures
def test_trajectory_figure_shows_every_state_and_the_controls(stand_ins, tmp_path) -> None:
    system = dynamics.make("swing39")  # 18 states, 9 controls: small multiples
    harness.compare(system, ["const", "fails"], 4, *system.tasks(2, seed=0), out=tmp_path, progress=None)
    titles = [a["title"] for a in _png_axes(tmp_path / "trajectories.png")]
    assert titles == [f"state y_{i}" for i in range(18)] + [f"control u_{j}" for j in range(9)]
    heat = _png_axes(tmp_path / "heatmaps.png")
    assert all(a["xlabel"] == "state component i" for a in heat)  # no talk of burgers off burgers


def test_field_figures_name_the_grid_and_show_every_state(stand_ins, tmp_path) -> None:
    system = dynamics.make("burgers")
    harness.compare(system, ["const"], 2, *system.tasks(1, seed=0), out=tmp_path, progress=None)
    axes = _png_axes(tmp_path / "trajectories.png")
    assert [a["title"] for a in axes] == ["all 128 states at t_f = 1 s", "norm of all 128 controls"]
    assert all(a["xlabel"].startswith("grid point i") for a in _png_axes(tmp_path / "heatmaps.png"))


def test_log_floor_is_stated(stand_ins, tmp_path) -> None:
    system = dynamics.make("oscillator")
    harness.compare(system, ["min-energy", "const"], 4, *system.tasks(3, seed=0), out=tmp_path, progress=None)
    (axes,) = _png_axes(tmp_path / "loss_vs_energy.png")
    assert "below 1e-16 drawn at 1e-16" in axes["ylabel"]  # min-energy reaches ~1e-30
    assert "drawn at" not in axes["xlabel"]  # no energy was floored


def test_plot_plan(tmp_path) -> None:
    from comparisons import plot_plan
    import classical

    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(3, seed=0)
    plans = {"min-energy": classical.MinimumEnergy(system).plan(y0, yf), "zero": dynamics.Plan(np.zeros((3, 20, 2)))}
    path = plot_plan(system, plans, y0, yf, task=1, path=tmp_path / "plan.png")
    assert [a["title"] for a in _png_axes(path)] == ["state y_0", "state y_1", "control u_0", "control u_1"]
    fig = plot_plan(system, plans["min-energy"])  # no y0: the plan's own prediction
    assert len(fig.axes) == 4
    with pytest.raises(ValueError, match=r"needs y0 to re-simulate zero's controls: its plan has no y_pred"):
        plot_plan(system, plans)
    with pytest.raises(ValueError, match=r"task must be an index in \[0, 3\)"):
        plot_plan(system, plans, y0, task=3)
