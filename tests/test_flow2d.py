"""The periodic 2-D Navier–Stokes building blocks (`dynamics.flow2d`) against known answers."""

from __future__ import annotations

import math

import pytest
import torch

from dynamics import flow2d


def _random_field(grid: flow2d.PeriodicGrid, B: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, grid.ny, grid.nx, generator=g, dtype=torch.float64),
            torch.randn(B, grid.ny, grid.nx, generator=g, dtype=torch.float64))


def test_projection_is_divergence_free_idempotent_and_removes_gradients() -> None:
    grid = flow2d.PeriodicGrid(32, 24, lx=2.0, ly=1.5)
    u, v = _random_field(grid, 3)
    un, vn, _ = grid.project(u, v)
    assert grid.divergence(un, vn).abs().max() < 1e-12
    again = grid.project(un, vn)
    torch.testing.assert_close(again[0], un, rtol=0, atol=1e-13)
    torch.testing.assert_close(again[1], vn, rtol=0, atol=1e-13)
    torch.testing.assert_close(un.mean(dim=(1, 2)), u.mean(dim=(1, 2)), rtol=0, atol=1e-13)  # mean flow kept
    # a pure gradient (of a smooth periodic potential) is removed entirely, its pressure recovered
    phi = torch.sin(2 * math.pi * grid.x / grid.lx) * torch.cos(2 * math.pi * grid.y / grid.ly)
    gx = (2 * math.pi / grid.lx) * torch.cos(2 * math.pi * grid.x / grid.lx) * torch.cos(2 * math.pi * grid.y / grid.ly)
    gy = -(2 * math.pi / grid.ly) * torch.sin(2 * math.pi * grid.x / grid.lx) * torch.sin(2 * math.pi * grid.y / grid.ly)
    h = 0.1
    un, vn, p = grid.project(gx[None], gy[None], h)
    assert un.abs().max() < 1e-12 and vn.abs().max() < 1e-12
    torch.testing.assert_close(p[0], phi / h, rtol=0, atol=1e-11)  # ∇p = −(u_new − u)/h = ∇φ / h


def _taylor_green(n: int, h: float, nu: float = 0.05, t_end: float = 1.0, scheme: str = "maccormack") -> float:
    """Max error of u after ``t_end`` against the exact decay exp(−2νt) of the Taylor–Green
    vortex u = sin x cos y, v = −cos x sin y on [0, 2π)² (a steady Euler flow)."""
    grid = flow2d.PeriodicGrid(n, n, lx=2 * math.pi, ly=2 * math.pi)
    u0 = torch.sin(grid.x) * torch.cos(grid.y)
    u, v = u0[None].clone(), (-torch.cos(grid.x) * torch.sin(grid.y))[None].clone()
    for _ in range(round(t_end / h)):
        u, v = grid.advect((u, v), u, v, h, scheme=scheme)
        u, v = grid.diffuse(u, nu, h), grid.diffuse(v, nu, h)
        u, v, _ = grid.project(u, v)
    return (u[0] - math.exp(-2 * nu * t_end) * u0).abs().max().item()


def test_taylor_green_vortex_decays_at_the_exact_rate() -> None:
    coarse = _taylor_green(64, 0.02)
    fine = _taylor_green(64, 0.01)
    assert coarse < 6e-3 and fine < 0.6 * coarse, (coarse, fine)  # first order in h
    # bilinear interpolation alone diffuses at |u| dx / 2, comparable to ν = 0.05 here
    assert _taylor_green(64, 0.01, scheme="linear") > 10 * fine


def test_advection_by_whole_cells_is_an_exact_shift() -> None:
    grid = flow2d.PeriodicGrid(16, 8, lx=1.6, ly=0.8)
    f, _ = _random_field(grid, 2)
    u = torch.full_like(f, 3 * grid.dx / 0.5)  # 3 cells in x over h = 0.5
    v = torch.full_like(f, -2 * grid.dy / 0.5)  # 2 cells back in y
    (g,) = grid.advect((f,), u, v, 0.5)
    torch.testing.assert_close(g, torch.roll(f, shifts=(-2, 3), dims=(1, 2)), rtol=0, atol=1e-12)


def test_brinkman_drives_the_body_region_to_the_body_velocity() -> None:
    grid = flow2d.PeriodicGrid(16, 16)
    u, v = _random_field(grid, 1)
    chi = ((grid.x - 0.5) ** 2 + (grid.y - 0.5) ** 2 < 0.2**2).to(torch.float64)[None]
    ub, vb = torch.full_like(u, 0.7), torch.full_like(u, -0.2)
    pu, pv = flow2d.penalize(u, v, chi, ub, vb, h=0.01, eta=1e-9)
    inside = chi[0] > 0
    assert (pu[0][inside] - 0.7).abs().max() < 1e-6 and (pv[0][inside] + 0.2).abs().max() < 1e-6
    torch.testing.assert_close(pu[0][~inside], u[0][~inside], rtol=0, atol=0)
    with pytest.raises(ValueError, match="eta must be positive"):
        flow2d.penalize(u, v, chi, ub, vb, h=0.01, eta=0.0)


def test_a_batch_equals_its_rows_alone() -> None:
    grid = flow2d.PeriodicGrid(16, 12)
    u, v = _random_field(grid, 3, seed=4)
    u, v, _ = grid.project(u, v)
    chi = (grid.x < 0.3).to(torch.float64)[None].expand(3, -1, -1)
    bu, bv, bp = flow2d.step(grid, u, v, 0.01, 0.02, chi=chi)
    for b in range(3):
        ru, rv, rp = flow2d.step(grid, u[b : b + 1], v[b : b + 1], 0.01, 0.02, chi=chi[b : b + 1])
        torch.testing.assert_close(bu[b : b + 1], ru, rtol=0, atol=1e-14)
        torch.testing.assert_close(bp[b : b + 1], rp, rtol=0, atol=1e-12)


def test_the_step_is_differentiable_in_the_body_velocity() -> None:
    grid = flow2d.PeriodicGrid(8, 8)
    u, v = _random_field(grid, 1, seed=5)
    u, v = 0.1 * u, 0.1 * v
    chi = (torch.sin(2 * math.pi * grid.x) > 0.5).to(torch.float64)[None]

    def kinetic(ub: torch.Tensor) -> torch.Tensor:
        nu_, nv_, _ = flow2d.step(grid, u, v, 0.01, 0.05, chi=chi, ub=ub, vb=torch.zeros_like(ub), eta=0.05)
        return (nu_**2 + nv_**2).sum()

    ub = (0.1 * torch.ones_like(u)).requires_grad_(True)
    assert torch.autograd.gradcheck(kinetic, (ub,), eps=1e-6, atol=1e-6)


def test_bad_grid_raises() -> None:
    with pytest.raises(ValueError, match="nx must be an int >= 4"):
        flow2d.PeriodicGrid(3, 8)
    with pytest.raises(ValueError, match="ly must be a positive finite number"):
        flow2d.PeriodicGrid(8, 8, ly=-1.0)


# ----------------------------------------------------------------------------- the two-wing body
def _body(n: int = 128) -> tuple[flow2d.PeriodicGrid, flow2d.TwoWingBody]:
    grid = flow2d.PeriodicGrid(2 * n, n, lx=2.0, ly=1.0)
    return grid, flow2d.TwoWingBody(grid, hinge=(0.5, 0.5), length=0.27, thickness=0.035)


def test_wings_have_the_ellipses_area_and_mirror_symmetry() -> None:
    theta = torch.tensor([0.6, 0.9], dtype=torch.float64)
    exact = 2 * math.pi * (0.27 / 2) * (0.035 / 2)
    errors = []
    for n in (128, 256):  # the smoothed mask's area converges to the two ellipses' (1.13, 1.03 here)
        grid, body = _body(n)
        chi, ub, vb = body.fields(theta, torch.tensor([1.5, -0.5], dtype=torch.float64))
        errors.append((chi.sum(dim=(1, 2)) * grid.dx * grid.dy / exact - 1).abs().max().item())
    assert errors[1] < 0.04 and errors[1] < errors[0] / 3, errors
    # the hinge sits on the cell boundary y = 0.5: mirroring is flipping the rows
    torch.testing.assert_close(chi, torch.flip(chi, dims=(1,)), rtol=0, atol=1e-12)
    # the body's velocity where it acts (χ u_b: the penalisation's target momentum) mirrors too
    torch.testing.assert_close(chi * ub, torch.flip(chi * ub, dims=(1,)), rtol=0, atol=1e-12)
    torch.testing.assert_close(chi * vb, -torch.flip(chi * vb, dims=(1,)), rtol=0, atol=1e-12)


def test_wings_rotate_rigidly_about_the_hinge() -> None:
    grid, body = _body(256)
    theta, omega = 0.6, 1.5
    chi, ub, vb = body.fields(torch.tensor([theta], dtype=torch.float64), torch.tensor([omega], dtype=torch.float64))
    inside = chi[0] > 0.99
    upper = inside & (grid.y > 0.5)
    rx, ry = grid.x - 0.5, grid.y - 0.5
    torch.testing.assert_close(ub[0][upper], -omega * ry[upper], rtol=0, atol=1e-12)
    torch.testing.assert_close(vb[0][upper], omega * rx[upper], rtol=0, atol=1e-12)
    # the upper wing's cells lie along the direction θ from the hinge
    angle = torch.atan2(ry[upper], rx[upper])
    assert (angle - theta).abs().max() < 0.1


def test_sponge_and_body_force() -> None:
    grid, body = _body(32)
    s = flow2d.sponge(grid, 0.2)
    assert s.min() >= 0 and s.max() <= 1 and s[:, 0].min() == 1 and s[:, grid.nx // 2].max() < 1e-30
    chi, ub, vb = body.fields(torch.tensor([0.6], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64))
    u, v = torch.full_like(chi, 0.3), torch.zeros_like(chi)
    fx, fy = flow2d.body_force(grid, u, v, chi, ub, vb, h=0.01, eta=1e-9)
    # a body held in a uniform stream takes all of the stream's momentum inside it in one step
    expected = 0.3 / 0.01 * (chi / (chi + 1e-7)).sum() * grid.dx * grid.dy
    torch.testing.assert_close(fx, expected.reshape(1), rtol=1e-3, atol=0)
    assert abs(fy.item()) < 1e-9 * abs(fx.item())  # the mirror-symmetric body feels no lift
    with pytest.raises(ValueError, match="sponge width must lie in"):
        flow2d.sponge(grid, 1.0)
    with pytest.raises(ValueError, match="need 0 < thickness < length"):
        flow2d.TwoWingBody(grid, (0.5, 0.5), length=0.1, thickness=0.2)
