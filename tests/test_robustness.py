"""Perturbed plants (`dynamics.Plant`), controllers run in them, SEDC warm-starting MPC
(`comparisons.hybrid`) and the robustness experiment (`comparisons.robustness`)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

import classical
import dynamics
import sedc
from comparisons import cli, harness, robustness
from comparisons.hybrid import SEDCMPC


@pytest.fixture(scope="module")
def osc() -> dynamics.ControlSystem:
    return dynamics.make("oscillator")


def _noisy(system: dynamics.ControlSystem, B: int, scale: float = 0.05, seed: int = 0) -> dynamics.Plant:
    w = scale * np.random.default_rng(seed).standard_normal((B, system.horizon, system.state_dim))
    return dynamics.Plant(system, noise=w, label="noisy")


# ----------------------------------------------------------------------------- Plant
def test_nominal_plant_is_the_system_bit_for_bit(osc) -> None:
    y0, _ = osc.tasks(4, seed=0)
    u = np.random.default_rng(1).standard_normal((4, osc.horizon, 1))
    plant = dynamics.Plant(osc)
    assert not plant.perturbed and plant.n_tasks is None
    np.testing.assert_array_equal(plant.simulate(y0, u), osc.simulate(y0, u))
    np.testing.assert_array_equal(plant.step(y0, u[:, 0], 3), osc.step(y0, u[:, 0]))
    zero = dynamics.Plant(osc, noise=np.zeros((4, osc.horizon, 2)))  # zero noise adds exact zeros
    np.testing.assert_array_equal(zero.simulate(y0, u), osc.simulate(y0, u))


def test_plant_adds_its_noise_and_impulse_per_task_and_step(osc) -> None:
    B, T = 3, osc.horizon
    y0, _ = osc.tasks(B, seed=0)
    u = np.random.default_rng(1).standard_normal((B, T, 1))
    w = np.random.default_rng(2).standard_normal((B, T, 2))
    d = np.random.default_rng(3).standard_normal((B, 2))
    plant = dynamics.Plant(osc, noise=w, impulse=d, impulse_step=5)
    y = plant.simulate(y0, u)
    for t in range(T):
        expected = osc.step(y[:, t], u[:, t]) + w[:, t] + (d if t + 1 == 5 else 0.0)
        np.testing.assert_allclose(y[:, t + 1], expected, rtol=0, atol=1e-13)
    # a subset of tasks, named by rows or taken with tasks(): the same draws follow the task
    np.testing.assert_array_equal(plant.tasks([2, 0]).simulate(y0[[2, 0]], u[[2, 0]]), y[[2, 0]])
    np.testing.assert_array_equal(plant.simulate(y0[[1]], u[[1]], rows=[1]), y[[1]])


@pytest.mark.parametrize("not_a_system", ["oscillator", None, np.eye(2)])
def test_plant_needs_a_control_system(not_a_system) -> None:
    """`dynamics.Plant` wraps a `dynamics.ControlSystem`; a name, None or a matrix is refused
    with a ValueError naming the class it needs and the type it got."""
    with pytest.raises(ValueError, match=rf"Plant needs a dynamics.ControlSystem; got {type(not_a_system).__name__}"):
        dynamics.Plant(not_a_system)


def test_plant_bad_input_raises(osc) -> None:
    T = osc.horizon
    with pytest.raises(ValueError, match=rf"noise must be a finite array of shape \(B, {T}, 2\)"):
        dynamics.Plant(osc, noise=np.zeros((2, T + 1, 2)))
    with pytest.raises(ValueError, match="finite"):
        dynamics.Plant(osc, noise=np.full((2, T, 2), np.nan))
    with pytest.raises(ValueError, match="impulse_step must be an int"):
        dynamics.Plant(osc, impulse=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="same tasks"):
        dynamics.Plant(osc, noise=np.zeros((2, T, 2)), impulse=np.zeros((3, 2)), impulse_step=1)
    plant = _noisy(osc, 2)
    with pytest.raises(ValueError, match="rows must index the plant's 2 tasks"):
        plant.step(np.zeros((1, 2)), np.zeros((1, 1)), 0, rows=[5])
    with pytest.raises(ValueError, match="rows names 1 tasks for a batch of 2"):
        plant.step(np.zeros((2, 2)), np.zeros((2, 1)), 0, rows=[0])
    with pytest.raises(ValueError, match="plant must be a system with"):
        dynamics.as_plant(dynamics.make("kuramoto"), osc)
    with pytest.raises(ValueError, match="plant must be a dynamics.Plant"):
        dynamics.as_plant("pendulum", osc)


# ----------------------------------------------------------------------------- controllers in a plant
def _closed_loop_controllers(system: dynamics.ControlSystem) -> dict[str, object]:
    data = system.dataset(40, seed=0)
    return {
        "pid": classical.PID(system, preset="smoke").fit(data),
        "nmpc": classical.NonlinearMPC(system, mode="receding", preset="smoke"),
        "learned-mpc": classical.LearnedMPC(system, preset="smoke").fit(data),
        "linear-mpc": classical.LinearMPC(system, mode="receding"),
        "bc": classical.BehaviourCloning(system, preset="smoke").fit(data),
        "sedc-cl": sedc.from_name("sedc-cl", system, preset="smoke").fit(data),
    }


@pytest.fixture(scope="module")
def loops(osc) -> dict[str, object]:
    return _closed_loop_controllers(osc)


def _realised(name: str, plan: dynamics.Plan) -> np.ndarray:
    return plan.info["y_executed"] if name.startswith("sedc") else plan.y_pred


@pytest.mark.parametrize("name", ["pid", "nmpc", "learned-mpc", "linear-mpc", "bc", "sedc-cl"])
def test_controller_in_a_plant(loops, osc, name) -> None:
    """An unperturbed plant reproduces the nominal plan exactly; in a noisy plant the loop's
    measured states are the re-simulation of its applied controls with the same draws."""
    ctrl = loops[name]
    y0, yf = osc.tasks(3, seed=4)
    nominal = ctrl.plan(y0, yf)
    same = ctrl.plan(y0, yf, plant=dynamics.Plant(osc))
    np.testing.assert_array_equal(same.u, nominal.u)
    plant = _noisy(osc, 3)
    noisy = ctrl.plan(y0, yf, plant=plant)
    assert not np.allclose(noisy.u, nominal.u)
    np.testing.assert_allclose(_realised(name, noisy), plant.simulate(y0, noisy.u), rtol=0, atol=1e-12)


def test_rdm_in_a_plant(osc) -> None:
    rdm = sedc.from_name("rdm", osc, preset="smoke").fit(osc.dataset(40, seed=0))
    y0, yf = osc.tasks(2, seed=4)
    np.testing.assert_array_equal(rdm.plan(y0, yf, plant=dynamics.Plant(osc)).u, rdm.plan(y0, yf).u)
    plant = _noisy(osc, 2)
    p = rdm.plan(y0, yf, plant=plant)
    np.testing.assert_allclose(p.info["y_executed"], plant.simulate(y0, p.u), rtol=0, atol=1e-12)


def test_windowed_nmpc_on_the_optimal_path_reproduces_the_optimum(osc) -> None:
    """Principle of optimality: each window of the open-loop optimum is optimal between its
    end points, so receding solves that end on the optimum's own states apply its controls."""
    y0, yf = osc.tasks(2, seed=5)
    oracle = classical.NonlinearMPC(osc, mode="open-loop").plan(y0, yf)
    windowed = classical.NonlinearMPC(osc, mode="receding", window=5).plan(y0, yf, u_init=oracle.u, y_init=oracle.y_pred,
                                                                           reference=oracle.y_pred)
    np.testing.assert_allclose(windowed.u, oracle.u, rtol=0, atol=1e-6 * np.abs(oracle.u).max())
    assert windowed.info["window"] == 5 and all(windowed.info["success"])


def test_windowed_learned_mpc_follows_its_reference(osc) -> None:
    data = osc.dataset(200, seed=0)
    y0, yf = osc.tasks(2, seed=5)
    oracle = classical.NonlinearMPC(osc, mode="open-loop").plan(y0, yf)
    lmpc = classical.LearnedMPC(osc, preset="smoke", window=5).fit(data)
    p = lmpc.plan(y0, yf, u_init=oracle.u, reference=oracle.y_pred)
    cold = classical.LearnedMPC(osc, preset="smoke").fit(data).plan(y0, yf)
    assert p.info["iterations"][0] > 0
    # tracking the optimal path ends nearer the target than the cold full-horizon solve does
    tl = dynamics.evaluate(osc, y0, yf, p.u)["target_loss"]
    assert tl.mean() < dynamics.evaluate(osc, y0, yf, cold.u)["target_loss"].mean()


def test_window_bad_input(osc) -> None:
    y0, yf = osc.tasks(2, seed=5)
    with pytest.raises(ValueError, match="window must be an int in 1..20"):
        classical.NonlinearMPC(osc, mode="receding", window=0)
    with pytest.raises(ValueError, match="window needs mode='receding'"):
        classical.NonlinearMPC(osc, window=4)
    with pytest.raises(ValueError, match="needs plan\\(..., reference=\\)"):
        classical.NonlinearMPC(osc, mode="receding", window=4).plan(y0, yf)
    with pytest.raises(ValueError, match=r"reference must be a finite state path of shape \(2, 21, 2\)"):
        classical.NonlinearMPC(osc, mode="receding", window=4).plan(y0, yf, reference=np.zeros((2, 20, 2)))
    with pytest.raises(ValueError, match="reference needs window"):
        classical.NonlinearMPC(osc, mode="receding").plan(y0, yf, reference=np.zeros((2, 21, 2)))
    with pytest.raises(ValueError, match="y_init needs u_init"):
        classical.NonlinearMPC(osc, mode="receding").plan(y0, yf, y_init=np.zeros((2, 21, 2)))
    with pytest.raises(ValueError, match="window must be an int"):
        classical.LearnedMPC(osc, window=99)


def test_sedc_mpc_plans_from_the_sedc_plan(loops, osc) -> None:
    y0, yf = osc.tasks(3, seed=6)
    model = loops["sedc-cl"]
    hybrid = SEDCMPC(osc, "true", "auto", preset="smoke", planner=model)
    assert hybrid.window == 5  # ceil(T / 4) of T = 20
    p = hybrid.plan(y0, yf)
    assert p.u.shape == (3, osc.horizon, 1) and p.info["window"] == 5 and len(p.info["iterations"]) == 3
    # the true-model MPC ends on the target whatever the SEDC plan's quality
    assert dynamics.evaluate(osc, y0, yf, p.u)["target_loss"].max() < 1e-12
    with pytest.raises(ValueError, match="model must be one of true, learned"):
        SEDCMPC(osc, "exact")


# ----------------------------------------------------------------------------- the experiment
METHODS = ["sedc", "sedc-cl", "pid", "nmpc", "learned-mpc", "sedc-mpc"]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[dict, object]:
    out = tmp_path_factory.mktemp("robust")
    system = dynamics.make("kuramoto")
    table = robustness.robustness(system, out, "test", preset="smoke", n_tasks=3, train_size=48, methods=METHODS,
                                  noise=(0.0, 0.2), mismatch=(0.2,), impulse=(0.3,), progress=None)
    return table, out


def test_experiment_rows_and_outputs(run) -> None:
    table, out = run
    assert list(table["rows"]) == ["nominal", "noise 0", "noise 0.2", "mismatch +20%", "impulse 0.3"]
    assert json.loads((out / "results.json").read_text())["rows"].keys() == table["rows"].keys()
    md = (out / "results.md").read_text()
    assert "| mismatch +20% |" in md and "Solver iterations per task" in md
    with Image.open(out / "robustness.png") as im:
        axes = json.loads(im.text["Axes"])
    assert [a["xlabel"].split()[0] for a in axes] == ["process", "parameter", "impulse"]
    for row in table["rows"].values():
        for m in METHODS:
            assert row["methods"][m]["status"] == "ok", (m, row["methods"][m]["status"])
    noisy = table["rows"]["noise 0.2"]["methods"]
    assert noisy["sedc-cl"]["target_loss"] != table["rows"]["nominal"]["methods"]["sedc-cl"]["target_loss"]
    # the open-loop plan does not see the plant; its score does
    f = {r: out / "controls" / table["rows"][r]["folder"] / "sedc.npz" for r in ("nominal", "noise 0.2")}
    with np.load(f["nominal"]) as a, np.load(f["noise 0.2"]) as b:
        np.testing.assert_array_equal(a["u"], b["u"])
        assert not np.array_equal(a["y"], b["y"])
    assert "| noise 0.2 | sedc-mpc | nmpc |" in robustness.findings(table, out)


def test_zero_perturbation_reproduces_the_nominal_scores_exactly(run) -> None:
    """The nominal row and the zero-noise row equal `harness.run_method`'s nominal scores."""
    table, out = run
    system = dynamics.make("kuramoto")
    data = system.dataset(48, seed=0)
    y0, yf = system.tasks(3, seed=0)
    trained: dict = {}  # sedc-cl adopts sedc's weights, as in a compare run
    for m in ("sedc", "sedc-cl", "pid", "nmpc", "learned-mpc"):
        ref = harness.run_method(m, system, data, y0, yf, preset="smoke", seed=0, trained=trained)
        for row in ("nominal", "noise 0"):
            with np.load(out / "controls" / table["rows"][row]["folder"] / f"{m}.npz") as z:
                np.testing.assert_array_equal(z["u"], ref.u, err_msg=f"{m} {row}")
                np.testing.assert_array_equal(z["target_loss"], ref.target_loss, err_msg=f"{m} {row}")
                np.testing.assert_array_equal(z["energy"], ref.energy, err_msg=f"{m} {row}")


def test_every_method_meets_the_same_noise(run) -> None:
    """Common random numbers: every method's re-simulated states differ from the noise-free
    interval map by exactly the row's saved draws, and the saved plant repeats the scores."""
    table, out = run
    system = dynamics.make("kuramoto")
    for label in ("noise 0.2", "impulse 0.3", "mismatch +20%"):
        row = table["rows"][label]
        plant = robustness.load_plant(out / "plants" / f"{row['folder']}.npz", "kuramoto")
        again = robustness.make_plant(system, robustness.Perturbation(row["kind"], row["level"]), 3, 0,
                                      (np.array(table["scales"]["step_rms"]), np.array(table["scales"]["state_sd"])))
        for a, b in ((plant.noise, again.noise), (plant.impulse, again.impulse)):
            assert (a is None and b is None) or np.array_equal(a, b)
        kicks = []
        for m in METHODS:
            with np.load(out / "controls" / row["folder"] / f"{m}.npz") as z:
                y0, yf, y, u, tl = z["y0"], z["yf"], z["y"], z["u"], z["target_loss"]
            np.testing.assert_array_equal(plant.simulate(y0, u), y)
            np.testing.assert_array_equal(dynamics.target_loss(y[:, -1], yf), tl)
            kicks.append(np.stack([y[:, t + 1] - plant.system.step(y[:, t], u[:, t]) for t in range(system.horizon)], axis=1))
        for k in kicks[1:]:
            np.testing.assert_allclose(k, kicks[0], rtol=0, atol=1e-12)
        if label == "noise 0.2":
            np.testing.assert_allclose(kicks[0], plant.noise, rtol=0, atol=1e-12)
        if label == "mismatch +20%":
            assert plant.system.params["gamma"] == pytest.approx(1.2) and np.abs(kicks[0]).max() < 1e-12


def test_a_diverging_closed_loop_is_a_status(tmp_path) -> None:
    """An impulse that overflows the cubic oscillator's state: every method gets a status."""
    system = dynamics.make("oscillator_cubic")
    table = robustness.robustness(system, tmp_path, "test", preset="smoke", n_tasks=2, train_size=20,
                                  methods=["pid", "nmpc"], noise=(), mismatch=(0.1,), impulse=(1e200,), progress=None)
    assert list(table["rows"]) == ["nominal", "impulse 1e+200"]  # no mismatch parameters on this card
    for m in ("pid", "nmpc"):
        assert table["rows"]["nominal"]["methods"][m]["status"] == "ok"
        e = table["rows"]["impulse 1e+200"]["methods"][m]
        assert e["status"].startswith("diverged: the plant's states became non-finite for 2 of 2 tasks")
        assert e["target_loss"] is None
    assert table["rows"]["impulse 1e+200"]["methods"]["nmpc"]["task_status"] == {"plant_diverged": 2}


def test_perturbation_and_experiment_bad_input(tmp_path) -> None:
    with pytest.raises(ValueError, match="perturbation kind must be one of nominal, noise, mismatch, impulse"):
        robustness.Perturbation("wind", 0.1)
    with pytest.raises(ValueError, match="noise level must be finite, >= 0"):
        robustness.Perturbation("noise", -0.1)
    with pytest.raises(ValueError, match="mismatch level"):
        robustness.Perturbation("mismatch", -1.0)
    with pytest.raises(ValueError, match="has no mismatch parameters"):
        robustness.plant_system(dynamics.make("swing39"), 0.1)
    with pytest.raises(ValueError, match="robustness runs the methods"):
        robustness.robustness(dynamics.make("kuramoto"), tmp_path, "x", preset="smoke", n_tasks=2, methods=["diffuser"], progress=None)
    with pytest.raises(ValueError, match="n_tasks must be an int >= 2"):
        robustness.robustness(dynamics.make("kuramoto"), tmp_path, "x", preset="smoke", n_tasks=1, progress=None)


def test_cli_robustness(tmp_path, capsys) -> None:
    out = tmp_path / "r"
    args = ["robustness", "--system", "kuramoto", "--preset", "smoke", "--tasks", "2", "--methods", "pid,nmpc",
            "--noise", "0.1", "--mismatch", "-0.2", "--impulse", "", "--out", str(out), "--quiet"]
    assert cli.main(args) == 0
    table = json.loads((out / "results.json").read_text())
    assert list(table["rows"]) == ["nominal", "noise 0.1", "mismatch -20%"]
    assert table["command"].startswith("python -m comparisons robustness --system kuramoto")
    assert table["mismatch_parameters"] == ["gamma"] and table["train_size"] == 64
    pendulum = robustness.plant_system(dynamics.make("pendulum"), -0.2)
    assert (pendulum.params["m"], pendulum.params["mu"], pendulum.params["L"]) == (pytest.approx(0.8), pytest.approx(0.08), 1.0)
    assert cli.main(["robustness", "--noise", "a,b", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "--noise expects comma-separated numbers" in capsys.readouterr().err
    assert cli.main(["robustness", "--impulse=-1", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "impulse level must be finite, >= 0" in capsys.readouterr().err


def test_sedc_mpc_shares_sedc_training_in_either_order(osc) -> None:
    """`harness.run_method` trains SEDC once for ``sedc`` and the ``sedc-mpc`` forms, whichever
    comes first; the learned form fits its forward model on top (`SEDCMPC.fit_rest`)."""
    data = osc.dataset(40, seed=0)
    y0, yf = osc.tasks(2, seed=3)
    results = {}
    for order in (["sedc", "sedc-mpc", "sedc-mpc-learned"], ["sedc-mpc-learned", "sedc", "sedc-mpc"]):
        trained: dict = {}
        for name in order:
            r = harness.run_method(name, osc, data, y0, yf, preset="smoke", trained=trained)
            assert r.ok, r.status
            assert r.info.get("shared_training") == (None if name == order[0] else order[0])
            results.setdefault(name, []).append(r.u)
    for name, (a, b) in results.items():
        np.testing.assert_array_equal(a, b, err_msg=name)
