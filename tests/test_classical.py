"""Known answers for the classical controllers (minimum energy, PID, linear and nonlinear MPC)."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import casadi as ca
import numpy as np
import pytest

import classical
import dynamics
from classical import DataDrivenMinimumEnergy, LearnedMPC, LinearMPC, MinimumEnergy, NonlinearMPC, PID
from classical._common import interrupts_kept


def _random_system(seed: int, n: int = 3, m: int = 2, dt: float = 0.1, horizon: int = 20) -> dynamics.LinearSystem:
    rng = np.random.default_rng(seed)
    A = 0.8 * rng.standard_normal((n, n))  # generically some unstable eigenvalues
    B = rng.standard_normal((n, m))
    return dynamics.LinearSystem(A, B, dt=dt, horizon=horizon)


def _relative_target_loss(system: dynamics.LinearSystem, y0: np.ndarray, yf: np.ndarray, u: np.ndarray) -> np.ndarray:
    Ad, _ = system.discretize()
    d = yf - y0 @ np.linalg.matrix_power(Ad, system.horizon).T
    return dynamics.evaluate(system, y0, yf, u)["target_loss"] / np.mean(d**2, axis=1)


# ---------------------------------------------------------------------------- MinimumEnergy
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_minimum_energy_reaches_target_with_gramian_energy(seed: int) -> None:
    system = _random_system(seed, n=2 + seed % 3, m=1 + seed % 2)
    assert np.max(np.linalg.eigvals(system.A).real) > 0  # every drawn A is unstable
    y0, yf = system.tasks(5, seed=seed)
    plan = MinimumEnergy(system).plan(y0, yf)
    assert np.max(_relative_target_loss(system, y0, yf, plan.u)) <= 1e-14
    J = dynamics.energy(plan.u, system.dt)
    np.testing.assert_allclose(J, plan.info["energy_pred"], rtol=1e-9)
    assert plan.info["status"] == ["ok"] * 5


def test_minimum_energy_rank_deficient_is_least_norm() -> None:
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(8, seed=0)
    plan = MinimumEnergy(system).plan(y0, yf)
    u = plan.u
    assert np.max(np.abs(u[..., 0] - u[..., 1])) <= 1e-10 * np.max(np.abs(u))
    assert np.max(_relative_target_loss(system, y0, yf, u)) <= 1e-14
    np.testing.assert_allclose(dynamics.energy(u, system.dt), plan.info["energy_pred"], rtol=1e-9)
    # any other split of the same u1 + u2 costs more
    other = u.copy()
    other[..., 0] += 0.1
    other[..., 1] -= 0.1
    assert np.all(dynamics.energy(other, system.dt) > dynamics.energy(u, system.dt))


def test_minimum_energy_pseudo_inverse_for_singular_gramian() -> None:
    # the second state is uncontrollable and has no dynamics: W is singular
    system = dynamics.LinearSystem([[0.0, 0.0], [0.0, 0.0]], [[1.0], [0.0]], dt=0.1, horizon=10)
    y0, yf = np.zeros((1, 2)), np.array([[1.0, 1.0]])
    plan = MinimumEnergy(system).plan(y0, yf)
    assert plan.info["gramian_rank"] == 1 and plan.info["status"] == ["unreachable"]
    np.testing.assert_allclose(plan.u, np.full((1, 10, 1), 1.0), rtol=1e-12)  # least norm reaching y1 = 1


def test_controller_settings_are_checked_at_construction() -> None:
    """Unknown modes and terminals, a terminal weight that is not positive and a zero
    tolerance are refused when the controller is built, each ValueError naming what it
    expects; `LearnedMPC.fit` refuses fewer than 3 trajectories (its train/validation/test
    split) before training anything."""
    osc, pendulum = dynamics.make("oscillator"), dynamics.make("pendulum")
    for ctrl, system in ((LinearMPC, osc), (NonlinearMPC, pendulum)):
        with pytest.raises(ValueError, match="mode must be 'open-loop' or 'receding'; got 'bad'"):
            ctrl(system, mode="bad")
        with pytest.raises(ValueError, match="terminal must be 'hard' or 'soft'; got 'loose'"):
            ctrl(system, terminal="loose")
        for weight in (0.0, -1.0, float("nan")):
            with pytest.raises(ValueError, match=f"terminal_weight must be positive; got {weight}"):
                ctrl(system, terminal_weight=weight)
    with pytest.raises(ValueError, match="mode must be 'discrete' or 'continuous'; got 'bad'"):
        MinimumEnergy(osc, mode="bad")
    for tolerance in (0.0, -1e-12):
        with pytest.raises(ValueError, match=f"tolerance must be positive; got {tolerance}"):
            classical.GradientOracle(osc, tolerance=tolerance)
    data = osc.dataset(2, seed=0, cache=False)
    with pytest.raises(ValueError, match=r"LearnedMPC.fit needs at least 3 trajectories \(train/validation/test\); got 2"):
        LearnedMPC(osc, preset="smoke").fit(data)


def test_minimum_energy_refuses_nonlinear_systems() -> None:
    with pytest.raises(ValueError, match="LinearSystem"):
        MinimumEnergy(dynamics.make("pendulum"))


def test_continuous_form_converges_to_discrete_at_second_order() -> None:
    base = _random_system(0, n=3, m=2)  # unstable A
    y0, yf = base.tasks(3, seed=0)
    tf, errors, energies = 2.0, [], []
    for dt in (0.1, 0.05, 0.025, 0.0125):
        system = dynamics.LinearSystem(base.A, base.B, dt=dt, horizon=round(tf / dt))
        ud = MinimumEnergy(system).plan(y0, yf)
        uc = MinimumEnergy(system, mode="continuous").plan(y0, yf)
        errors.append(np.max(np.abs(uc.u - ud.u)) / np.max(np.abs(ud.u)))
        energies.append(np.max(np.abs(uc.info["energy_pred"] / ud.info["energy_pred"] - 1)))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(rates > 1.8), (errors, rates)
    assert errors[-1] < 1e-3
    erates = np.log2(np.array(energies[:-1]) / np.array(energies[1:]))
    assert np.all(erates > 1.8), (energies, erates)


@pytest.mark.parametrize("name", ["oscillator", "rank_deficient"])
def test_data_driven_minimum_energy_matches_model_based_with_enough_data(name: str) -> None:
    system = dynamics.make(name)
    y0, yf = system.tasks(4, seed=0)
    u_star = MinimumEnergy(system).plan(y0, yf).u
    n_min = system.state_dim + system.horizon * system.control_dim
    enough = DataDrivenMinimumEnergy(system).fit(system.dataset(n_min + 5, seed=0)).plan(y0, yf)
    # the data are RK4 simulations, MinimumEnergy is exact ZOH: they differ by ~1e-10
    assert np.linalg.norm(enough.u - u_star) <= 1e-8 * np.linalg.norm(u_star)
    few = DataDrivenMinimumEnergy(system).fit(system.dataset(10, seed=0)).plan(y0, yf)
    score = dynamics.evaluate(system, y0, yf, few.u)
    assert np.all(score["target_loss"] < 1e-20)  # still reaches the target ...
    assert np.all(score["energy"] > dynamics.energy(u_star, system.dt))  # ... at a higher cost
    assert few.info["status"] == ["ok"] * 4


# ---------------------------------------------------------------------------- LinearMPC
@pytest.mark.parametrize("name", ["oscillator", "rank_deficient", "random"])
def test_linear_mpc_hard_terminal_reproduces_minimum_energy(name: str) -> None:
    system = _random_system(5) if name == "random" else dynamics.make(name)
    y0, yf = system.tasks(3, seed=2)
    u_star = MinimumEnergy(system).plan(y0, yf).u
    for mode in ("open-loop", "receding"):
        plan = LinearMPC(system, mode=mode, terminal="hard").plan(y0, yf)
        assert np.linalg.norm(plan.u - u_star) <= 1e-4 * np.linalg.norm(u_star), mode
        assert plan.info["status"] == ["optimal"] * 3


def test_linear_mpc_soft_terminal_tends_to_hard() -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    u_star = MinimumEnergy(system).plan(y0, yf).u
    gaps = []
    for w in (1e2, 1e4, 1e6):
        u = LinearMPC(system, terminal="soft", terminal_weight=w).plan(y0, yf).u
        gaps.append(np.linalg.norm(u - u_star) / np.linalg.norm(u_star))
        assert np.all(dynamics.energy(u, system.dt) <= dynamics.energy(u_star, system.dt) * (1 + 1e-9))
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 1e-4


def test_linear_mpc_receding_relinearizes_nonlinear_plants() -> None:
    system = dynamics.make("kuramoto")
    y0, yf = system.tasks(2, seed=0)
    open_loop = dynamics.evaluate(system, y0, yf, LinearMPC(system).plan(y0, yf).u)["target_loss"]
    plan = LinearMPC(system, mode="receding").plan(y0, yf)
    closed = dynamics.evaluate(system, y0, yf, plan.u)
    np.testing.assert_allclose(plan.y_pred, closed["y"], atol=1e-12)
    assert np.all(closed["target_loss"] < 1e-6) and np.all(closed["target_loss"] < open_loop)


def test_linear_mpc_records_fallback_for_uncontrollable_linearization() -> None:
    """On nonaffine_mimo the linearization at u = 0 has ∂f/∂u = 0, so the model's input map
    (B_d, hence Γ) is 0: the closest reachable terminal is the free response, the least-norm
    control is u = 0 exactly, the status says ``projected``, and y_pred is the affine model's
    free response y_{t+1} = A_d y_t + c_d from y0 (the linear model's prediction, which differs
    from the nonlinear ``simulate(y0, 0)``)."""
    system = dynamics.make("nonaffine_mimo")  # ∂f/∂u = 0 at u = 0
    y0, yf = system.tasks(2, seed=0)
    mpc = LinearMPC(system)
    plan = mpc.plan(y0, yf)
    assert plan.info["status"] == ["projected"] * 2 and np.all(np.isfinite(plan.u))
    assert plan.info["inexact_steps"] == [1, 1]
    np.testing.assert_array_equal(plan.u, np.zeros((2, system.horizon, system.control_dim)))
    for b in range(2):
        Ad, Bd, cd = mpc.model(y0[b])
        np.testing.assert_array_equal(Bd, 0.0)
        free = [y0[b]]
        for _ in range(system.horizon):
            free.append(Ad @ free[-1] + cd)
        np.testing.assert_allclose(plan.y_pred[b], np.array(free), rtol=0, atol=1e-12)
    assert not np.allclose(plan.y_pred, system.simulate(y0, np.zeros_like(plan.u)))


# ---------------------------------------------------------------------------- NonlinearMPC
@pytest.mark.parametrize("name", ["kuramoto", "pendulum", "nonaffine_mimo", "oscillator_cubic", "swing39"])
def test_oracle_reaches_target(name: str) -> None:
    system = dynamics.make(name)
    y0, yf = system.tasks(2, seed=3)
    plan = NonlinearMPC(system, preset="cpu").plan(y0, yf)
    score = dynamics.evaluate(system, y0, yf, plan.u)
    assert np.all(score["target_loss"] <= 1e-8), score["target_loss"]
    assert all(plan.info["success"]) and plan.info["status"] == ["Solve_Succeeded"] * 2
    np.testing.assert_allclose(plan.y_pred, score["y"], atol=1e-7)


def test_oracle_energy_matches_analytic_minimum_on_oscillator() -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(4, seed=0)
    J = dynamics.evaluate(system, y0, yf, NonlinearMPC(system).plan(y0, yf).u)["energy"]
    J_star = MinimumEnergy(system).plan(y0, yf).info["energy_pred"]
    # NMPC optimises the RK4 model, MinimumEnergy the exact ZOH one: they differ by ~1e-11
    assert np.max(np.abs(J / J_star - 1)) <= 1e-3
    assert np.max(np.abs(J / J_star - 1)) <= 1e-8


@pytest.mark.parametrize("name", ["kuramoto", "pendulum", "nonaffine_mimo", "oscillator_cubic", "oscillator"])
def test_receding_nmpc_closed_loop(name: str) -> None:
    system = dynamics.make(name)
    y0, yf = system.tasks(1, seed=4)
    plan = NonlinearMPC(system, mode="receding", preset="smoke").plan(y0, yf)
    score = dynamics.evaluate(system, y0, yf, plan.u)
    np.testing.assert_allclose(plan.y_pred, score["y"], atol=1e-12)  # the realised trajectory
    assert np.all(score["target_loss"] <= 1e-8)
    if name != "nonaffine_mimo":  # non-convex (u1² - u2²): the two may settle in different local optima
        oracle = NonlinearMPC(system).plan(y0, yf)
        np.testing.assert_allclose(score["energy"], dynamics.energy(oracle.u, system.dt), rtol=1e-5)


@pytest.mark.slow
def test_receding_nmpc_closed_loop_swing39() -> None:
    system = dynamics.make("swing39")
    y0, yf = system.tasks(1, seed=4)
    plan = NonlinearMPC(system, mode="receding", preset="smoke").plan(y0, yf)
    assert np.all(dynamics.evaluate(system, y0, yf, plan.u)["target_loss"] <= 1e-8)


def test_nmpc_warm_start_from_a_plan_and_soft_terminal() -> None:
    system = dynamics.make("pendulum")
    y0, yf = system.tasks(2, seed=0)
    cold = NonlinearMPC(system).plan(y0, yf)
    warm = NonlinearMPC(system).plan(y0, yf, u_init=cold.u)
    assert max(warm.info["iterations"]) <= 1 < min(cold.info["iterations"])
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-8)
    soft = NonlinearMPC(system, terminal="soft", terminal_weight=1e2).plan(y0, yf)
    s = dynamics.evaluate(system, y0, yf, soft.u)
    assert np.all(s["energy"] < dynamics.energy(cold.u, system.dt)) and np.all(s["target_loss"] > 1e-10)


def test_nmpc_failed_solve_is_recorded_not_raised() -> None:
    system = dynamics.make("nonaffine_mimo")
    y0, yf = system.tasks(2, seed=0)
    plan = NonlinearMPC(system, max_iter=1).plan(y0, yf)
    assert plan.info["status"] == ["Maximum_Iterations_Exceeded"] * 2
    assert plan.info["success"] == [False, False]
    assert np.all(np.isfinite(plan.u))
    with pytest.raises(ValueError, match="horizon"):
        NonlinearMPC(system).plan(y0, yf, u_init=np.zeros((2, 3, 2)))


@pytest.mark.slow
def test_oracle_runs_on_burgers() -> None:
    system = dynamics.make("burgers")
    y0, yf = system.tasks(1, seed=0)
    plan = NonlinearMPC(system, max_iter=3).plan(y0, yf)
    score = dynamics.evaluate(system, y0, yf, plan.u)
    assert np.all(np.isfinite(plan.u)) and score["target_loss"][0] < np.mean((y0 - yf) ** 2)


# ---------------------------------------------------------------------------- PID
def test_pid_rank_deficient_splits_equally_and_has_no_derivative_kick() -> None:
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(3, seed=0)
    kp, ki, kd = 2.0, 0.5, 1.0
    plan = PID(system, gains=(kp, ki, kd)).fit(system.dataset(10, seed=0)).plan(y0, yf)
    np.testing.assert_allclose(plan.u[..., 0], plan.u[..., 1], rtol=1e-12, atol=1e-15)
    e0 = yf[:, 0] - y0[:, 0]  # position error; derivative on the measurement is 0 at t = 0
    np.testing.assert_allclose(plan.u[:, 0, 0], 0.5 * (kp * e0 + ki * system.dt * e0), rtol=1e-12)


def test_pid_anti_windup_respects_limit_and_recovers() -> None:
    system = dynamics.make("oscillator")
    y0, yf = np.zeros((1, 2)), np.array([[2.0, 0.0]])
    kw = dict(gains=(20.0, 40.0, 8.0), u_limit=1.5)
    plan = PID(system, **kw).plan(y0, yf)
    assert np.max(np.abs(plan.u)) <= 1.5 + 1e-12 and plan.info["status"] == ["saturated"]
    # conditional integration: the integrator stays bounded, so the loop settles instead of
    # overshooting far beyond the target (the windup of an unclamped integrator)
    y = dynamics.evaluate(system, y0, yf, plan.u)["y"]
    assert np.max(y[0, :, 0]) < 2.0 + 0.2


def test_pid_tuning_uses_training_tasks_and_helps() -> None:
    system = dynamics.make("kuramoto")
    data = system.dataset(60, seed=0)
    y0, yf = system.tasks(8, seed=0)
    a = PID(system, preset="smoke", seed=0).fit(data)
    b = PID(system, preset="smoke", seed=0).fit(data)
    assert a.gains == b.gains
    tuned = dynamics.evaluate(system, y0, yf, a.plan(y0, yf).u)["target_loss"].mean()
    idle = dynamics.evaluate(system, y0, yf, np.zeros((8, system.horizon, system.control_dim)))["target_loss"].mean()
    assert tuned < 0.1 * idle
    with pytest.raises(RuntimeError, match="fit"):
        PID(system).plan(y0, yf)


def test_pid_acts_on_positions_for_underactuated_systems() -> None:
    p = PID(dynamics.make("swing39"))
    assert p.order == 2 and list(p.outputs) == list(range(9))
    assert PID(dynamics.make("pendulum")).outputs.tolist() == [0]
    assert PID(dynamics.make("kuramoto")).order == 1


# ---------------------------------------------------------------------------- LearnedMPC
def test_learned_mpc_closed_loop_and_held_out_error() -> None:
    system = dynamics.make("oscillator")
    data = system.dataset(200, seed=0)
    ctrl = LearnedMPC(system, preset="cpu", width=64, epochs=40).fit(data)
    assert 0 < ctrl.one_step_error_rel < 1e-3
    y0, yf = system.tasks(3, seed=0)
    plan = ctrl.plan(y0, yf)
    score = dynamics.evaluate(system, y0, yf, plan.u)
    np.testing.assert_allclose(plan.y_pred, score["y"], atol=1e-12)  # realised in the plant
    assert plan.info["one_step_error"] == ctrl.one_step_error
    assert np.all(score["target_loss"] < 1e-4)
    J_star = MinimumEnergy(system).plan(y0, yf).info["energy_pred"]
    assert np.all(score["energy"] < 1.2 * J_star)


@pytest.mark.parametrize("name", [n for n in dynamics.names() if n != "oscillator"])
def test_learned_mpc_runs_closed_loop_everywhere(name: str) -> None:
    system = dynamics.make(name)
    ctrl = LearnedMPC(system, preset="smoke").fit(system.dataset(30, seed=0))
    y0, yf = system.tasks(1, seed=0)
    plan = ctrl.plan(y0, yf)
    assert np.isfinite(plan.info["one_step_error"]) and np.all(np.isfinite(plan.u))
    if plan.info["status"] == ["ok"]:
        np.testing.assert_allclose(plan.y_pred, system.simulate(y0, plan.u), atol=1e-10)
    else:  # a smoke-sized model may drive a plant with finite escape (oscillator_cubic) away
        assert plan.info["status"] == ["plant_diverged"] and np.isnan(plan.y_pred[0, -1]).all()


def test_registry_builds_documented_modes() -> None:
    osc = dynamics.make("oscillator")
    assert classical.from_name("nmpc", osc).mode == "receding"
    assert classical.from_name("oracle", osc).mode == "open-loop"
    assert classical.from_name("linear-mpc", osc).mode == "receding"
    assert isinstance(classical.from_name("min-energy", osc), MinimumEnergy)


def test_pid_gains_must_be_three_numbers() -> None:
    """``gains=(1, 2)`` is refused at construction (it used to fail later in a matmul)."""
    system = dynamics.make("oscillator")
    with pytest.raises(ValueError, match=r"gains must be \(Kp, Ki, Kd\), three finite numbers >= 0; got \(1, 2\)"):
        PID(system, gains=(1, 2))
    with pytest.raises(ValueError, match=r"got \(1.0, nan, 0.0\)"):
        PID(system, gains=(1.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match=r"u_limit must be a positive number"):
        PID(system, gains=(1.0, 0.0, 0.0), u_limit=0.0)
    assert PID(system, gains=[4, 0, 2]).gains == (4.0, 0.0, 2.0)


def test_pid_fit_refuses_nan_data() -> None:
    system = dynamics.make("oscillator")
    data = system.dataset(6, seed=0, cache=False)
    y = data.y.copy()
    y[4, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"PID.fit: training data must be finite; got NaN or inf values in 1 of 6 trajectories \(first: row 4\)"):
        PID(system).fit(dynamics.Trajectories(y, data.u))


@pytest.mark.parametrize("ctrl", [MinimumEnergy, PID, LinearMPC])
@pytest.mark.parametrize("kind", ["StateSpace", "TransferFunction"])
def test_python_control_models_get_the_fix(ctrl, kind: str) -> None:
    """Given a python-control model directly, a controller says how to wrap it."""
    import control

    model = dynamics.make("oscillator").to_statespace()
    model = model if kind == "StateSpace" else control.tf([1.0], [1.0, 0.5, 1.0])
    with pytest.raises(ValueError, match=rf"{ctrl.__name__} needs a dynamics\.\w+; got a python-control {kind}\. "
                                         r"Wrap it first: dynamics\.LinearSystem\.from_statespace\(sys, dt=\.\.\., horizon=\.\.\.\)"):
        ctrl(model)
    # the fix works: the wrapped model plans
    system = dynamics.LinearSystem.from_statespace(model, dt=0.1, horizon=20)
    y0, yf = system.tasks(2, seed=0)
    assert ctrl(system).fit(system.dataset(8, seed=0, cache=False)).plan(y0, yf).u.shape == (2, 20, system.control_dim)


# ---------------------------------------------------------------------------- interrupts
class _InterruptAt(ca.Callback):
    """IPOPT iteration callback that sends this process SIGINT at iteration ``at``: Python runs
    the handler inside the callback, the way CasADi's own interrupt check does mid-solve."""

    def __init__(self, nlp: dict, at: int = 2) -> None:
        ca.Callback.__init__(self)
        self.sizes = {"x": nlp["x"].numel(), "lam_x": nlp["x"].numel(), "g": nlp["g"].numel(),
                      "lam_g": nlp["g"].numel(), "p": nlp["p"].numel(), "lam_p": nlp["p"].numel(), "f": 1}
        self.at, self.calls = at, 0
        self.construct("interrupt_at", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg: list) -> list:
        self.calls += 1
        if self.calls == self.at:
            os.kill(os.getpid(), signal.SIGINT)
        return [0]


@pytest.fixture
def default_sigint() -> Iterator[None]:
    """Python's own SIGINT handler during the test, also where the tests run with SIGINT
    ignored (in the background of a shell, which Python then leaves ignored); the earlier
    handler is put back after it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _nlpsol_interrupted(monkeypatch: pytest.MonkeyPatch) -> list:
    """Make every `casadi.nlpsol` built from here on send SIGINT at its second iteration."""
    built, nlpsol = [], ca.nlpsol

    def patched(name: str, plugin: str, nlp: dict, opts: dict) -> ca.Function:
        built.append(_InterruptAt(nlp))
        return nlpsol(name, plugin, nlp, {**opts, "iteration_callback": built[-1]})

    monkeypatch.setattr(ca, "nlpsol", patched)
    return built


def test_ipopt_swallows_interrupts_without_the_guard(monkeypatch: pytest.MonkeyPatch, default_sigint: None) -> None:
    """The premise of `interrupts_kept`: IPOPT (through CasADi) catches the KeyboardInterrupt and
    returns an unconverged point as if the solve had ended."""
    built = _nlpsol_interrupted(monkeypatch)
    x = ca.MX.sym("x", 3)
    p = ca.MX.sym("p", 1)
    solver = ca.nlpsol("s", "ipopt", {"x": x, "p": p, "f": ca.sumsqr(x - p) ** 2, "g": x[0] + x[1]},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-14}})
    solver(x0=np.full(3, 5.0), p=1.0, lbg=0.0, ubg=0.0)  # no KeyboardInterrupt escapes
    assert built[0].calls >= 2 and not solver.stats()["success"]


@pytest.mark.parametrize("mode", ["open-loop", "receding"])
def test_nonlinear_mpc_interrupt_stops_the_plan(monkeypatch: pytest.MonkeyPatch, default_sigint: None, mode: str) -> None:
    """Ctrl-C during an IPOPT solve raises KeyboardInterrupt from `plan` (not a plan of the
    unconverged point), and the signal handlers are the ones from before the solve."""
    built = _nlpsol_interrupted(monkeypatch)
    system = dynamics.make("pendulum")
    y0, yf = system.tasks(2, seed=0)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        NonlinearMPC(system, mode=mode, preset="cpu").plan(y0, yf)
    assert built and built[0].calls == 2  # stopped at the interrupt, in the first solve
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_interrupts_kept_raises_the_handlers_own_exception() -> None:
    """The exception the handler raised (e.g. the command line's ``Terminated``) is the one that
    leaves the block, once; a handler that returns keeps the solve going as before."""

    class Stop(KeyboardInterrupt):
        pass

    calls: list[int] = []

    def raising(signum: int, frame: object) -> None:
        calls.append(signum)
        raise Stop("stop")

    def quiet(signum: int, frame: object) -> None:
        calls.append(signum)

    previous = signal.signal(signal.SIGINT, raising)
    try:
        with pytest.raises(Stop, match="stop"):
            with interrupts_kept():
                try:
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(0.5)  # the handler runs here
                except Stop:
                    pass  # a solver that swallows the interrupt
        assert calls == [signal.SIGINT]
        signal.signal(signal.SIGINT, quiet)
        with interrupts_kept():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        assert calls == [signal.SIGINT] * 2 and signal.getsignal(signal.SIGINT) is quiet
    finally:
        signal.signal(signal.SIGINT, previous)


def test_linear_mpc_interrupt_stops_the_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    """OSQP catches SIGINT itself and stops with status ``interrupted`` (cvxpy: a SolverError);
    `LinearMPC` raises KeyboardInterrupt instead of planning a fallback. The solve is made
    endless (tolerance 1e-300) and SIGINT sent 0.3 s into it."""
    osqp = pytest.importorskip("osqp")
    solve, timers = osqp.OSQP.solve, []

    def endless(self: object, *args: object, **kwargs: object) -> object:
        self.update_settings(eps_abs=1e-300, eps_rel=0.0, max_iter=10**9)
        timers.append(threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)))
        timers[-1].start()
        try:
            return solve(self, *args, **kwargs)
        finally:
            timers[-1].cancel()

    monkeypatch.setattr(osqp.OSQP, "solve", endless)
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(1, seed=0)
    with pytest.raises(KeyboardInterrupt, match="OSQP was interrupted"):
        LinearMPC(system).plan(y0, yf)
    assert len(timers) == 1
