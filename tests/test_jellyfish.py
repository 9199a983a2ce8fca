"""The jellyfish card (dynamics.jellyfish): solver checks, the observation contract, data.

Everything runs on the coarse grid n = 64 (two solver cells per observed cell, so that a full
state, 12 289 numbers, is not the shape of an observation, 3 073) with short horizons, so the
whole file takes seconds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import dynamics
from dynamics import Jellyfish, Trajectories


def small(**kw: object) -> Jellyfish:
    base = {"n": 64, "horizon": 4, "warmup": 2, "substeps": 5}
    base.update(kw)
    return dynamics.make("jellyfish", **base)


@pytest.fixture(scope="module")
def system() -> Jellyfish:
    return small()


@pytest.fixture(scope="module")
def runs(system: Jellyfish) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return system.simulate_curves(*system.curves([1, 2, 3]))


def test_card_sizes_and_registry() -> None:
    s = dynamics.make("jellyfish")
    assert (s.n, s.state_dim, s.observation_dim, s.control_dim, s.horizon) == (128, 3 * 128**2 + 1, 3073, 1, 20)
    assert "jellyfish" in dynamics.names(observed=True) and "jellyfish" not in dynamics.names()
    assert dynamics.parameters("jellyfish")["n"] == 128
    with pytest.raises(ValueError, match="unknown parameter"):
        dynamics.make("jellyfish", reynolds=100)
    with pytest.raises(ValueError, match="multiple of 32"):
        dynamics.make("jellyfish", n=48)
    with pytest.raises(ValueError, match="theta_min"):
        dynamics.make("jellyfish", theta_min=1.2, theta_max=1.1)
    # the gradient reference is a method of the command line, named, never in "all"
    from comparisons import methods as registry

    assert registry.lookup("gradient-oracle").family == "reference"
    assert "gradient-oracle" not in registry.resolve("all", dynamics.make("oscillator"))
    assert registry.resolve("gradient-oracle", s) == ["gradient-oracle"]
    assert registry.build("gradient-oracle", s, preset="smoke").iterations == registry.GRADIENT_ORACLE_ITERATIONS["smoke"]
    # every other system observes its state
    k = dynamics.make("kuramoto")
    y = np.ones((2, 8))
    assert k.observation_dim == k.state_dim and k.observe(y) is y


def test_projected_field_is_divergence_free(system: Jellyfish, runs: tuple[np.ndarray, ...]) -> None:
    x0 = torch.as_tensor(runs[0])
    grid, _, _ = system._solver(torch.float64, torch.device("cpu"))
    u, v, _, _ = system._unpack(x0)
    assert float(u.abs().max()) > 1e-3  # the wings have set the fluid moving
    div = grid.divergence(u, v).abs().max() * grid.dx  # per cell, against the velocity scale
    assert float(div / u.abs().max()) <= 1e-6


def test_body_at_rest_in_uniform_flow_is_steady_and_symmetric() -> None:
    s = small(inflow=0.5, horizon=6)
    y0 = s.rest([0.6])
    y = s.simulate(y0, np.zeros((1, 6, 1)))
    u, v, p, th = (a.numpy() for a in s._unpack(torch.as_tensor(y[:, -1])))
    assert th[0] == 0.6
    # mirror symmetry about the body's axis y = 0.5: u even, v odd (cell centres mirror exactly)
    assert np.abs(u - u[:, ::-1]).max() <= 1e-8 * np.abs(u).max()
    assert np.abs(v + v[:, ::-1]).max() <= 1e-8 * np.abs(u).max()
    # steady: the last intervals change the field little compared with the first
    first = np.abs(y[:, 1] - y[:, 0]).max()
    last = np.abs(y[:, -1] - y[:, -2]).max()
    assert last < 0.25 * first
    assert u.min() < 0.5 * s.inflow  # the body slows the stream behind and in it


def test_batch_of_one_equals_its_row(system: Jellyfish, runs: tuple[np.ndarray, ...]) -> None:
    x0, _, u = runs
    both = system.simulate_observed(x0, u)
    one = system.simulate_observed(x0[1:2], u[1:2])
    np.testing.assert_allclose(one[0], both[1], rtol=0, atol=1e-12)
    # and the data's own observations are the re-simulation's
    np.testing.assert_allclose(both, runs[1], rtol=0, atol=1e-12)
    ev = dynamics.evaluate(system, x0, runs[1][:, -1], u)
    assert ev["y"].shape == (3, 5, 3073) and np.all(ev["target_loss"] <= 1e-20)


def test_simulate_full_states_observe_and_step_agree(system: Jellyfish, runs: tuple[np.ndarray, ...]) -> None:
    x0, obs, u = runs
    full = system.simulate(x0, u)
    assert full.shape == (3, 5, system.state_dim)
    np.testing.assert_allclose(system.observe(full), obs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(system.step(x0, u[:, 0]), full[:, 1], rtol=0, atol=1e-12)
    # torch in, torch out, differentiable in the controls
    ut = torch.as_tensor(u).clone().requires_grad_(True)
    yt = system.simulate_observed(torch.as_tensor(x0), ut)
    yt[:, -1, :-1].square().sum().backward()
    assert ut.grad is not None and torch.isfinite(ut.grad).all() and float(ut.grad.abs().max()) > 0


def test_theta_follows_the_rate_and_stops_at_the_bounds(system: Jellyfish) -> None:
    y0 = system.rest([0.5, 0.5])
    u = np.array([[[2.0]] * 4, [[-1.0]] * 4])  # 4 intervals of 0.05: +0.4 rad and −0.2 rad
    th = system.simulate(y0, u)[:, :, -1]
    np.testing.assert_allclose(th[0], [0.5, 0.6, 0.7, 0.8, 0.9], atol=1e-12)
    np.testing.assert_allclose(th[1], [0.5, 0.45, 0.4, 0.35, 0.3], atol=1e-12)
    stop = system.simulate(system.rest([1.05]), np.full((1, 4, 1), 3.0))[0, :, -1]
    np.testing.assert_allclose(stop, [1.05, 1.1, 1.1, 1.1, 1.1], atol=1e-12)
    assert system.energy(u).tolist() == pytest.approx([0.05 * 4 * 4.0, 0.05 * 4 * 1.0])


def test_curves_stay_within_bounds_and_their_rates_integrate(system: Jellyfish) -> None:
    theta, rates = system.curves(list(range(200)))
    assert theta.min() >= system.theta_min and theta.max() <= system.theta_max
    np.testing.assert_allclose(theta[:, 0:1] + np.cumsum(rates[..., 0], axis=1) * system.dt, theta[:, 1:], atol=1e-12)
    assert np.ptp(theta, axis=1).min() > 0.01  # every curve moves


def test_dataset_and_tasks_same_seed_same_data(system: Jellyfish, tmp_path: pytest.TempPathFactory,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SEDC_CACHE_DIR", str(tmp_path))
    a = system.dataset(3, seed=4, workers=1)
    assert isinstance(a, Trajectories) and a.y.dtype == np.float32 and isinstance(a.y, np.memmap)
    assert a.y.shape == (3, 5, 3073) and a.u.shape == (3, 4, 1) and a.x0.shape == (3, system.state_dim)
    b = system.dataset(3, seed=4, cache=False, workers=2)  # other processes, no cache: the same draws
    np.testing.assert_array_equal(np.asarray(a.y), b.y)
    np.testing.assert_array_equal(np.asarray(a.x0), b.x0)
    c = system.dataset(3, seed=5, cache=False, workers=1)
    assert not np.allclose(np.asarray(a.u), c.u)
    y0, yf = system.tasks(2, seed=4, workers=1)
    assert y0.shape == (2, system.state_dim) and yf.shape == (2, 3073)
    assert not np.allclose(y0[:, -1], np.asarray(a.x0)[:2, -1])  # the task stream is not the data stream
    # the data re-simulate from their full starts (float32 storage: to its precision)
    obs = system.simulate_observed(np.asarray(a.x0, dtype=np.float64), np.asarray(a.u, dtype=np.float64))
    np.testing.assert_allclose(obs, np.asarray(a.y), atol=1e-4 * np.abs(obs).max())
    sub = a[[0, 2]]
    assert sub.x0.shape == (2, system.state_dim) and np.array_equal(sub.x0, np.asarray(a.x0)[[0, 2]])
    # a smaller set of the same stream is the larger cached one's first rows: sliced, not simulated
    two = system.dataset(2, seed=4, workers=1)
    assert isinstance(two.y, np.memmap) and len(two) == 2
    np.testing.assert_array_equal(np.asarray(two.x0), np.asarray(a.x0)[:2])
    np.testing.assert_array_equal(np.asarray(two.u), system.dataset(2, seed=4, cache=False, workers=1).u)


def test_thrust_is_finite_and_the_flapping_pushes(system: Jellyfish) -> None:
    s = small(horizon=8)
    theta, rates = s.curves([0])
    y0 = s.rest(theta[:, 0])
    f = s.thrust(y0, rates[:, :8])
    assert f.shape == (1, 8) and np.isfinite(f).all() and np.abs(f).max() > 0


def test_bad_input_names_what_was_expected(system: Jellyfish, runs: tuple[np.ndarray, ...]) -> None:
    x0, obs, u = runs
    with pytest.raises(ValueError, match=r"shape \(B, 3073\)"):
        dynamics.evaluate(system, x0, obs[:, -1, :-1], u)
    with pytest.raises(ValueError, match=r"shape \(B, 3073\)"):
        dynamics.evaluate(system, x0, x0, u)  # a full state is not an observation
    with pytest.raises(ValueError, match=r"shape \(B, 3073\)"):
        system.check_observations(obs[:, -1, None])
    with pytest.raises(ValueError, match=rf"y0 must have shape \(B, {system.state_dim}\)"):
        system.simulate(obs[:, 0], u)  # an observation is not a full state
    bad = x0.copy()
    bad[0, -1] = 1.3
    with pytest.raises(ValueError, match=r"θ must lie in \[0.2, 1.1\]"):
        system.simulate(bad, u)
    with pytest.raises(ValueError, match=r"θ must lie"):
        system.rest([0.1])
    with pytest.raises(ValueError, match=r"u must have shape \(B, T, 1\)"):
        system.simulate(x0, u[..., 0])
    with pytest.raises(ValueError, match=r"u must have shape \(3, 1\)"):
        system.step(x0, u[:, 0, 0])
    with pytest.raises(ValueError, match="observe needs full states"):
        system.observe(obs)
    with pytest.raises(NotImplementedError, match="CasADi"):
        system.casadi_step()
    with pytest.raises(NotImplementedError, match="not an ODE"):
        system.rhs(x0, u[:, 0], None)
    with pytest.raises(NotImplementedError, match="whole trajectories"):
        system._sample_initial(np.random.default_rng(0), 1)
    with pytest.raises(NotImplementedError, match="whole trajectories"):
        system._sample_controls(np.random.default_rng(0), 1)


# ------------------------------------------------------------------ the gradient reference
def test_gradient_oracle_reaches_the_closed_form_on_a_linear_system() -> None:
    """On the linear oscillator the objective (1/N)‖Γu − d‖² + w dt‖u‖² is a strongly convex
    quadratic with the closed-form minimiser u* = (ΓᵀΓ/N + w dt I)⁻¹ Γᵀ d / N (Γ from the exact
    zero-order-hold discretization; the simulator is RK4, 1e-10 away)."""
    from classical import GradientOracle

    s = dynamics.make("oscillator")
    Ad, Bd = s.discretize()
    T, N, M = s.horizon, s.state_dim, s.control_dim
    Gamma = np.concatenate([np.linalg.matrix_power(Ad, T - 1 - t) @ Bd for t in range(T)], axis=1)  # (N, T·M)
    y0, yf = s.tasks(2, seed=3)
    w = 0.01
    ctrl = GradientOracle(s, energy_weight=w, iterations=100)
    plan = ctrl.plan(y0, yf)
    for b in range(2):
        d = yf[b] - np.linalg.matrix_power(Ad, T) @ y0[b]
        u_star = np.linalg.solve(Gamma.T @ Gamma / N + w * s.dt * np.eye(T * M), Gamma.T @ d / N)
        np.testing.assert_allclose(plan.u[b].reshape(-1), u_star, atol=1e-6 * np.abs(u_star).max())
    assert plan.info["status"] == ["ok", "ok"] and all(e <= 125 for e in plan.info["evaluations"])
    ev = dynamics.evaluate(s, y0, yf, plan.u)
    np.testing.assert_allclose(ev["target_loss"], plan.info["target_loss"], rtol=1e-12)
    # without the energy term it drives the target loss to (nearly) zero
    free = GradientOracle(s, iterations=100).plan(y0, yf)
    assert free.info["target_loss"].max() < 1e-10
    with pytest.raises(ValueError, match="energy_weight"):
        GradientOracle(s, energy_weight=-1.0)
    with pytest.raises(ValueError, match="yf has batch size"):
        ctrl.plan(y0, yf[:1])


def test_gradient_oracle_recovers_the_controls_of_a_reachable_target(system: Jellyfish, runs: tuple[np.ndarray, ...]) -> None:
    """The end of a data trajectory is reachable from its start (by its own controls): from
    u = 0, ten L-BFGS iterations through the solver find controls that reach it."""
    from classical import GradientOracle

    x0, obs, u = runs
    ctrl = GradientOracle(system, iterations=10).fit(Trajectories(obs, u, x0=x0))
    plan = ctrl.plan(x0[:1], obs[:1, -1])
    first = plan.info["objective"][0][0]
    assert plan.info["target_loss"][0] < 1e-4 * first
    np.testing.assert_allclose(plan.u[0], u[0], atol=0.05)
    ev = dynamics.evaluate(system, x0[:1], obs[:1, -1], plan.u)
    np.testing.assert_allclose(ev["target_loss"], plan.info["target_loss"], rtol=1e-9)


# ------------------------------------------------------------------ learned methods on observations
@pytest.fixture(scope="module")
def tiny_data(system: Jellyfish) -> Trajectories:
    x0, obs, u = system.simulate_curves(*system.curves(list(range(100, 124))))
    return Trajectories(obs, u, x0=x0)


@pytest.mark.slow  # 8-17 s each; the default suite keeps the closed-loop test below
@pytest.mark.parametrize("name", ["sedc", "sedc-paper", "decision-diffuser", "adaptdiffuser", "diffphycon"])
def test_diffusion_methods_train_and_plan_on_observations(name: str, system: Jellyfish, tiny_data: Trajectories,
                                                          runs: tuple[np.ndarray, ...]) -> None:
    """Each diffusion method fits the observed data and plans from full starts to observed
    targets; every plan re-simulates in the solver, and GSF (or self-evolution) simulates its
    own plans from the data's full starts."""
    import sedc

    # the published forms size their U-Net by D (capped at sedc.config.SIZE_CAP = 256 channels):
    # minutes at this size, so the test builds every method at the smoke preset's width
    model = sedc.from_name(name, system, preset="smoke", seed=0, quiet=True, unet_base=8, cond_embedding=8).fit(tiny_data)
    assert model.N == system.observation_dim
    x0, obs, _ = runs
    plan = model.plan(x0, obs[:, -1])
    assert plan.u.shape == (3, system.horizon, 1) and np.isfinite(plan.u).all()
    assert plan.y_pred is None or plan.y_pred.shape[-1] == system.observation_dim
    ev = dynamics.evaluate(system, x0, obs[:, -1], plan.u)
    assert np.isfinite(ev["target_loss"]).all()
    if getattr(model.config, "gsf_rounds", 0) and model.history["gsf"]:
        assert model.simulated_trajectories > 0


def test_paper_sizes_are_capped_on_the_jellyfish(system: Jellyfish) -> None:
    import sedc
    from sedc.config import SIZE_CAP, resolve_size

    assert resolve_size("D", 3073, 3073) == SIZE_CAP == 256 and resolve_size("N", 128, 256) == 128
    assert resolve_size("D", 128, 256) == 256  # burgers under joint diffusion keeps the published width
    model = sedc.from_name("sedc-paper", dynamics.make("kuramoto"), preset="smoke")
    assert model.unet_base == 8  # D = N = 8 on kuramoto: the published {1, 2, 4} × D


def test_sedc_closed_loop_observes_the_measured_flow(system: Jellyfish, tiny_data: Trajectories,
                                                     runs: tuple[np.ndarray, ...]) -> None:
    import sedc

    model = sedc.from_name("sedc-cl", system, preset="smoke", seed=0, quiet=True).fit(tiny_data)
    assert model.inverse_kind == "frame-conv"
    # 3 073 observed channels: no dense transition constraints are estimated, none applied
    assert not model.actuation.dense and model.constraints() is None and model.input_rank == 1
    x0, obs, _ = runs
    plan = model.plan(x0, obs[:, -1])
    assert plan.info["y_executed"].shape == (3, system.horizon + 1, system.state_dim)  # the full measured states
    ev = dynamics.evaluate(system, x0, obs[:, -1], plan.u)
    np.testing.assert_allclose(ev["target_loss"], plan.info["target_loss"], rtol=1e-9)
    np.testing.assert_allclose(ev["y"], system.observe(plan.info["y_executed"]), atol=1e-12)


def test_classical_methods_say_why_they_do_not_apply(system: Jellyfish) -> None:
    import classical

    for name in classical.METHODS:
        reason = classical.why_not(name, system)
        assert reason is not None and "observation of 3073 components" in reason
    with pytest.raises(ValueError, match="needs the state"):
        classical.from_name("pid", system)


def test_vorticity_and_body_mask(system: Jellyfish) -> None:
    """ω of a solid-body rotation u = −Ω(y − ½), v = Ω(x − ½) (its periodic part: one Fourier
    mode) is the spectral derivative's; the body mask is 1 at a wing's centre, 0 far off."""
    n = system.n
    x = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(x, x)  # rows y, columns x
    u, v = -np.sin(2 * np.pi * Y), np.sin(2 * np.pi * X)
    state = np.concatenate([u.ravel(), v.ravel(), np.zeros(n * n), [0.6]])
    w = system.vorticity(state[None])[0]
    np.testing.assert_allclose(w, 2 * np.pi * (np.cos(2 * np.pi * X) + np.cos(2 * np.pi * Y)), atol=1e-9)
    chi = system.body(np.array([0.6, 0.3]))
    assert chi.shape == (2, n, n) and chi.max() > 0.9 and chi.min() < 1e-6  # a wing is 2 cells thick at n = 64
    xh, yh = system.hinge
    cx, cy = xh + 0.5 * system.length * np.cos(0.6), yh + 0.5 * system.length * np.sin(0.6)
    assert chi[0, int(cy * n), int(cx * n)] > 0.5 and chi[0, int(0.9 * n), int(0.05 * n)] < 1e-6
    with pytest.raises(ValueError, match="θ must lie"):
        system.vorticity(np.concatenate([state[:-1], [2.0]])[None])


def test_jellyfish_experiment_end_to_end(tmp_path: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """The report's jellyfish unit on a tiny card: rows at 100 % and 20 % of the data and the
    gradient reference on the first task; every method's saved controls re-simulate to its
    scores; the shared full starts sit once beside the controls; the flow figure is drawn."""
    import json

    from comparisons import experiments, report
    from comparisons.harness import load_controls

    monkeypatch.setenv("SEDC_CACHE_DIR", str(tmp_path / "cache"))
    s = small(horizon=3, warmup=1, substeps=2)
    out = tmp_path / "jf"
    table = experiments.jellyfish(s, out, "test", preset="smoke", n_tasks=2, methods=["sedc"], small_methods=["sedc"],
                                  reference_tasks=1, train_size=10, progress=None)
    assert list(table["rows"]) == ["100%", "20%", "reference"]
    assert [table["rows"][r]["train_size"] for r in table["rows"]] == [10, 2, 10]
    for label, method in (("100%", "sedc"), ("20%", "sedc"), ("reference", "gradient-oracle")):
        assert table["rows"][label]["methods"][method]["status"] == "ok"
        saved = load_controls(out / label / "controls" / f"{method}.npz")
        assert saved["y0"].shape[1] == s.state_dim and saved["yf"].shape[1] == s.observation_dim
        with np.load(out / label / "controls" / f"{method}.npz") as raw:
            assert "y0" not in raw.files and raw["y_final"].shape == saved["yf"].shape
        ev = dynamics.evaluate(s, saved["y0"], saved["yf"], saved["u"])
        np.testing.assert_allclose(ev["target_loss"], saved["target_loss"], rtol=1e-9)
        np.testing.assert_allclose(ev["y"][:, -1], saved["y_final"], atol=1e-12)
    assert len(load_controls(out / "reference" / "controls" / "gradient-oracle.npz")["y0"]) == 1
    axes = json.loads(__import__("PIL.Image", fromlist=["Image"]).open(out / "flow.png").text["Axes"])
    assert axes[0]["title"].startswith("ω at t = 0.00") and axes[-1]["title"].startswith("observed ω, target")
    text = report._jellyfish_render(table) + report._jellyfish_findings(table, out)
    assert "zero control" in text and "gradient-oracle" in text and "20 % ÷ at 100 %" in text
    with pytest.raises(ValueError, match="needs a dynamics.Jellyfish"):
        experiments.jellyfish(dynamics.make("kuramoto"), out, "test", preset="smoke")
