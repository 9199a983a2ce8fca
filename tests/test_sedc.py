"""Tests of `sedc`: U-Net shapes, DMD's modes, the sampler, guidance, GSF, save/load,
determinism, input validation and every method name on the smoke preset."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json

import numpy as np
import pytest
import torch

import dynamics
import sedc
from sedc.config import SEDCConfig
from sedc.diffusion import Schedule, p_sample_loop


@pytest.fixture(scope="module")
def lin() -> dynamics.ControlSystem:
    return dynamics.make("rank_deficient")


@pytest.fixture(scope="module")
def data(lin):
    return lin.dataset(48, seed=0)


@pytest.fixture(scope="module")
def tasks(lin):
    return lin.tasks(6, seed=0)


@pytest.fixture(scope="module")
def model(lin, data) -> sedc.SEDC:
    return sedc.SEDC(lin, preset="smoke", seed=0).fit(data)


# ---------------------------------------------------------------------- networks
@pytest.mark.parametrize("L", [10, 11, 15, 16, 32, 129])
@pytest.mark.parametrize("cond_dim", [0, 6])
def test_unet_output_shape_any_horizon(L: int, cond_dim: int) -> None:
    net = sedc.TemporalUNet(3, 5, base=8, kernel=5, cond_dim=cond_dim)
    x = torch.randn(2, L, 3)
    out = net(x, torch.tensor([0, 7]), torch.randn(2, cond_dim) if cond_dim else None)
    assert out.shape == (2, L, 5)
    assert torch.isfinite(out).all()


def test_unet_output_does_not_depend_on_padding_content() -> None:
    # cropping back must return the first L steps of the padded computation, not a shifted window
    torch.manual_seed(0)
    net = sedc.TemporalUNet(2, 2, base=8)
    x = torch.randn(1, 11, 2)
    a = net(x, torch.tensor([3]))
    b = net(torch.cat([x, torch.zeros(1, 1, 2)], dim=1), torch.tensor([3]))[:, :11]
    torch.testing.assert_close(a, b)


def test_o1_exactly_linear_and_o2_quadratic_in_yc() -> None:
    torch.manual_seed(0)
    net = sedc.DMDDenoiser(channels=3, state_dim=2, width=4, base=8, kernel=5).double()
    x, k = torch.randn(2, 12, 3, dtype=torch.float64), torch.tensor([5, 1])
    y1, y2 = torch.randn(2, 4, dtype=torch.float64), torch.randn(2, 4, dtype=torch.float64)
    a, b = 0.7, -2.3
    O1_mix, O2_mix = net.modes(x, k, a * y1 + b * y2)
    O1_1, O2_1 = net.modes(x, k, y1)
    O1_2, _ = net.modes(x, k, y2)
    torch.testing.assert_close(O1_mix, a * O1_1 + b * O1_2, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(net.modes(x, k, 3.0 * y1)[1], 9.0 * O2_1, rtol=1e-12, atol=1e-12)
    assert O1_1.abs().max() > 0 and O2_1.abs().max() > 0
    cond = torch.randn(2, 4, dtype=torch.float64)
    torch.testing.assert_close(net(x, k, cond), sum(net.modes(x, k, net.f_c(cond))))


@pytest.mark.parametrize("D, N, c", [(3, 2, 4), (16, 16, 2), (5, 3, 1)])
def test_o2_folded_is_the_contraction_of_unet2s_output(D: int, N: int, c: int) -> None:
    """O2 as `DMDDenoiser.modes` folds it through UNet2's last 1 × 1 convolution equals the module
    docstring's ``y_cᵀ · reshape(C2)[b, t, d] · y_c`` with UNet2's whole output C2, and
    `TemporalUNet.last_features` followed by that convolution is the network's output."""
    torch.manual_seed(0)
    net = sedc.DMDDenoiser(channels=D, state_dim=N, width=c, base=8, kernel=5).double()
    x, k, y = torch.randn(3, 11, D, dtype=torch.float64), torch.tensor([0, 4, 7]), torch.randn(3, c, dtype=torch.float64)
    C1 = net.unet1(x, k)
    C2 = net.unet2(torch.cat([x, C1], dim=-1), k).reshape(3, 11, D, c, c)
    torch.testing.assert_close(net.modes(x, k, y)[1], torch.einsum("bi,bldij,bj->bld", y, C2, y), rtol=1e-12, atol=1e-12)
    h = net.unet2.last_features(torch.cat([x, C1], dim=-1), k)
    last = net.unet2.final[1]
    torch.testing.assert_close(h @ last.weight[:, :, 0].t() + last.bias, C2.reshape(3, 11, -1), rtol=1e-12, atol=1e-12)


def test_linear_only_returns_o1() -> None:
    torch.manual_seed(0)
    net = sedc.DMDDenoiser(channels=2, state_dim=2, width=3, base=8, kernel=5, linear_only=True).double()
    assert net.unet2 is None
    x, k, cond = torch.randn(2, 10, 2, dtype=torch.float64), torch.tensor([0, 3]), torch.randn(2, 4, dtype=torch.float64)
    out = net(x, k, cond)
    torch.testing.assert_close(net(x, k, -2.0 * cond), -2.0 * out)  # exactly linear in [y0, yf]


def test_dmd_width_bounds_o2_for_large_state() -> None:
    assert sedc.dmd_width(8, 8) == 8
    c = sedc.dmd_width(128, 128)
    assert 128 * c * c <= 1024 and c >= 1
    assert sedc.dmd_width(2, 2) == 4
    assert sedc.dmd_width(128, 128, requested=3) == 3
    # the paper's condition embedding of width N, bounded the same way
    assert sedc.dmd_width(2, 2, requested="N") == 2 and sedc.dmd_width(8, 8, requested="N") == 8
    assert sedc.dmd_width(18, 18, requested="N") == 7 and sedc.dmd_width(128, 128, requested="N", o2_budget=8192) == 8


@pytest.mark.parametrize("activation", ["relu", "silu"])
def test_inverse_model_is_autoregressive(activation: str) -> None:
    torch.manual_seed(0)
    inv = sedc.InverseDynamics(feature_dim=5, control_dim=4, hidden=16, layers=2, activation=activation)
    with torch.no_grad():  # the residual layers start at zero; give them weights to test the masks
        for p in (inv.head.weight, inv.ar2.weight, inv.ar2.bias):
            p.normal_()
    f = torch.randn(3, 5)
    u = torch.randn(3, 4, requires_grad=True)
    out = inv.teacher_forced(f, u)
    for m in range(4):
        g = torch.autograd.grad(out[:, m].sum(), u, retain_graph=True)[0]
        assert torch.all(g[:, m:] == 0), f"output {m} sees u_j with j >= {m}"
    g_last = torch.autograd.grad(out[:, 3].sum(), u)[0]
    assert g_last[:, :3].abs().sum() > 0
    # inference fills components in order: equals teacher forcing on its own output
    u_inf = inv(f)
    torch.testing.assert_close(inv.teacher_forced(f, u_inf), u_inf)


def test_inverse_model_silu_units_cannot_die() -> None:
    """A trunk layer whose every unit is negative on every input: under ReLU no gradient reaches
    it (its units stay dead, and the network is its linear part for good); under SiLU one does."""
    f, u = torch.randn(64, 5, generator=torch.Generator().manual_seed(1)), torch.zeros(64, 2)
    for activation, dead in (("relu", True), ("silu", False)):
        torch.manual_seed(0)
        inv = sedc.InverseDynamics(feature_dim=5, control_dim=2, hidden=8, layers=2, activation=activation)
        with torch.no_grad():
            inv.trunk[2].bias.fill_(-5.0)
            inv.head.weight.normal_()
        ((inv.teacher_forced(f, u) - 1.0) ** 2).mean().backward()
        assert bool(inv.trunk[2].weight.grad.abs().sum() == 0) is dead, activation
    with pytest.raises(ValueError, match="activation must be one of relu, silu"):
        sedc.InverseDynamics(feature_dim=5, control_dim=2, activation="tanh")


def test_field_inverse_model_is_translation_equivariant() -> None:
    """The convolutional inverse model applies one stencil at every grid point: shifting a
    transition that is zero near both boundaries shifts the controls (away from the edges)."""
    torch.manual_seed(0)
    inv = sedc.FieldInverseDynamics(width=8, dilations=(1, 2))
    x = torch.zeros(2, 3, 64)
    x[..., 20:30] = torch.randn(2, 3, 10)
    out, shifted = inv(x), inv(torch.roll(x, 7, dims=-1))
    assert out.shape == (2, 64)
    torch.testing.assert_close(torch.roll(out, 7, dims=-1)[..., 12:50], shifted[..., 12:50])
    torch.testing.assert_close(inv.teacher_forced(x, torch.randn(2, 64)), out)
    assert sedc.field_features(torch.ones(5, 64), torch.zeros(5, 64), 0.5).shape == (5, 3, 64)


def test_conv_inverse_loss_takes_rows_spread_over_the_batch(monkeypatch) -> None:
    """A convolutional inverse model's loss takes n = ⌈inverse_field_batch / T⌉ of the batch's
    B trajectories, rows ⌊j B / n⌋, so a batch made of two parts (GSF's pool rows, then its
    generated rows) gives both their share; with B ≤ n it takes every row."""
    burgers = dynamics.make("burgers")
    m = sedc.SEDC(burgers, preset="smoke", inverse_field_batch=4 * burgers.horizon)  # n = 4
    data = burgers.dataset(8, seed=0)
    m._fit_stats(data)
    seen: list[torch.Tensor] = []
    forward = m.inverse.teacher_forced
    monkeypatch.setattr(m.inverse, "teacher_forced", lambda f, u: (seen.append(f), forward(f, u))[1])
    y, u = m.batch(data, np.arange(8))
    k, noise = m.draw(torch.Generator().manual_seed(0), 8)
    m.losses(y, u, k, noise)
    rows = [0, 2, 4, 6]
    torch.testing.assert_close(seen[0], m.features(y[rows, :-1], y[rows, 1:]))
    m.losses(y[:3], u[:3], k[:3], noise[:3])
    torch.testing.assert_close(seen[1], m.features(y[:3, :-1], y[:3, 1:]))


def test_mish_in_closed_form_is_mish_and_its_derivative() -> None:
    """`sedc.unet.mish` (one exponential, an analytic backward pass) against x·tanh(softplus(x))
    in float64: the same function to float32 rounding on [−60, 60], no overflow past the
    threshold, and gradcheck's finite differences on its derivative."""
    from sedc.unet import Mish, mish

    x = torch.linspace(-60.0, 60.0, 20001, dtype=torch.float64)
    ref = x * torch.tanh(torch.nn.functional.softplus(x))
    got = mish(x.float()).double()
    assert torch.isfinite(got).all()
    assert float((got - ref).abs().max()) <= 4e-6 and float(((got - ref).abs() / ref.abs().clamp(min=1.0)).max()) <= 1e-6
    big = torch.tensor([25.0, 1e4, 3e38])
    torch.testing.assert_close(mish(big), big)
    assert torch.autograd.gradcheck(mish, (torch.randn(64, dtype=torch.float64) * 6).requires_grad_())
    xr = (torch.randn(1000, dtype=torch.float64) * 8).requires_grad_()
    mish(xr).sum().backward()
    g = xr.grad.clone()
    xr.grad = None
    (xr * torch.tanh(torch.nn.functional.softplus(xr))).sum().backward()
    torch.testing.assert_close(g, xr.grad)
    torch.testing.assert_close(Mish()(x), mish(x))


def test_every_training_step_clips_the_gradient_norm(lin, data, monkeypatch) -> None:
    """``grad_clip`` bounds the global gradient norm of every Adam step: the initial joint
    training, the inverse model's own steps and GSF's fine-tuning (the norm read as Adam steps)."""
    norms: list[float] = []
    step = torch.optim.Adam.step

    def recording(self, *args, **kwargs):
        grads = [p.grad for g in self.param_groups for p in g["params"] if p.grad is not None]
        norms.append(float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(q) for q in grads]))))
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", recording)
    clip = 1e-4
    m = sedc.SEDC(lin, preset="smoke", seed=0, grad_clip=clip).fit(data)
    cfg = m.config
    assert len(norms) >= cfg.train_steps + cfg.inverse_steps + 1  # GSF took at least one step
    assert max(norms) <= clip * (1 + 1e-4)
    assert min(norms) > 0.5 * clip  # the smoke model's raw gradients are far above 1e-4: clipped, not vanishing


def test_inverse_model_follows_the_config_and_the_system() -> None:
    """'auto' takes the convolution for a field system (burgers) and the least-squares feature
    model elsewhere; 'ar-mlp' is the paper's plain autoregressive MLP on (y_t, y_{t+1});
    'field-conv' on a system that is not a field is refused."""
    burgers, pendulum = dynamics.make("burgers"), dynamics.make("pendulum")
    assert isinstance(sedc.SEDC(burgers, preset="smoke").inverse, sedc.FieldInverseDynamics)
    assert isinstance(sedc.SEDC(burgers, preset="smoke", inverse_model="features").inverse, sedc.InverseDynamics)
    feat = sedc.SEDC(pendulum, preset="smoke")
    assert feat.inverse_kind == "features" and feat.inverse.linear is not None
    paper = sedc.SEDC(pendulum, preset="smoke", inverse_model="ar-mlp", inverse_hidden=64, inverse_layers=2)
    assert paper.inverse.linear is None and paper.feature_shape == (2 * pendulum.state_dim,)
    assert [m.out_features for m in paper.inverse.trunk if isinstance(m, torch.nn.Linear)] == [64, 64]
    with pytest.raises(ValueError, match="needs a 1-D field system"):
        sedc.SEDC(pendulum, preset="smoke", inverse_model="field-conv")
    with pytest.raises(ValueError, match="inverse_model must be one of"):
        sedc.SEDC(pendulum, preset="smoke", inverse_model="cnn")
    with pytest.raises(ValueError, match="inverse_activation must be one of"):
        sedc.SEDC(pendulum, preset="smoke", inverse_activation="tanh")
    assert isinstance(sedc.SEDC(pendulum, preset="smoke", inverse_activation="silu").inverse.trunk[1], torch.nn.SiLU)
    with pytest.raises(ValueError, match="gsf_validation must be one of"):
        sedc.SEDC(pendulum, preset="smoke", gsf_validation="all")
    with pytest.raises(ValueError, match="guidance_final_method must be one of"):
        sedc.SEDC(pendulum, preset="smoke", guidance_final_method="adam")
    with pytest.raises(ValueError, match="guidance_final_only must be True or False"):
        sedc.SEDC(pendulum, preset="smoke", guidance_final_only=1)


def test_inverse_linear_part_is_least_squares() -> None:
    """fit_linear recovers an exact affine map, and a fresh model is that map alone."""
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(500, 6, generator=g)
    W, b = torch.randn(6, 3, generator=g), torch.randn(3, generator=g)
    u = feats @ W + b
    inv = sedc.InverseDynamics(feature_dim=6, control_dim=3, hidden=16, layers=2)
    rms = inv.fit_linear(feats, u, ridge=0.0)
    assert rms < 1e-6
    torch.testing.assert_close(inv(feats), u, atol=1e-4, rtol=0)
    assert not any(p.requires_grad for p in inv.linear.parameters())


def test_pairwise_angle_features() -> None:
    """With several angles, sin/cos of every pairwise difference at t and t+1 join the features."""
    y0 = torch.tensor([[0.1, 0.5, -0.3]])
    y1 = torch.tensor([[0.2, 0.4, 0.0]])
    f = sedc.transition_features(y0, y1, (0, 1, 2), dt=0.1)
    assert f.shape[-1] == sedc.inverse.feature_dim(3, (0, 1, 2)) == 2 * 3 + 3 * 3 + 4 * 3
    want = torch.tensor([np.sin(0.5 - 0.1), np.sin(-0.3 - 0.1), np.sin(-0.3 - 0.5)], dtype=torch.float32)
    torch.testing.assert_close(f[0, 15:18], want)
    many = tuple(range(sedc.inverse.MAX_PAIRWISE + 1))  # beyond the cap: no pairs
    assert sedc.inverse.feature_dim(len(many), many) == 2 * len(many) + 3 * len(many)


def test_transition_features_embed_angles() -> None:
    y0, y1 = torch.tensor([[0.1, 2.0]]), torch.tensor([[0.3, 2.5]])
    f = sedc.transition_features(y0, y1, (0,), dt=0.1)
    assert f.shape == (1, 2 * 2 + 3)
    torch.testing.assert_close(f[0, :2], torch.tensor([2.0, 5.0]))  # (y_{t+1} - y_t) / dt
    torch.testing.assert_close(f[0, 3:], torch.tensor([np.sin(0.1), np.cos(0.1), np.sin(0.3), np.cos(0.3)], dtype=torch.float32))


# ---------------------------------------------------------------------- diffusion
def test_schedule_and_posterior_known_answers() -> None:
    s = Schedule.cosine(50)
    assert s.K == 50 and torch.all(s.alphas_cumprod[1:] < s.alphas_cumprod[:-1])
    assert s.alphas_cumprod[-1] < 1e-3 and s.alphas_cumprod_prev[0] == 1
    # at k = 0 the posterior mean is x̂0 itself and the variance zero
    x0, xk = torch.randn(2, 4, 3), torch.randn(2, 4, 3)
    mean, var = s.posterior(x0, xk, 0)
    torch.testing.assert_close(mean, x0, rtol=1e-4, atol=1e-4)  # float32 coefficients
    assert var == 0.0
    # with x^k = q_sample(x0) and the exact x0, the mean interpolates: eq. (3)
    k = 20
    xk = s.q_sample(x0, torch.full((2,), k), torch.randn(2, 4, 3))
    mean, var = s.posterior(x0, xk, k)
    ab, abp, b = s.alphas_cumprod[k], s.alphas_cumprod_prev[k], s.betas[k]
    torch.testing.assert_close(mean, abp.sqrt() * b / (1 - ab) * x0 + s.alphas[k].sqrt() * (1 - abp) / (1 - ab) * xk)
    assert var == pytest.approx(float(b * (1 - abp) / (1 - ab)))


def test_p_sample_loop_inpaints_exactly_and_guides() -> None:
    s = Schedule.cosine(20)
    start, end = torch.tensor([[0.25, -1.5]]), torch.tensor([[2.0, 0.5]])

    def condition(x: torch.Tensor) -> torch.Tensor:
        x = x.clone()
        x[:, 0], x[:, -1] = start, end
        return x

    denoise = lambda x, k: 0.9 * x  # noqa: E731
    cost = lambda x0: (x0[:, 1:-1] ** 2).sum(dim=(1, 2))  # noqa: E731
    runs = {}
    for lam in (0.0, 5.0):
        g = torch.Generator().manual_seed(3)
        x = p_sample_loop(denoise, s, (1, 9, 2), g, condition, cost, lam)
        assert torch.equal(x[:, 0], start) and torch.equal(x[:, -1], end)
        runs[lam] = x
    assert cost(runs[5.0]) < cost(runs[0.0])
    # more descent steps at k = 0 only lower the final cost (same noise, same path until then)
    final = {}
    for n in (1, 3, 12):
        g = torch.Generator().manual_seed(3)
        final[n] = cost(p_sample_loop(denoise, s, (1, 9, 2), g, condition, cost, 0.05, guidance_steps=1,
                                      final_guidance_steps=n))
    assert final[12] < final[3] < final[1]


# ---------------------------------------------------------------------- the controller
def test_plan_shapes_and_exact_inpainting(model, lin, tasks) -> None:
    y0, yf = tasks
    for execution in ("open-loop", "closed-loop"):
        plan = model.plan(y0, yf, execution=execution)
        assert plan.u.shape == (6, lin.horizon, lin.control_dim) and plan.u.dtype == np.float64
        assert plan.y_pred.shape == (6, lin.horizon + 1, lin.state_dim)
        assert np.array_equal(plan.y_pred[:, 0], y0) and np.array_equal(plan.y_pred[:, -1], yf)
        assert plan.info["execution"] == execution
        ev = dynamics.evaluate(lin, y0, yf, plan.u)
        np.testing.assert_allclose(plan.info["energy"], ev["energy"], rtol=1e-12)
    # closed loop measures its plant; open loop reports no target loss (it would need the simulator)
    np.testing.assert_allclose(plan.info["target_loss"], ev["target_loss"], rtol=1e-10, atol=1e-14)
    assert np.allclose(plan.info["y_executed"], lin.simulate(y0, plan.u))
    assert "target_loss" not in model.plan(y0, yf).info


def test_plan_accepts_torch_and_interior_follows_sampler(model, tasks) -> None:
    y0, yf = tasks
    a = model.plan(y0, yf)
    b = model.plan(torch.as_tensor(y0), torch.as_tensor(yf))
    assert np.array_equal(a.u, b.u)
    x = model.sample(y0, yf, model.config.guidance_scale, model.seed + 1)
    interior = model._denorm_y(x[:, 1:-1]).double().numpy()
    np.testing.assert_allclose(a.y_pred[:, 1:-1], interior)


def test_guidance_lowers_energy_on_same_noise(model, tasks) -> None:
    y0, yf = tasks
    free = model.plan(y0, yf, guidance_scale=0.0, seed=5)
    guided = model.plan(y0, yf, guidance_scale=1.0, seed=5)
    assert guided.info["energy"].mean() < free.info["energy"].mean()


def test_gsf_adds_simulated_trajectories(lin, data, monkeypatch) -> None:
    """Each GSF round adds the true system's rollouts of its plans to the pool (not the model's
    own states), and keeps the weights of its best validation check: a round whose best check
    came after a fine-tuning step (``best_step > 0``) lowered the validation loss, one with
    ``best_step == 0`` kept its starting loss, and the model as restored scores exactly
    ``val_loss_after`` on the round's validation set (`sedc.training.validation_loss`, recomputed
    here after each round's fine-tuning returns)."""
    from sedc import gsf as gsf_module
    from sedc import training

    real_optimise, restored = gsf_module.optimise, []

    def optimise(model, *args, **kwargs):
        out = real_optimise(model, *args, **kwargs)
        val = kwargs["val"]  # the round's validation set, as run_gsf passes it
        restored.append(sum(training.validation_loss(model, val, model.seed + training.VALIDATION_SEED)))
        return out

    monkeypatch.setattr(gsf_module, "optimise", optimise)
    seen = []
    m = sedc.SEDC(lin, preset="smoke", seed=1, gsf_rounds=2, gsf_samples=10)
    m.fit(data, on_round=lambda r, model: seen.append((r, len(model.history["gsf"]))))
    assert seen == [(0, 0), (1, 1), (2, 2)]
    n_train = m.history["train"]["train_size"]
    assert len(m.history["gsf"]) == 2
    new = m.pool[np.arange(n_train, len(m.pool))]
    assert len(new) == sum(r["accepted"] - r["validation_size"] for r in m.history["gsf"])
    assert m.simulated_trajectories == m.history["simulated_trajectories"] == sum(r["generated"] for r in m.history["gsf"])
    np.testing.assert_allclose(new.y, lin.simulate(new.y[:, 0], new.u), rtol=0, atol=1e-12)
    # the model's own states would not pass: the generated plans are not dynamically consistent
    plan = m.plan(new.y[:, 0], new.y[:, -1], guidance_scale=m.config.gsf_guidance_scale)
    assert not np.allclose(plan.y_pred, new.y)
    assert len(restored) == 2
    for r, again in zip(m.history["gsf"], restored):
        assert np.isfinite(r["energy"]) and np.isfinite(r["target_loss"])
        assert 0 <= r["best_step"] <= r["finetune_steps"]
        if r["best_step"] > 0:
            assert r["val_loss_after"] < r["val_loss_before"], r
        else:
            assert r["val_loss_after"] == r["val_loss_before"], r
        assert again == r["val_loss_after"], (again, r)


def test_a_gsf_round_shorter_than_its_check_interval_is_still_checked(lin, data, monkeypatch) -> None:
    """``gsf_max_steps`` below ``gsf_eval_every``: the round's last step is validated, so its
    fine-tuned weights can be kept. Without that check the best state stays the starting one
    and every such round is discarded whatever it learned (a falling validation loss here)."""
    import sedc.training as training

    calls: list[int] = []

    def falling(model, val, seed, losses=None):  # each check lower than the one before
        calls.append(1)
        return 1.0 / len(calls), 0.0

    monkeypatch.setattr(training, "validation_loss", falling)
    m = sedc.SEDC(lin, preset="smoke", seed=1, gsf_rounds=1, gsf_samples=10, gsf_max_steps=3, gsf_eval_every=100)
    m.fit(data)
    r = m.history["gsf"][0]
    assert len(calls) == 2 and r["finetune_steps"] == 3 and r["best_step"] == 3, r
    assert r["val_loss_after"] == 0.5 < r["val_loss_before"] == 1.0


def test_adaptdiffuser_filter_keeps_best_half(lin, data, monkeypatch) -> None:
    """AdaptDiffuser's filter (``target-quantile`` at 0.5) keeps the 10 of 20 simulated plans
    with the lowest target losses: every kept plan's loss is at most every dropped one's, and the
    round's reported target loss is the kept plans' mean. The losses are those the filter
    computed (`sedc.gsf.target_loss`, recorded), the kept plans those it put in the pool."""
    from sedc import gsf as gsf_module

    real_loss, real_trajectories = gsf_module.target_loss, gsf_module.Trajectories
    scored, kept = [], []

    def target_loss(y_T, yf):
        out = real_loss(y_T, yf)
        scored.append((np.array(y_T), np.array(out)))
        return out

    def trajectories(y, u, x0=None):
        kept.append(np.array(y))
        return real_trajectories(y, u, x0)

    monkeypatch.setattr(gsf_module, "target_loss", target_loss)
    monkeypatch.setattr(gsf_module, "Trajectories", trajectories)
    m = sedc.from_name("adaptdiffuser", lin, preset="smoke", gsf_samples=20)
    m.fit(data)
    r = m.history["gsf"][0]
    assert r["accepted"] == 10
    assert len(scored) == len(kept) == 1
    ends, tl = scored[0]
    assert tl.shape == (20,) and np.isfinite(tl).all()
    is_kept = np.array([np.any(np.all(e == kept[0][:, -1], axis=1)) for e in ends])
    assert is_kept.sum() == 10 == len(kept[0])
    assert tl[is_kept].max() <= tl[~is_kept].min()
    assert r["target_loss"] == pytest.approx(float(tl[is_kept].mean()), rel=1e-12)


def test_save_load_identical_plans(model, lin, tasks, tmp_path) -> None:
    y0, yf = tasks
    model.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "config.json").read_text())
    assert meta["system"]["name"] == "rank_deficient" and meta["config"]["dsd"] is True
    loaded = sedc.SEDC.load(tmp_path / "m")
    for execution in ("open-loop", "closed-loop"):
        a, b = model.plan(y0, yf, execution=execution), loaded.plan(y0, yf, execution=execution)
        assert np.array_equal(a.u, b.u) and np.array_equal(a.y_pred, b.y_pred)
    with pytest.raises(ValueError, match="weights .* are for rank_deficient"):
        sedc.SEDC.load(tmp_path / "m", system=dynamics.make("rank_deficient", horizon=21))
    with pytest.raises(ValueError, match="are for rank_deficient"):
        sedc.SEDC.load(tmp_path / "m", system=dynamics.make("nonaffine_mimo"))
    with pytest.raises(ValueError, match="config.json and model.safetensors"):
        sedc.SEDC.load(tmp_path / "missing")
    # a corrupted weights file of the same size is refused, not loaded
    w = tmp_path / "m" / "model.safetensors"
    blob = bytearray(w.read_bytes())
    blob[-5] ^= 0xFF
    w.write_bytes(bytes(blob))
    with pytest.raises(ValueError, match="SHA-256"):
        sedc.SEDC.load(tmp_path / "m")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="needs a folder"):
        model.save(tmp_path / "file")


def test_load_refuses_mismatched_weights(model, lin, tmp_path) -> None:
    model.save(tmp_path / "a")
    other = sedc.SEDC(lin, preset="smoke", seed=0, unet_base=16).fit(lin.dataset(8, seed=0))
    other.save(tmp_path / "b")
    (tmp_path / "a" / "model.safetensors").write_bytes((tmp_path / "b" / "model.safetensors").read_bytes())
    meta = json.loads((tmp_path / "a" / "config.json").read_text())
    meta["weights_sha256"] = json.loads((tmp_path / "b" / "config.json").read_text())["weights_sha256"]
    (tmp_path / "a" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not match the saved configuration"):
        sedc.SEDC.load(tmp_path / "a")


def test_same_seed_identical_plans(lin, data, tasks) -> None:
    y0, yf = tasks
    a = sedc.SEDC(lin, preset="smoke", seed=3, gsf_rounds=0).fit(data).plan(y0, yf)
    b = sedc.SEDC(lin, preset="smoke", seed=3, gsf_rounds=0).fit(data).plan(y0, yf)
    c = sedc.SEDC(lin, preset="smoke", seed=4, gsf_rounds=0).fit(data).plan(y0, yf)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y_pred, b.y_pred)
    assert not np.array_equal(a.u, c.u)


def test_global_rng_untouched(lin, data) -> None:
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    sedc.SEDC(lin, preset="smoke", seed=0, gsf_rounds=0, train_steps=2).fit(data)
    assert torch.equal(torch.rand(3), expected)


# ---------------------------------------------------------------------- validation
def test_bad_inputs_raise_value_errors(model, lin, tasks) -> None:
    y0, yf = tasks
    with pytest.raises(ValueError, match=r"shape \(B, 2\)"):
        model.plan(y0[:, :1], yf)
    with pytest.raises(ValueError, match="finite"):
        model.plan(np.full_like(y0, np.nan), yf)
    with pytest.raises(ValueError, match="batch size"):
        model.plan(y0, yf[:3])
    with pytest.raises(ValueError, match="execution must be one of"):
        model.plan(y0, yf, execution="sideways")
    with pytest.raises(ValueError, match="guidance_scale"):
        model.plan(y0, yf, guidance_scale=-1.0)
    with pytest.raises(ValueError, match="unknown SEDCConfig field.*valid fields: dsd"):
        sedc.SEDC(lin, preset="smoke", diffusion_step=3)
    with pytest.raises(ValueError, match="unknown preset"):
        sedc.SEDC(lin, preset="gpu")
    with pytest.raises(ValueError, match="unknown SEDC method"):
        sedc.from_name("sedc-fast", lin)
    with pytest.raises(ValueError, match="needs dsd=True"):
        sedc.SEDC(lin, preset="smoke", dsd=False, execution="closed-loop")
    with pytest.raises(ValueError, match="needs dmd=True"):
        sedc.SEDC(lin, preset="smoke", dmd=False, linear_only=True)
    with pytest.raises(ValueError, match="positive int"):
        sedc.SEDC(lin, preset="smoke", diffusion_steps=0)
    with pytest.raises(ValueError, match="seed"):
        sedc.SEDC(lin, preset="smoke", seed=-1)
    with pytest.raises(ValueError, match="trained model"):
        sedc.SEDC(lin, preset="smoke").plan(y0, yf)
    with pytest.raises(ValueError, match=r"y \(n, 21, 2\)"):
        sedc.SEDC(lin, preset="smoke").fit(dynamics.make("rank_deficient", horizon=10).dataset(4, seed=0))
    with pytest.raises(ValueError, match="closed-loop .* needs dsd=True"):
        sedc.SEDC(lin, preset="smoke", dsd=False, gsf_rounds=0).fit(lin.dataset(4, seed=0)).plan(y0, yf, execution="closed-loop")
    with pytest.raises(ValueError, match="guidance must be one of"):
        sedc.SEDC(lin, preset="smoke", guidance="sideways")
    with pytest.raises(ValueError, match="unet_base must be"):
        sedc.SEDC(lin, preset="smoke", unet_base="N")
    with pytest.raises(ValueError, match="learning_rate must be a positive finite"):
        sedc.SEDC(lin, preset="smoke", learning_rate=float("nan"))
    with pytest.raises(ValueError, match="y0 must be a numeric array"):
        model.plan([["a", "b"]], yf[:1])
    with pytest.raises(ValueError, match="additions"):
        sedc.from_name("sedc+guidance", lin)
    with pytest.raises(ValueError, match="additions must be distinct names from inverse"):
        sedc.from_name("sedc-paper+faster", lin)
    with pytest.raises(ValueError, match="needs a method with DSD"):
        sedc.from_name("diffuser-cl", lin)
    # lists plan like arrays; a target far outside the data is a failed task, not a NaN "ok"
    np.testing.assert_array_equal(model.plan(y0.tolist(), yf.tolist()).u, model.plan(y0, yf).u)
    far = yf.copy()
    far[1] = 1e6
    plan = model.plan(y0, far)
    assert plan.info["status"][1].startswith("failed: the start or target lies more than")
    assert plan.info["status"][0] == "ok" and np.all(plan.u[1] == 0) and np.isfinite(plan.u).all()


def test_config_and_save_refuse_bad_values(lin, tmp_path) -> None:
    """An even or negative U-Net kernel and a validation fraction outside the open interval
    (0, 1) are refused by `SEDCConfig` (directly and as SEDC overrides), and an untrained
    model refuses to save, writing nothing: each ValueError says what was expected."""
    for kernel in (4, 0, -1):
        with pytest.raises(ValueError, match=rf"unet_kernel must be odd and positive; got {kernel}"):
            SEDCConfig(unet_kernel=kernel)
    with pytest.raises(ValueError, match="unet_kernel must be odd and positive; got 6"):
        sedc.SEDC(lin, preset="smoke", unet_kernel=6)
    for fraction in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match=rf"validation_fraction must lie in \(0, 1\); got {fraction}"):
            SEDCConfig(validation_fraction=fraction)
    with pytest.raises(ValueError, match=r"validation_fraction must lie in \(0, 1\); got 1.0"):
        sedc.SEDC(lin, preset="smoke", validation_fraction=1.0)
    with pytest.raises(ValueError, match=r"SEDC.save needs a trained model: call fit\(data\) first"):
        sedc.SEDC(lin, preset="smoke").save(tmp_path / "m")
    assert not (tmp_path / "m").exists()


def test_config_frozen_documented_and_json_roundtrip() -> None:
    cfg = sedc.make_config("cpu", guidance_scale=2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.dsd = False  # type: ignore[misc]
    assert SEDCConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    tree = ast.parse(inspect.getsource(SEDCConfig))
    body = tree.body[0].body
    documented = {
        stmt.target.id for i, stmt in enumerate(body)
        if isinstance(stmt, ast.AnnAssign) and i + 1 < len(body)
        and isinstance(body[i + 1], ast.Expr) and isinstance(body[i + 1].value, ast.Constant)
    }
    assert documented == set(sedc.field_names())
    assert sedc.make_config("paper").diffusion_steps == 128
    for preset in sedc.PRESETS:  # every preset (and each system budget of it) survives the JSON round trip
        for system in (None, *sedc.SYSTEM_BUDGETS.get(preset, {})):
            cfg = sedc.make_config(preset, system=system)
            assert SEDCConfig.from_json(json.loads(sedc.config.to_json_text(cfg.to_json()))) == cfg, (preset, system)


def test_system_budgets_sit_between_the_preset_and_the_overrides() -> None:
    """`SYSTEM_BUDGETS`: a named system gets its entry on top of the preset, a system without one
    the preset as it stands; overrides, a method's budget and the paper's sampling win over it."""
    table = sedc.SYSTEM_BUDGETS["cpu"]
    for name, budget in table.items():
        dynamics.make(name)  # every entry names a system
        cfg = sedc.make_config("cpu", system=name)
        assert {k: getattr(cfg, k) for k in budget} == budget
        assert any(sedc.PRESETS["cpu"].get(k, getattr(SEDCConfig(), k)) != v for k, v in budget.items())
    assert "oscillator" not in table
    assert sedc.make_config("cpu", system="oscillator") == sedc.make_config("cpu") == sedc.make_config("cpu", system=None)
    assert sedc.make_config("smoke", system="kuramoto") == sedc.make_config("smoke")
    assert sedc.make_config("cpu", system="kuramoto", train_steps=7).train_steps == 7
    kuramoto, oscillator = dynamics.make("kuramoto"), dynamics.make("oscillator")
    assert sedc.SEDC(kuramoto, preset="cpu").config == sedc.make_config("cpu", system="kuramoto")
    assert sedc.SEDC(oscillator, preset="cpu").config == sedc.make_config("cpu")
    assert sedc.from_name("sedc", kuramoto, preset="cpu", budget={"train_steps": 3}).config.train_steps == 3
    paper = sedc.from_name("sedc-paper", kuramoto, preset="cpu").config
    assert (paper.train_steps, paper.sampling_steps) == (table["kuramoto"]["train_steps"], 0)
    assert sedc.from_name("sedc-paper+sizes", kuramoto, preset="cpu").config.sampling_steps == table["kuramoto"]["sampling_steps"]
    with pytest.raises(ValueError, match="system must be a system's name"):
        sedc.make_config("cpu", system=kuramoto)  # type: ignore[arg-type]


def test_sedc_imports_only_dynamics() -> None:
    import pathlib

    for path in pathlib.Path(sedc.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name.split(".")[0] in {"classical", "comparisons"} for a in node.names), path
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                assert node.module.split(".")[0] not in {"classical", "comparisons"}, path


# ---------------------------------------------------------------------- every method
@pytest.mark.parametrize("name", sedc.names())
def test_every_method_constructs_and_runs_on_smoke(name: str, tmp_path) -> None:
    """Every method by name trains and plans, counts its GSF rollouts, and survives a save/load
    round trip with identical plans (by the class that wrote it)."""
    system = dynamics.make("oscillator")
    m = sedc.from_name(name, system, preset="smoke", seed=0, gsf_samples=8)
    base = name[:-3] if name.endswith("-cl") else name
    if base in sedc.METHODS:
        for key, value in sedc.METHODS[base][1].items():
            assert getattr(m.config, key) == value
    assert (m.config.execution == "closed-loop") == (name.endswith("-cl") or name.startswith("rdm"))
    y0, yf = system.tasks(3, seed=0)
    plan = m.fit(system.dataset(24, seed=0)).plan(y0, yf)
    assert plan.u.shape == (3, system.horizon, system.control_dim) and np.isfinite(plan.u).all()
    assert np.isfinite(dynamics.evaluate(system, y0, yf, plan.u)["target_loss"]).all()
    assert len(m.history["gsf"]) == m.config.gsf_rounds
    assert plan.info["simulated_trajectories"] == sum(r["generated"] for r in m.history["gsf"])
    m.save(tmp_path / "m")
    again = type(m).load(tmp_path / "m").plan(y0, yf)
    np.testing.assert_array_equal(again.u, plan.u)
    assert again.info["simulated_trajectories"] == plan.info["simulated_trajectories"]


@pytest.mark.parametrize("name", ["kuramoto", "pendulum", "burgers"])
def test_acceptance_systems_run_on_smoke(name: str) -> None:
    """On each acceptance system a briefly trained model plans in both executions: the state
    plan starts at y0 and ends at yf exactly (inpainting), the reported energy is
    `dynamics.evaluate`'s, and closed loop reports the states it executed, which are the
    re-simulation ``system.simulate(y0, u)`` of its applied controls, and their target loss."""
    system = dynamics.make(name)
    m = sedc.SEDC(system, preset="smoke", seed=0, gsf_rounds=0, train_steps=5)
    y0, yf = system.tasks(2, seed=0)
    plan = m.fit(system.dataset(8, seed=0)).plan(y0, yf, execution="closed-loop")
    assert plan.u.shape == (2, system.horizon, system.control_dim) and np.isfinite(plan.u).all()
    assert plan.info["status"] == ["ok", "ok"]
    ev = dynamics.evaluate(system, y0, yf, plan.u)
    np.testing.assert_allclose(plan.info["y_executed"], system.simulate(y0, plan.u), rtol=0, atol=1e-12)
    np.testing.assert_allclose(plan.info["target_loss"], ev["target_loss"], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(plan.info["energy"], ev["energy"], rtol=1e-12)
    for p in (plan, m.plan(y0, yf, execution="open-loop")):
        assert p.y_pred.shape == (2, system.horizon + 1, system.state_dim)
        assert np.array_equal(p.y_pred[:, 0], y0) and np.array_equal(p.y_pred[:, -1], yf)
        np.testing.assert_allclose(p.info["energy"], dynamics.evaluate(system, y0, yf, p.u)["energy"], rtol=1e-12)


def test_closed_loop_records_a_diverging_plant_as_status(model, lin, tasks, monkeypatch) -> None:
    """A plant that blows up in one task marks that task ``diverged`` and freezes it; the
    other tasks are planned as before and nothing raises."""
    y0, yf = tasks
    nominal = model.plan(y0, yf, execution="closed-loop")
    real_step, calls = lin.step, {"n": 0}

    def step(y, u):
        out = real_step(y, u)
        calls["n"] += 1
        if calls["n"] == 3:
            out = out.copy()
            out[0] = np.inf
        return out

    monkeypatch.setattr(lin, "step", step)
    plan = model.plan(y0, yf, execution="closed-loop")
    assert plan.info["status"][0] == "diverged: the plant state became non-finite at step 3"
    assert plan.info["status"][1:] == ["ok"] * (len(y0) - 1)
    assert np.isfinite(plan.u).all() and np.all(plan.u[0, 3:] == 0)
    np.testing.assert_array_equal(plan.u[0, :3], nominal.u[0, :3])  # the control that made it diverge is kept
    np.testing.assert_array_equal(plan.u[1:], nominal.u[1:])


def test_adopt_shares_training_between_planning_variants(model, lin, tasks) -> None:
    """`sedc-cl` adopting `sedc`'s weights plans exactly as the donor does in closed loop;
    a model that trains differently is refused."""
    y0, yf = tasks
    cl = sedc.from_name("sedc-cl", lin, preset="smoke", seed=0)
    assert cl.training_key() == model.training_key()
    cl.adopt(model)
    np.testing.assert_array_equal(cl.plan(y0, yf).u, model.plan(y0, yf, execution="closed-loop").u)
    other = sedc.from_name("sedc-no-dmd", lin, preset="smoke", seed=0)
    assert other.training_key() != model.training_key()
    with pytest.raises(ValueError, match="training_key"):
        other.adopt(model)


def _structured(name: str, preset: str = "cpu", n: int = 200, **overrides) -> sedc.SEDC:
    """A model whose `fit` read only the data's structure (no optimiser steps, no GSF)."""
    system = dynamics.make(name)
    return sedc.SEDC(system, preset=preset, train_steps=0, inverse_steps=0, gsf_rounds=0, quiet=True,
                     **overrides).fit(system.dataset(n, seed=0))


def test_final_guidance_steps_where_the_plan_stays_feasible() -> None:
    """Extra final steps run where the data show full actuation with a well-conditioned input
    map (kuramoto), or where the model projects its plans onto the transition constraints learned
    from the data; never without either, never before fit."""
    cpu_steps = sedc.make_config("cpu", system="kuramoto").guidance_final_steps
    assert _structured("kuramoto").final_guidance_steps == cpu_steps  # rank N
    burgers = _structured("burgers", n=100)  # rank N, but ill-conditioned in its data
    assert burgers.fully_actuated and burgers.input_conditioning < 0.1 and burgers.final_guidance_steps is None
    assert _structured("kuramoto", guidance_final_steps=0).final_guidance_steps is None
    assert _structured("kuramoto", guidance="paper").final_guidance_steps is None  # the paper's guidance has none
    with pytest.raises(ValueError, match="estimated from the training data"):
        sedc.SEDC(dynamics.make("kuramoto"), preset="cpu").final_guidance_steps
    osc = dynamics.make("oscillator")
    data = osc.dataset(24, seed=0)
    on = sedc.SEDC(osc, preset="smoke", guidance_final_steps=5).fit(data)
    assert on.constraints() is not None and on.final_guidance_steps == 5
    off = sedc.SEDC(osc, preset="smoke", guidance_final_steps=5, consistency=False).fit(data)
    assert off.constraints() is None and off.final_guidance_steps is None
    # the plan satisfies the constraints it was projected on, and keeps its endpoints
    y0, yf = osc.tasks(3, seed=1)
    plan = on.plan(y0, yf)
    res = on.constraints().residual(on._norm_y(torch.as_tensor(plan.y_pred, dtype=torch.float32)))
    assert float(res.abs().max()) < 1e-4
    np.testing.assert_array_equal(plan.y_pred[:, 0], y0)
    np.testing.assert_array_equal(plan.y_pred[:, -1], yf)
    # the presets' form: unguided denoising, then L-BFGS on the same feasible set
    lb = sedc.SEDC(osc, preset="smoke", guidance_final_steps=30, guidance_final_method="lbfgs",
                   guidance_final_only=True).fit(data)
    plan_lb = lb.plan(y0, yf)
    res = lb.constraints().residual(lb._norm_y(torch.as_tensor(plan_lb.y_pred, dtype=torch.float32)))
    assert float(res.abs().max()) < 1e-4
    free = lb.plan(y0, yf, guidance_scale=0.0)
    assert np.all(plan_lb.info["energy"] < free.info["energy"])


@pytest.mark.parametrize("name,rank,null", [
    ("kuramoto", 8, None), ("pendulum", 1, None), ("swing39", 9, None), ("rank_deficient", 1, "split"),
    ("nonaffine_mimo", 1, None), ("oscillator", 1, None), ("oscillator_quadratic", 1, None), ("oscillator_cubic", 1, None),
])
def test_actuation_structure_comes_from_the_data(name: str, rank: int, null: str | None) -> None:
    """The input rank, conditioning and control null space that SEDC's additions use are read
    from the training data alone and agree with the cards: one-step input maps of rank
    8 (kuramoto, well conditioned), 1 (pendulum, the oscillators: M = 1; rank_deficient: only
    u1 + u2 acts; nonaffine_mimo: u enters as u1² − u2²), 9 (swing39: ω actuated, θ not). Only
    rank_deficient has a null space that is the same everywhere."""
    system = dynamics.make(name)
    d = system.dataset(300, seed=0)
    x = (d.y - d.y.reshape(-1, system.state_dim).mean(0)) / d.y.reshape(-1, system.state_dim).std(0)
    act = sedc.ActuationStructure.estimate(x, d.u)
    assert act.rank == rank
    if name == "kuramoto":
        assert act.fully_actuated and act.conditioning > 0.5
    if null is None:
        assert act.null_space is None
    else:
        np.testing.assert_allclose(np.abs(act.null_space[:, 0]), [2 ** -0.5, 2 ** -0.5], atol=1e-6)
        assert act.null_space[0, 0] * act.null_space[1, 0] < 0
    # without the dense matrices (states too wide for the constraints) r and the rest agree
    lean = sedc.ActuationStructure.estimate(x, d.u, dense=False)
    assert not lean.dense and lean.A.shape == (0, system.state_dim) and lean.V.shape == (system.state_dim, 0)
    assert (lean.rank, lean.conditioning) == (act.rank, act.conditioning)
    assert (lean.null_space is None) == (act.null_space is None)
    if act.null_space is not None:
        np.testing.assert_allclose(np.abs(lean.null_space), np.abs(act.null_space), atol=1e-12)
    k = min(system.state_dim, system.control_dim + 1)
    np.testing.assert_allclose(lean.spectrum[:k], act.spectrum[:k], rtol=1e-7, atol=1e-12 * act.spectrum[0])
    # the unactuated directions hold as transition constraints on true trajectories
    if act.rank < system.state_dim:
        V = act.constraints_basis
        res = (x[:, 1:] - x[:, :-1] @ act.A.T - act.b) @ V
        assert np.abs(res).max() < 0.05 * np.abs(x[:, 1:] - x[:, :-1]).max()


def test_actuation_structure_round_trips_and_fails_safe() -> None:
    """Tensors written with a model read back equal; data without a spectral gap (noise on the
    states) count as fully actuated, so no constraint is imposed that the data do not show."""
    system = dynamics.make("rank_deficient")
    d = system.dataset(200, seed=0)
    x = (d.y - d.y.reshape(-1, 2).mean(0)) / d.y.reshape(-1, 2).std(0)
    act = sedc.ActuationStructure.estimate(x, d.u)
    back = sedc.ActuationStructure.from_tensors(act.tensors())
    assert back.rank == act.rank and np.array_equal(back.null_space, act.null_space) and np.array_equal(back.V, act.V)
    noisy = x + 1e-2 * np.random.default_rng(0).standard_normal(x.shape)
    loud = sedc.ActuationStructure.estimate(noisy, d.u)
    assert loud.rank == 2 and loud.null_space is None


def test_least_norm_drops_the_control_direction_the_plant_cannot_see(model, lin, data, tasks) -> None:
    """rank_deficient: only u1 + u2 acts, so the null space is (1, −1)/√2 and the plans split
    u1 = u2; the same model without ``least_norm`` recovers the same states' u1 + u2 but not
    the split. Systems whose null direction moves with u (nonaffine_mimo) or that have none
    get no projection."""
    null = model.control_null_space()
    np.testing.assert_allclose(np.abs(null[:, 0]), [2 ** -0.5, 2 ** -0.5], atol=1e-6)
    assert null[0, 0] * null[1, 0] < 0
    y0, yf = tasks
    plan = model.plan(y0, yf)
    np.testing.assert_allclose(plan.u[..., 0], plan.u[..., 1], atol=1e-5)
    raw = sedc.SEDC(lin, preset="smoke", seed=0, least_norm=False).fit(data)
    raw_plan = raw.plan(y0, yf)
    assert np.abs(raw_plan.u[..., 0] - raw_plan.u[..., 1]).mean() > 1e-3
    # the projection changes no transition of the plant and cannot raise the energy
    sim, sim_raw = lin.simulate(y0, 0.5 * (raw_plan.u + raw_plan.u[..., ::-1])), lin.simulate(y0, raw_plan.u)
    np.testing.assert_allclose(sim, sim_raw, atol=1e-9)
    for name in ("nonaffine_mimo", "pendulum", "kuramoto"):
        assert _structured(name, preset="smoke").control_null_space() is None


def test_final_guidance_steps_only_where_an_inverse_model_ties_controls_to_states() -> None:
    """Kuramoto is fully actuated and well conditioned: DSD gets the final descent steps; joint
    diffusion, whose controls are free channels of the sample, gets none (the energy term
    alone would shrink them to zero); burgers is ill-conditioned and pendulum under-actuated
    without the projection."""
    kuramoto = dynamics.make("kuramoto")
    data = kuramoto.dataset(200, seed=0)
    fit0 = dict(train_steps=0, inverse_steps=0, gsf_rounds=0, quiet=True)
    assert sedc.SEDC(kuramoto, preset="cpu", **fit0).fit(data).final_guidance_steps == sedc.make_config("cpu").guidance_final_steps
    for name in ("sedc-no-dsd", "diffuser-toolkit", "diffphycon-toolkit", "adaptdiffuser-toolkit"):
        assert sedc.from_name(name, kuramoto, preset="cpu", **fit0).fit(data).final_guidance_steps is None, name
    assert _structured("burgers", n=100).final_guidance_steps is None
    assert _structured("pendulum", consistency=False).final_guidance_steps is None


def test_gsf_share_grows_over_rounds() -> None:
    from sedc.gsf import generated_share

    assert [generated_share(0.5, r) for r in (1, 2, 3)] == [0.5, 0.75, 0.875]
    assert generated_share(0.0, 3) == 0.0
    with pytest.raises(ValueError, match="counts GSF rounds from 1"):
        generated_share(0.5, 0)


def test_transition_constraints_are_exact_on_a_linear_system() -> None:
    """rank_deficient (only u1 + u2 acts): the one learned constraint holds on true
    trajectories to rounding; projection satisfies it, keeps the endpoints, is idempotent
    and leaves a feasible plan unchanged."""
    from sedc.consistency import TransitionConstraints

    system = dynamics.make("rank_deficient")
    d = system.dataset(200, seed=0)
    x = torch.as_tensor(d.y)
    act = sedc.ActuationStructure.estimate(d.y, d.u)
    A, b, V = (torch.from_numpy(a.copy()) for a in (act.A, act.b, act.constraints_basis))
    c = TransitionConstraints(A, b, V, system.horizon)
    true = x[:5].float()
    assert float(c.residual(true).abs().max()) < 1e-5
    torch.testing.assert_close(c.project(true), true, atol=1e-5, rtol=0)
    noisy = true + 0.1 * torch.randn(true.shape, generator=torch.Generator().manual_seed(0))
    noisy[:, 0], noisy[:, -1] = true[:, 0], true[:, -1]
    p = c.project(noisy)
    assert float(c.residual(p).abs().max()) < 1e-5 < float(c.residual(noisy).abs().max())
    torch.testing.assert_close(p[:, [0, -1]], noisy[:, [0, -1]])
    torch.testing.assert_close(c.project(p), p, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="TransitionConstraints needs"):
        TransitionConstraints(A, b, V[:, :0], system.horizon)


def test_guidance_step_adapts_to_a_stiff_cost() -> None:
    """A cost whose curvature is 1e6 times the guidance scale's reach still decreases: the
    backtracking halves far enough and carries the accepted step to the next call."""
    x = torch.randn(4, 9, 2, generator=torch.Generator().manual_seed(0))
    cost = lambda z: 1e6 * (z[:, 1:-1] ** 2).sum(dim=(1, 2))  # noqa: E731
    descent = sedc.AcceleratedDescent(cost, 1.0, lambda z: z)
    out = descent.minimize(x, 20)
    assert torch.all(cost(out) < 1e-3 * cost(x))
    assert torch.all(descent.step_size < 1e-5) and descent.step_size.shape == (4,)


def test_respaced_schedule_keeps_the_noise_levels_of_its_steps() -> None:
    """`Schedule.respaced`: the kept steps' ᾱ unchanged and chained by the new betas
    (Π α' = ᾱ'), first and last step kept; the sampler calls the denoiser on the kept steps'
    original indices, from the top down; bad counts raise."""
    s = Schedule.cosine(50)
    r = s.respaced(13)
    assert r.K == 13 and int(r.steps[0]) == 0 and int(r.steps[-1]) == 49
    assert torch.all(torch.diff(r.steps) > 0)
    torch.testing.assert_close(r.alphas_cumprod, s.alphas_cumprod[r.steps])
    torch.testing.assert_close(torch.cumprod(r.alphas.double(), 0).float(), r.alphas_cumprod, rtol=1e-5, atol=1e-7)
    assert s.respaced(50) is s and s.respaced(80) is s
    seen: list[int] = []

    def denoise(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        seen.append(int(k[0]))
        return 0.5 * x

    p_sample_loop(denoise, r, (2, 5, 1), torch.Generator().manual_seed(0), lambda z: z)
    assert seen == [int(k) for k in reversed(r.steps)]
    with pytest.raises(ValueError, match="respaced needs an int count >= 2"):
        s.respaced(1)
    with pytest.raises(ValueError, match=r"sampling_steps must be 0 \(all\) or lie in \[2, diffusion_steps = 8\]"):
        SEDCConfig(diffusion_steps=8, sampling_steps=9)


def _quadratic_problem(B: int = 3, L: int = 12, D: int = 2, seed: int = 0):
    """A convex quadratic J(x)[b] = ½ (x_b − c)ᵀ H (x_b − c) along time (H a stiff
    second-difference operator plus a ridge, c one reference for every sample, so J is per
    sample), each sample's ends inpainted to its own values; and the exact constrained
    minimiser (the interior's linear system)."""
    g = torch.Generator().manual_seed(seed)
    c = torch.randn(L, D, generator=g, dtype=torch.float64)
    ends = torch.randn(B, 2, D, generator=g, dtype=torch.float64)
    Dm = torch.diff(torch.eye(L, dtype=torch.float64), dim=0)  # (L-1, L)
    H = 400.0 * Dm.T @ Dm + 0.1 * torch.eye(L, dtype=torch.float64)  # condition number ~ 1e4

    def cost(x: torch.Tensor) -> torch.Tensor:
        e = x - c.to(x.dtype)
        return 0.5 * torch.einsum("bld,lm,bmd->b", e, H.to(x.dtype), e)

    def condition(x: torch.Tensor) -> torch.Tensor:
        x = x.clone()
        x[:, 0], x[:, -1] = ends[:, 0], ends[:, 1]
        return x

    # interior z minimises ½ zᵀ H_ii z + zᵀ (H_ib x_b − H_ii c_i − H_ib c_b) per sample and channel
    i, b = slice(1, L - 1), [0, L - 1]
    rhs = (H[i][:, i] @ c[i])[None] - torch.einsum("lm,bmd->bld", H[i][:, b], ends - c[b][None])
    exact = condition(torch.zeros(B, L, D, dtype=torch.float64))
    exact[:, i] = torch.linalg.solve(H[i][:, i], rhs)
    return cost, condition, exact


def test_lbfgs_reaches_the_constrained_minimum_of_a_stiff_quadratic() -> None:
    """Per-sample L-BFGS on a quadratic of condition number ~1e4 over the inpainted set: the
    exact minimiser in far fewer iterations than steepest descent needs, J never increasing,
    the inpainted entries exact; each sample's result the same alone as in its batch."""
    cost, condition, exact = _quadratic_problem()
    x0 = torch.zeros_like(exact)
    out = sedc.guidance.LimitedMemoryBFGS(cost, 1.0, condition).minimize(x0, 60)
    torch.testing.assert_close(out, exact, atol=1e-6, rtol=0)
    assert torch.equal(out[:, [0, -1]], condition(x0)[:, [0, -1]])
    fista = sedc.AcceleratedDescent(cost, 1.0, condition).minimize(x0, 60)
    assert torch.all(cost(out) - cost(exact) < 1e-3 * (cost(fista) - cost(exact)))
    costs = [float(cost(condition(x0))[0])]
    for n in (1, 2, 5, 10, 20):
        costs.append(float(cost(sedc.guidance.LimitedMemoryBFGS(cost, 1.0, condition).minimize(x0, n))[0]))
    assert all(b <= a for a, b in zip(costs, costs[1:]))
    alone_cond = lambda z: condition(torch.cat([z, z[:1].repeat(2, 1, 1)]))[:1]  # noqa: E731  sample 0's ends
    for n in (3, 8):  # before convergence, where a shared line search or memory would show
        alone = sedc.guidance.LimitedMemoryBFGS(cost, 1.0, alone_cond).minimize(x0[:1], n)
        batch = sedc.guidance.LimitedMemoryBFGS(cost, 1.0, condition).minimize(x0, n)
        torch.testing.assert_close(alone, batch[:1], atol=1e-12, rtol=0)


def test_final_only_guides_at_the_last_step_alone() -> None:
    """``final_only``: the cost is evaluated at k = 0 only; L-BFGS there reaches a lower cost than
    the same number of accelerated steps on a stiff cost."""
    cost_q, condition, exact = _quadratic_problem(B=2, L=9, D=2, seed=1)
    cost_q32 = cost_q
    cond32 = lambda z: condition(z.double()).float()  # noqa: E731
    s = Schedule.cosine(10)
    seen: list[int] = []
    state = {"k": -1}

    def denoise(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        state["k"] = int(k[0])
        return 0.5 * x

    def cost(x: torch.Tensor) -> torch.Tensor:
        seen.append(state["k"])
        return cost_q32(x)

    results = {}
    for method, only in (("fista", False), ("lbfgs", True), ("fista", True)):
        seen.clear()
        g = torch.Generator().manual_seed(0)
        results[method, only] = p_sample_loop(denoise, s, (2, 9, 2), g, cond32, cost, 1.0, guidance_steps=2,
                                              final_guidance_steps=40, final_method=method, final_only=only)
        assert (set(seen) == {0}) == only and seen
    assert torch.all(cost_q32(results["lbfgs", True]) < cost_q32(results["fista", True]))
    torch.testing.assert_close(results["lbfgs", True].double(), exact, atol=1e-3, rtol=0)
    with pytest.raises(ValueError, match="final_method must be 'fista' or 'lbfgs'"):
        p_sample_loop(denoise, s, (2, 9, 2), torch.Generator(), cond32, cost, 1.0, final_method="newton")


def test_paper_guidance_is_the_mean_shift_through_the_denoiser() -> None:
    """``guidance="paper"``: each step's mean is the unguided posterior mean minus
    λ Σ_k ∇_{x^k} J(x̂0(x^k)), the gradient taken through the denoiser; the last step (Σ_0 = 0)
    is unguided. Checked against the formula on a two-step schedule with a nonlinear denoiser."""
    s = Schedule.cosine(2)
    W = torch.tensor([[0.8, 0.3], [-0.2, 0.9]])
    denoise = lambda x, k: torch.tanh(x @ W)  # noqa: E731
    keep = lambda x: x  # noqa: E731
    cost = lambda x0: (x0 ** 2).sum(dim=(1, 2))  # noqa: E731
    lam = 0.7
    out = p_sample_loop(denoise, s, (3, 5, 2), torch.Generator().manual_seed(4), keep, cost, lam, guidance="paper")
    g = torch.Generator().manual_seed(4)
    x = torch.randn((3, 5, 2), generator=g)  # x^K
    xk = x.clone().requires_grad_(True)
    grad = torch.autograd.grad(cost(denoise(xk, None)).sum(), xk)[0]
    mean, var = s.posterior(denoise(x, None), x, 1)
    x = mean - lam * var * grad + var ** 0.5 * torch.randn((3, 5, 2), generator=g)
    mean0, var0 = s.posterior(denoise(x, None), x, 0)
    assert var0 == 0.0
    torch.testing.assert_close(out, mean0)
    unguided = p_sample_loop(denoise, s, (3, 5, 2), torch.Generator().manual_seed(4), keep, cost, 0.0, guidance="paper")
    assert cost(denoise(out, None)).sum() < cost(denoise(unguided, None)).sum()
    with pytest.raises(ValueError, match="guidance must be"):
        p_sample_loop(denoise, s, (3, 5, 2), torch.Generator(), keep, cost, lam, guidance="other")


def test_paper_method_turns_every_addition_off() -> None:
    """``sedc-paper`` is the published method: the paper's guidance with λ from its set, its
    AR-MLP inverse model, no final steps, projection or least-norm, Algorithm 1's GSF batches,
    the paper's sizes; ``sedc-paper`` with every addition is exactly ``sedc``, and each
    ``sedc-paper+a`` differs from the paper in a's fields only."""
    system = dynamics.make("kuramoto")
    paper = sedc.from_name("sedc-paper", system, preset="cpu").config
    assert (paper.guidance, paper.inverse_model, paper.inverse_hidden, paper.inverse_steps) == ("paper", "ar-mlp", 64, 0)
    assert (paper.guidance_final_steps, paper.consistency, paper.least_norm, paper.gsf_new_fraction) == (0, False, False, 0.0)
    assert (paper.unet_base, paper.time_embedding, paper.cond_embedding, paper.diffusion_steps, paper.batch_size,
            paper.lr_schedule) == ("D", 32, "N", 128, 32, "step")
    assert paper.guidance_scale in sedc.PAPER_GUIDANCE_SCALES and paper.gsf_guidance_scale == paper.guidance_scale
    assert paper.train_steps == sedc.make_config("cpu", system="kuramoto").train_steps  # the preset's training budget
    assert paper.sampling_steps == 0  # the paper samples through all K steps
    full = sedc.from_name("sedc-paper+" + "+".join(sedc.ADDITIONS), system, preset="cpu").config
    assert full == sedc.from_name("sedc", system, preset="cpu").config
    as_paper = dataclasses.asdict(paper)
    for addition in sedc.ADDITIONS:
        one = dataclasses.asdict(sedc.from_name(f"sedc-paper+{addition}", system, preset="cpu").config)
        changed = {k for k in one if one[k] != as_paper[k]}
        assert changed and changed <= set(sedc.paper_overrides(system)), addition
    model = sedc.from_name("sedc-paper", system, preset="cpu")
    assert model.unet_base == system.state_dim and model.width == system.state_dim
    assert model.denoiser.unet1.features == 32
    # the peers as published share the paper's planner; the toolkit forms the toolkit's
    dd, dd_tk = (sedc.from_name(n, system, preset="cpu").config for n in ("decision-diffuser", "decision-diffuser-toolkit"))
    assert dd.guidance == "paper" and dd.inverse_model == "ar-mlp" and not dd.dmd
    assert dd_tk.guidance == "x0-fista" and dd_tk.inverse_model == "auto" and not dd_tk.dmd
    assert sedc.from_name("rdm", system, preset="cpu").config.guidance == "paper"
    assert sedc.from_name("diffphycon-toolkit", system, preset="cpu").config.guidance == "x0-fista"


@pytest.mark.parametrize("name", dynamics.names())
def test_ablations_match_sedc_parameters(name: str) -> None:
    """The paper matches trainable parameters for w/o DMD and w/o DSD: both come within 10 %
    of ``sedc``'s at preset cpu (the U-Net width is chosen automatically)."""
    system = dynamics.make(name)
    target = sedc.from_name("sedc", system, preset="cpu").num_parameters()["total"]
    for ablation in ("sedc-no-dmd", "sedc-no-dsd"):
        got = sedc.from_name(ablation, system, preset="cpu").num_parameters()["total"]
        assert abs(got / target - 1) <= sedc.methods.PARAMETER_TOLERANCE, (ablation, got, target)


def test_start_from_round0_reproduces_training_from_scratch(lin, data, tasks) -> None:
    """A model that takes another's round-0 weights (same initial training, other sampling
    settings) and runs its own GSF rounds ends with the weights it trains from scratch."""
    donor = sedc.SEDC(lin, preset="smoke", seed=2, gsf_rounds=0).fit(data)
    kw = dict(preset="smoke", seed=2, gsf_rounds=1, gsf_samples=12, guidance_final_steps=3, least_norm=False)
    alone = sedc.SEDC(lin, **kw).fit(data)
    shared = sedc.SEDC(lin, **kw)
    assert shared.initial_training_key() == donor.initial_training_key() != shared.training_key()
    shared.fit(data, start_from=donor)
    for k, v in alone.state().items():
        assert torch.equal(v, shared.state()[k]), k
    np.testing.assert_array_equal(alone.plan(*tasks).u, shared.plan(*tasks).u)
    with pytest.raises(ValueError, match="initial_training_key"):
        sedc.SEDC(lin, preset="smoke", seed=3).fit(data, start_from=donor)


def test_guidance_cost_on_each_form_s_scale(model, lin, tasks) -> None:
    """The toolkit's guidance cost is J / J_data (dimensionless); the paper's is its own energy
    scale, Σ_t Σ_i u_t[i]² in physical units without the dt, dx weights."""
    y0, yf = tasks
    x = model.sample(y0, yf, 0.0, seed=3)
    u = model.controls(x)
    J_data = float(model.stats["data_energy"][0])
    torch.testing.assert_close(model.guidance_cost()(x), dynamics.energy(u, lin.dt, lin.dx) / J_data)
    paper = sedc.SEDC(lin, preset="smoke", guidance="paper")
    paper.adopt(sedc.SEDC(lin, preset="smoke", guidance="paper").fit(lin.dataset(8, seed=0)))
    xp = paper.sample(y0, yf, 0.0, seed=3)
    torch.testing.assert_close(paper.guidance_cost()(xp), (paper.controls(xp) ** 2).sum(dim=(1, 2)))
