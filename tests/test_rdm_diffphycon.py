"""Tests of the diffusion peers `sedc.RDM` and `sedc.DiffPhyCon`: RDM's replanning trigger (the
likelihood of consistent vs inconsistent plans, replans on a nominal vs a disturbed plant),
DiffPhyCon's reweighted noise (its ε formula, and β = 1 giving the plain joint model's samples
exactly), training without the simulator, registration, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import dynamics
import sedc
from comparisons import methods as registry
from sedc.diffphycon import prior_weight_schedule


@pytest.fixture(scope="module")
def osc() -> dynamics.ControlSystem:
    return dynamics.make("oscillator")


@pytest.fixture(scope="module")
def data(osc):
    return osc.dataset(64, seed=0)


@pytest.fixture(scope="module")
def rdm(osc, data) -> sedc.RDM:
    # 300 steps (10x the smoke preset): enough for the likelihood to tell plans apart
    return sedc.RDM(osc, preset="smoke", seed=0, train_steps=300).fit(data)


@pytest.fixture(scope="module")
def dpc_beta1(osc, data) -> sedc.DiffPhyCon:
    return sedc.DiffPhyCon(osc, preset="smoke", seed=0, prior_beta=1.0).fit(data)


def _disturbed(system: dynamics.ControlSystem, offset: np.ndarray) -> dynamics.ControlSystem:
    """A copy of ``system`` whose step adds the constant ``offset`` (a persistent disturbance)."""
    plant = dynamics.make(system.name, **system.params)
    plant.step = lambda y, u: dynamics.ControlSystem.step(plant, y, u) + offset  # type: ignore[method-assign]
    return plant


# ---------------------------------------------------------------------- RDM
def test_rdm_likelihood_steps_follow_the_released_code() -> None:
    s = dynamics.make("oscillator")
    steps = {K: sedc.RDM(s, preset="smoke", diffusion_steps=K).likelihood_steps() for K in (8, 50, 128)}
    assert steps == {8: [0], 50: [1, 2], 128: [2, 3, 5]}  # round(K * {5, 10, 15} / 400)


def test_rdm_likelihood_of_consistent_plan_below_inconsistent(rdm, osc) -> None:
    held_out = osc.dataset(32, seed=5)
    x = rdm._norm_y(torch.as_tensor(held_out.y, dtype=torch.float32))
    prefix = osc.horizon // 2
    bad = x.clone()
    bad[:, :prefix] += 1.0  # measured prefix one standard deviation off the rest of the plan
    ell_good, ell_bad = rdm.likelihood_loss(x, prefix), rdm.likelihood_loss(bad, prefix)
    assert float(ell_bad.mean()) > 1.3 * float(ell_good.mean())  # 1.5-1.8 over seeds 0-4
    assert float((ell_bad > ell_good).float().mean()) >= 0.75
    # deterministic: fixed noises and steps
    assert torch.equal(rdm.likelihood_loss(x, prefix), ell_good)
    cal = rdm.calibration
    assert 0 < cal["threshold_context"] <= cal["threshold_replan"] < np.inf
    assert cal["calibration_size"] == 4 * len(rdm._split(osc.dataset(64, seed=0))[1])


def test_rdm_trigger_fires_on_disturbed_plant_not_on_nominal(rdm, osc) -> None:
    y0, yf = osc.tasks(16, seed=1)
    checks = 16 * (osc.horizon - 2)  # the likelihood is checked after steps t = 0 .. T-3
    nominal = rdm.plan(y0, yf)
    assert nominal.info["replans"].sum() <= 0.05 * checks
    offset = 0.5 * rdm.stats["y_std"].double().numpy()  # half a standard deviation per step
    plant = _disturbed(osc, offset)
    disturbed = rdm.plan(y0, yf, plant=plant)
    r = disturbed.info["replans"]
    assert r.sum() >= max(0.25 * checks, 3 * nominal.info["replans"].sum() + 1)
    assert (r > 0).mean() >= 0.75
    np.testing.assert_array_equal(r, disturbed.info["replans_from_scratch"] + disturbed.info["replans_with_context"])
    assert np.isnan(disturbed.info["likelihood_loss"][:, -2:]).all()  # nothing left to replan at the end
    # the controls were applied in the disturbed plant, one step at a time
    y, u = disturbed.info["y_executed"], disturbed.u
    for t in range(osc.horizon):
        np.testing.assert_allclose(y[:, t + 1], osc.step(y[:, t], u[:, t]) + offset, rtol=0, atol=1e-12)
    assert not np.allclose(y, osc.simulate(y0, u))


def test_rdm_plan_face_and_save_load(rdm, osc, tmp_path) -> None:
    y0, yf = osc.tasks(3, seed=2)
    plan = rdm.plan(y0, yf)
    assert plan.u.shape == (3, osc.horizon, 1) and plan.u.dtype == np.float64
    assert plan.info["status"] == ["ok"] * 3 and plan.info["replans"].shape == (3,)
    np.testing.assert_allclose(plan.info["target_loss"], dynamics.evaluate(osc, y0, yf, plan.u)["target_loss"], rtol=1e-10, atol=1e-14)
    rdm.save(tmp_path / "rdm")
    loaded = sedc.RDM.load(tmp_path / "rdm")
    assert loaded.calibration == rdm.calibration and loaded.rdm == rdm.rdm
    again = loaded.plan(y0, yf)
    assert np.array_equal(again.u, plan.u) and np.array_equal(again.info["replans"], plan.info["replans"])
    with pytest.raises(ValueError, match="expects 'diffphycon'"):
        sedc.DiffPhyCon.load(tmp_path / "rdm")
    with pytest.raises(ValueError, match="plant must be"):
        rdm.plan(y0, yf, plant=dynamics.make("kuramoto"))


def test_rdm_records_a_diverging_plant_as_status(rdm, osc) -> None:
    plant = dynamics.make("oscillator")
    plant.step = lambda y, u: np.where(y[:, :1] > 1.5, np.inf, dynamics.ControlSystem.step(plant, y, u))  # type: ignore[method-assign]
    y0, yf = osc.tasks(2, seed=3)
    y0[0, 0] = 2.0  # task 0 starts where this plant blows up
    y0[1, 0] = -0.5
    plan = rdm.plan(y0, yf, plant=plant)
    assert plan.info["status"][0] == "diverged: the plant state became non-finite at step 1"
    assert np.isfinite(plan.u).all() and np.all(plan.u[0, 1:] == 0.0)  # zero controls after divergence
    assert plan.info["status"][1] == "ok"


# ---------------------------------------------------------------------- DiffPhyCon
def _sig(x):
    """The logistic function σ(x) = 1 / (1 + e^−x), in float64."""
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def _sigmoid_flip(j: np.ndarray) -> np.ndarray:
    """Closed form of beta_j of the released 1000-step sigmoid schedule (start −3, end 3, τ = 1):
    with ᾱ_j = (σ(3) − σ(6 j / 1000 − 3)) / (σ(3) − σ(−3)), beta_j = 1 − ᾱ_{j+1} / ᾱ_j
    = (σ(6 (j + 1) / 1000 − 3) − σ(6 j / 1000 − 3)) / (σ(3) − σ(6 j / 1000 − 3)), clipped at 0.999."""
    a, b = _sig(6.0 * j / 1000 - 3.0), _sig(6.0 * (j + 1) / 1000 - 3.0)
    return np.minimum((b - a) / (_sig(3.0) - a), 0.999)


def test_prior_weight_schedule_is_the_released_sigmoid_flip() -> None:
    """η_k is the released schedule's beta read backwards, η_k = beta_{999 − t} with
    t = round(k · 999 / (K − 1)): at K = 1000, η_{K−1} = beta_0 = (σ(−3 + 0.006) − σ(−3)) /
    (σ(3) − σ(−3)) ≈ 3.0028e-4 and η_0 = beta_999 = 1 clipped to 0.999; at K = 8 the same
    closed form at the rounded fractions of the chain, all in float64 (to round-off: η_1,
    where ᾱ_j is near 0, is the most sensitive)."""
    eta = prior_weight_schedule(1000).numpy()
    assert eta[-1] == pytest.approx(float((_sig(-3 + 0.006) - _sig(-3.0)) / (_sig(3.0) - _sig(-3.0))), rel=1e-10)
    assert eta[0] == 0.999
    np.testing.assert_allclose(eta, _sigmoid_flip(999 - np.arange(1000)), rtol=1e-9)
    t = np.round(np.arange(8) * 999 / 7).astype(int)
    np.testing.assert_allclose(prior_weight_schedule(8).numpy(), _sigmoid_flip(999 - t), rtol=1e-9)
    assert np.all(np.diff(eta) < 0)  # the prior term grows towards the end of sampling
    assert prior_weight_schedule(8).shape == (8,) and torch.equal(prior_weight_schedule(5, "constant"), torch.ones(5, dtype=torch.float64))


def test_diffphycon_reweighted_noise_matches_the_epsilon_formula(dpc_beta1, osc) -> None:
    m = sedc.DiffPhyCon(osc, preset="smoke", seed=0, prior_beta=0.3, prior_schedule="constant")
    m.adopt(dpc_beta1)
    N, K = osc.state_dim, m.schedule.K
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(4, osc.horizon + 1, N + 1, generator=gen)
    k = torch.tensor([0, 2, 5, K - 1])
    cond = torch.randn(4, 2 * N, generator=gen)
    with torch.no_grad():
        got = m._denoise_fn(cond)(x, k)
        ab = m.schedule.alphas_cumprod[k].view(-1, 1, 1)
        eps = lambda x_k, x0: (x_k - ab.sqrt() * x0) / (1 - ab).sqrt()  # noqa: E731
        x0_joint = m.denoiser(x, k, cond)
        e = eps(x, x0_joint)
        e[..., N:] = e[..., N:] - (1 - 0.3) * eps(x[..., N:], m.prior(x[..., N:], k, cond))
        want = (x - (1 - ab).sqrt() * e) / ab.sqrt()
    torch.testing.assert_close(got[..., :N], x0_joint[..., :N], rtol=0, atol=0)  # states: the joint model's
    torch.testing.assert_close(got * ab.sqrt(), want * ab.sqrt(), rtol=1e-5, atol=1e-5)  # float32, large 1/sqrt(abar)


def test_diffphycon_beta_one_is_the_plain_joint_model(dpc_beta1, osc, data) -> None:
    joint = sedc.from_name("diffuser-toolkit", osc, preset="smoke", seed=0).fit(data)
    y0, yf = osc.tasks(5, seed=1)
    a, b = dpc_beta1.plan(y0, yf), joint.plan(y0, yf)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y_pred, b.y_pred)  # same samples, bit for bit
    x_a = dpc_beta1.sample(y0, yf, 1.0, seed=7)
    x_b = joint.sample(y0, yf, 1.0, seed=7)
    assert torch.equal(x_a, x_b)
    reweighted = sedc.DiffPhyCon(osc, preset="smoke", seed=0, prior_beta=0.5).adopt(dpc_beta1)
    assert not np.allclose(reweighted.plan(y0, yf).u, b.u)  # the prior term does act for beta != 1
    assert dpc_beta1.history["prior"]["steps"] == dpc_beta1.config.train_steps


def test_diffphycon_save_load(dpc_beta1, osc, tmp_path) -> None:
    m = sedc.DiffPhyCon(osc, preset="smoke", seed=0, prior_beta=1.5).adopt(dpc_beta1)
    y0, yf = osc.tasks(3, seed=2)
    m.save(tmp_path / "d")
    loaded = sedc.DiffPhyCon.load(tmp_path / "d")
    assert loaded.dpc.prior_beta == 1.5
    assert np.array_equal(loaded.plan(y0, yf).u, m.plan(y0, yf).u)
    with pytest.raises(ValueError, match="expects 'rdm'"):
        sedc.RDM.load(tmp_path / "d")


# ---------------------------------------------------------------------- both
@pytest.mark.parametrize("name", ["rdm", "diffphycon"])
def test_fit_never_touches_the_simulator(name: str, monkeypatch) -> None:
    system = dynamics.make("rank_deficient")
    data = system.dataset(24, seed=0)  # simulated before the simulator is switched off
    y0, yf = system.tasks(2, seed=0)

    def boom(*args, **kwargs):
        raise AssertionError("the simulator was called during fit")

    model = sedc.from_name(name, system, preset="smoke", seed=0, train_steps=5, inverse_steps=5)
    with monkeypatch.context() as mp:
        for attr in ("simulate", "step", "_interval"):
            mp.setattr(system, attr, boom)
        model.fit(data)
    plan = model.plan(y0, yf)  # planning may use the plant (RDM executes in it)
    assert plan.u.shape == (2, system.horizon, system.control_dim) and np.isfinite(plan.u).all()


def test_registered_under_cli_names_with_fixed_settings(osc) -> None:
    assert isinstance(sedc.from_name("rdm", osc, preset="smoke"), sedc.RDM)
    assert isinstance(sedc.from_name("diffphycon", osc, preset="smoke"), sedc.DiffPhyCon)
    assert sedc.names()[-4:] == ["rdm", "rdm-toolkit", "diffphycon", "diffphycon-toolkit"] and set(sedc.METHODS) < set(sedc.names())
    assert isinstance(sedc.from_name("rdm-toolkit", osc, preset="smoke"), sedc.RDM)
    reg = registry.registry()
    assert {"rdm", "diffphycon"} <= set(reg) and reg["rdm"].family == "diffusion"
    assert {"rdm", "diffphycon"} <= set(registry.resolve("all", osc))
    assert isinstance(registry.build("diffphycon", osc, preset="smoke"), sedc.DiffPhyCon)
    with pytest.raises(ValueError, match="RDM fixes dsd=True"):
        sedc.RDM(osc, preset="smoke", dsd=False)
    with pytest.raises(ValueError, match="fixes .*gsf_rounds=0"):
        sedc.DiffPhyCon(osc, preset="smoke", gsf_rounds=2)
    with pytest.raises(ValueError, match="prior_schedule"):
        sedc.DiffPhyCon(osc, preset="smoke", prior_schedule="linear")
    with pytest.raises(ValueError, match="context_quantile"):
        sedc.RDM(osc, preset="smoke", context_quantile=0.999, replan_quantile=0.99)
    with pytest.raises(ValueError, match="unknown RDM field.*replan_threshold; valid fields: likelihood_levels"):
        sedc.RDM(osc, preset="smoke", replan_threshold=0.1)
    with pytest.raises(ValueError, match="trained model"):
        sedc.RDM(osc, preset="smoke").plan(*osc.tasks(1))
    # the harness shares training only between equal keys: never a peer with a plain SEDC model
    keys = {n: sedc.from_name(n, osc, preset="smoke").training_key() for n in ("rdm", "decision-diffuser", "diffphycon", "diffuser")}
    assert len(set(keys.values())) == 4
    beta = sedc.from_name("diffphycon", osc, preset="smoke", prior_beta=0.2)
    assert beta.training_key() == keys["diffphycon"]  # beta only changes sampling
