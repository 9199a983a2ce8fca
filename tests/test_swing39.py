"""`swing39`: power-flow equilibrium, fault scenarios, package data."""

from __future__ import annotations

import numpy as np

import dynamics
from dynamics.ops import NumpyOps
from dynamics.swing39 import load_constants


def test_power_flow_residual_at_equilibrium() -> None:
    system = dynamics.make("swing39")
    assert system.power_flow_residual() <= 1e-9
    # the field vanishes at y = 0 with zero control
    f = system.rhs(np.zeros((1, 18)), np.zeros((1, 9)), NumpyOps)
    assert np.max(np.abs(f)) <= 1e-12


def test_zero_control_from_equilibrium_stays() -> None:
    system = dynamics.make("swing39")
    y = system.simulate(np.zeros((2, 18)), np.zeros((2, system.horizon, 9)))
    assert np.max(np.abs(y)) <= 1e-12


def test_fault_tasks() -> None:
    system = dynamics.make("swing39")
    y0, yf = system.tasks(8, seed=0)
    assert y0.shape == yf.shape == (8, 18)
    assert np.all(yf == 0.0)
    assert np.all(np.abs(y0).max(axis=1) > 1e-3)
    # a longer fault pushes the machines further from synchrony
    short, long_ = system.fault_state(np.array([0.05, 0.2]))
    assert np.linalg.norm(long_[9:]) > np.linalg.norm(short[9:])
    np.testing.assert_allclose(system.fault_state(np.array([0.0])), 0.0, atol=0)


def test_package_data_and_shapes() -> None:
    c = load_constants()
    assert len(c["M"]) == 10 and np.asarray(c["Y_faulton"]["B"]).shape == (10, 10)
    system = dynamics.make("swing39")
    assert (system.state_dim, system.control_dim, system.horizon, system.dt) == (18, 9, 32, 0.05)
    assert system.angular == tuple(range(9))


def test_swing_field_matches_elementwise_sum() -> None:
    system = dynamics.make("swing39")
    rng = np.random.default_rng(0)
    y = rng.normal(scale=0.3, size=(1, 18))
    u = rng.normal(size=(1, 9))
    c = load_constants()
    G, B = np.asarray(c["Y_prefault"]["G"]), np.asarray(c["Y_prefault"]["B"])
    E, P, M, D = (np.asarray(c[k]) for k in ("E", "P_mech", "M", "D"))
    th = np.concatenate([[0.0], system.theta_eq + y[0, :9]])
    om = np.concatenate([[0.0], y[0, 9:]])
    expect = []
    for i in range(1, 10):
        pe = sum(E[i] * E[j] * (G[i, j] * np.cos(th[i] - th[j]) + B[i, j] * np.sin(th[i] - th[j])) for j in range(10))
        expect.append((P[i] - D[i] * om[i] - pe + u[0, i - 1]) / M[i])
    f = system.rhs(y, u, NumpyOps)[0]
    np.testing.assert_allclose(f[:9], y[0, 9:], atol=1e-14)
    np.testing.assert_allclose(f[9:], expect, rtol=1e-12, atol=1e-12)
