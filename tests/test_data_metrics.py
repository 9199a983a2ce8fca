"""`Trajectories`, the metrics and bad input at the public boundary."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import dynamics
from dynamics.metrics import energy, evaluate, target_loss


def _traj(n: int = 10) -> dynamics.Trajectories:
    rng = np.random.default_rng(0)
    return dynamics.Trajectories(rng.normal(size=(n, 6, 2)), rng.normal(size=(n, 5, 1)))


def test_save_load_round_trip(tmp_path) -> None:
    data = _traj()
    path = data.save(tmp_path / "sub" / "d.npz")
    back = dynamics.Trajectories.load(path)
    np.testing.assert_array_equal(back.y, data.y)
    np.testing.assert_array_equal(back.u, data.u)
    assert [p.name for p in path.parent.iterdir()] == ["d.npz"]  # no temporary left behind


def test_load_refuses_foreign_file(tmp_path) -> None:
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="expected arrays 'y' and 'u'"):
        dynamics.Trajectories.load(tmp_path / "x.npz")


@settings(max_examples=30, deadline=None)
@given(st.floats(0.01, 1.0), st.integers(0, 100))
def test_subset_size_and_membership(fraction: float, seed: int) -> None:
    data = _traj(37)
    sub = data.subset(fraction, seed)
    assert len(sub) == max(1, round(fraction * 37))
    rows = {tuple(r) for r in data.u.reshape(37, -1)}
    assert all(tuple(r) in rows for r in sub.u.reshape(len(sub), -1))
    assert len({tuple(r) for r in sub.u.reshape(len(sub), -1)}) == len(sub)  # no repeats
    np.testing.assert_array_equal(sub.u, data.subset(fraction, seed).u)


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5, float("nan")])
def test_subset_rejects_bad_fraction(fraction: float) -> None:
    with pytest.raises(ValueError, match="fraction must lie in"):
        _traj().subset(fraction)


def test_trajectories_reject_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match=r"y \(n, T\+1, N\)"):
        dynamics.Trajectories(np.zeros((3, 5, 2)), np.zeros((3, 5, 1)))
    with pytest.raises(ValueError, match="shape"):
        dynamics.Trajectories(np.zeros((3, 5)), np.zeros((3, 4, 1)))


def test_trajectories_refuse_bad_start_states() -> None:
    """``x0`` must hold one full start state per trajectory, (n, N_state); a dataset with start
    states and one without cannot be concatenated (the result would hold starts for only some
    rows). Each ValueError names what was expected."""
    y, u = np.zeros((3, 6, 2)), np.zeros((3, 5, 1))
    with pytest.raises(ValueError, match=r"Trajectories needs x0 of shape \(n, N_state\) with n = 3; got \(2, 4\)"):
        dynamics.Trajectories(y, u, x0=np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"Trajectories needs x0 of shape \(n, N_state\) with n = 3; got \(3,\)"):
        dynamics.Trajectories(y, u, x0=np.zeros(3))
    with_x0, without = dynamics.Trajectories(y, u, x0=np.ones((3, 4))), dynamics.Trajectories(y, u)
    for a, b in ((with_x0, without), (without, with_x0)):
        with pytest.raises(ValueError, match="concat needs both datasets with full start states x0, or neither"):
            a.concat(b)
    np.testing.assert_array_equal(with_x0.concat(with_x0).x0, np.ones((6, 4)))


@pytest.mark.parametrize("backend", [np.asarray, torch.as_tensor])
def test_metrics_refuse_mismatched_shapes(backend) -> None:
    """`target_loss` needs y_T and yf of one shape (B, N), `energy` controls (B, T, M), with
    NumPy arrays and torch tensors alike; each ValueError gives the shapes expected and got."""
    with pytest.raises(ValueError, match=r"target_loss needs y_T and yf of equal shape \(B, N\); got \(2, 3\) and \(2, 2\)"):
        target_loss(backend(np.zeros((2, 3))), backend(np.zeros((2, 2))))
    with pytest.raises(ValueError, match=r"target_loss needs y_T and yf of equal shape \(B, N\); got \(3,\) and \(3,\)"):
        target_loss(backend(np.zeros(3)), backend(np.zeros(3)))
    with pytest.raises(ValueError, match=r"energy needs u of shape \(B, T, M\); got \(4, 5\)"):
        energy(backend(np.zeros((4, 5))), 0.1)


def test_metrics_known_values_numpy_and_torch() -> None:
    y_T = np.array([[1.0, 2.0], [0.0, 0.0]])
    yf = np.array([[0.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(target_loss(y_T, yf), [2.5, 1.0])
    u = np.ones((2, 4, 3))
    np.testing.assert_allclose(energy(u, dt=0.5), [6.0, 6.0])
    np.testing.assert_allclose(energy(u, dt=0.5, dx=0.1), [0.6, 0.6])
    t = target_loss(torch.tensor(y_T), torch.tensor(yf))
    assert isinstance(t, torch.Tensor)
    np.testing.assert_allclose(t.numpy(), [2.5, 1.0])
    assert isinstance(energy(torch.ones(2, 4, 3), 0.5), torch.Tensor)


def test_evaluate_resimulates() -> None:
    system = dynamics.make("oscillator")
    data = system.dataset(4, seed=0, cache=False)
    res = evaluate(system, data.y[:, 0], data.y[:, -1], data.u)
    np.testing.assert_allclose(res["target_loss"], 0.0, atol=1e-24)
    np.testing.assert_allclose(res["energy"], 0.1 * (data.u**2).sum((1, 2)))
    res = evaluate(system, data.y[:, 0], data.y[:, -1] + 1.0, data.u)
    np.testing.assert_allclose(res["target_loss"], 1.0, atol=1e-12)


# ----------------------------------------------------------------------------- bad input
def test_unknown_system_and_parameter() -> None:
    with pytest.raises(ValueError, match="unknown system 'pendulm'.*pendulum"):
        dynamics.make("pendulm")
    with pytest.raises(ValueError, match="unknown parameter.*gama.*valid parameters: n=8, gamma=1.0"):
        dynamics.make("kuramoto", gama=2.0)
    with pytest.raises(ValueError, match="n >= 2"):
        dynamics.make("kuramoto", n=1)
    with pytest.raises(ValueError, match="dt must be a positive"):
        dynamics.make("pendulum", dt=-0.1)


@pytest.mark.parametrize("name", ["kuramoto", "burgers", "swing39"])
def test_simulate_rejects_bad_input(name: str) -> None:
    system = dynamics.make(name)
    N, M, T = system.state_dim, system.control_dim, system.horizon
    good_y, good_u = np.zeros((2, N)), np.zeros((2, T, M))
    with pytest.raises(ValueError, match=rf"y0 must have shape \(B, {N}\).*got shape \({N},\)"):
        system.simulate(np.zeros(N), good_u)
    with pytest.raises(ValueError, match=rf"y0 must have shape \(B, {N}\).*got shape \(2, {N + 1}\)"):
        system.simulate(np.zeros((2, N + 1)), good_u)
    with pytest.raises(ValueError, match=rf"u must have shape \(B, T, {M}\).*got shape \(2, {T}, {M + 1}\)"):
        system.simulate(good_y, np.zeros((2, T, M + 1)))
    with pytest.raises(ValueError, match="u has batch size 3 but y0 has batch size 2"):
        system.simulate(good_y, np.zeros((3, T, M)))
    bad = good_u.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="u must be finite"):
        system.simulate(good_y, bad)
    with pytest.raises(ValueError, match="y0 must be finite"):
        system.simulate(torch.full((2, N), float("inf")), torch.as_tensor(good_u))
    with pytest.raises(ValueError, match=rf"u must have shape \(2, {M}\)"):
        system.step(good_y, good_u)


def test_dataset_rejects_bad_count_and_seed() -> None:
    system = dynamics.make("oscillator")
    with pytest.raises(ValueError, match="n must be a positive int"):
        system.dataset(0)
    with pytest.raises(ValueError, match="seed must be a non-negative int"):
        system.tasks(3, seed=-1)


def test_linear_system_rejects_bad_matrices() -> None:
    with pytest.raises(ValueError, match=r"A must be a square \(N, N\) matrix; got shape \(2, 3\)"):
        dynamics.LinearSystem(np.zeros((2, 3)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"B must have shape \(2, M\)"):
        dynamics.LinearSystem(np.zeros((2, 2)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="finite"):
        dynamics.LinearSystem(np.full((2, 2), np.nan), np.zeros((2, 1)))
