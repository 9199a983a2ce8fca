"""`LinearSystem`: exact ZOH discretization and python-control round trip."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import dynamics


def _random_system(seed: int, n: int = 3, m: int = 2, dt: float = 0.1) -> dynamics.LinearSystem:
    rng = np.random.default_rng(seed)
    return dynamics.LinearSystem(rng.normal(size=(n, n)), rng.normal(size=(n, m)), dt=dt, horizon=10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_discretize_equals_exponential_formula(seed: int) -> None:
    system = _random_system(seed)
    Ad, Bd = system.discretize()
    np.testing.assert_allclose(Ad, scipy.linalg.expm(system.A * system.dt), rtol=1e-12, atol=1e-13)
    # B_d = int_0^dt e^{A s} ds B by adaptive quadrature
    integral, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(system.A * s), 0.0, system.dt, epsabs=1e-14)
    np.testing.assert_allclose(Bd, integral @ system.B, rtol=1e-10, atol=1e-13)
    # and python-control's zero-order hold
    dss = control.c2d(system.to_statespace(), system.dt, method="zoh")
    np.testing.assert_allclose(Bd, dss.B, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("name", ["rank_deficient", "oscillator"])
def test_discrete_steps_match_simulation(name: str) -> None:
    """RK4 (`simulate`) against the exact zero-order hold over the horizon: within 5e-10 of the
    largest state (the README's "about 2e-10")."""
    system = dynamics.make(name)
    Ad, Bd = system.discretize()
    data = system.dataset(20, seed=0, cache=False)
    y = data.y[:, 0]
    for t in range(system.horizon):
        y = y @ Ad.T + data.u[:, t] @ Bd.T
        np.testing.assert_allclose(y, data.y[:, t + 1], rtol=0, atol=5e-10 * np.abs(data.y[:, t + 1]).max())


def test_statespace_round_trip() -> None:
    system = _random_system(4)
    ss = system.to_statespace()
    assert isinstance(ss, control.StateSpace)
    back = dynamics.LinearSystem.from_statespace(ss, dt=system.dt, horizon=system.horizon)
    np.testing.assert_array_equal(back.A, system.A)
    np.testing.assert_array_equal(back.B, system.B)
    np.testing.assert_array_equal(ss.C, np.eye(3))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(-3, 3), st.floats(-3, 3))
def test_superposition(seed: int, a: float, b: float) -> None:
    """A linear system's response is linear in (y0, u)."""
    system = _random_system(seed % 7, dt=0.05)
    rng = np.random.default_rng(seed)
    y1, y2 = rng.normal(size=(2, 1, 3))
    u1, u2 = rng.normal(size=(2, 1, 10, 2))
    lhs = system.simulate(a * y1 + b * y2, a * u1 + b * u2)
    rhs = a * system.simulate(y1, u1) + b * system.simulate(y2, u2)
    np.testing.assert_allclose(lhs, rhs, atol=1e-9 * (1 + np.abs(rhs).max()))


def test_linear_cards_are_linear_systems() -> None:
    rd = dynamics.make("rank_deficient")
    assert isinstance(rd, dynamics.LinearSystem) and np.linalg.matrix_rank(rd.B) == 1
    assert isinstance(dynamics.make("oscillator"), dynamics.LinearSystem)
    assert not isinstance(dynamics.make("oscillator_cubic"), dynamics.LinearSystem)


def test_discrete_statespace_is_refused_with_the_conversion() -> None:
    """A discrete StateSpace is not read as continuous (its A_d would become expm(A_d dt)):
    it is refused, and the message names the conversion."""
    dss = control.c2d(_random_system(5).to_statespace(), 0.1, method="zoh")
    with pytest.raises(ValueError, match=r"discrete-time one with dt = 0.1 s.*LinearSystem.from_discrete\(ss.A, ss.B, dt=ss.dt"):
        dynamics.LinearSystem.from_statespace(dss)
    with pytest.raises(ValueError, match=r"unspecified sampling time \(dt=True\)"):
        dynamics.LinearSystem.from_statespace(control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True))


@pytest.mark.parametrize("seed", [0, 6])
def test_from_discrete_round_trips_a_sampled_system(seed: int) -> None:
    """The conversion the refusal names: the continuous system is recovered, and its exact
    discretization gives back the discrete matrices to rounding error."""
    system = _random_system(seed)
    dss = control.c2d(system.to_statespace(), system.dt, method="zoh")
    back = dynamics.LinearSystem.from_discrete(dss.A, dss.B, dt=dss.dt, horizon=system.horizon)
    Ad, Bd = back.discretize()
    np.testing.assert_allclose(Ad, dss.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Bd, dss.B, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.A, system.A, atol=1e-9)
    np.testing.assert_allclose(back.B, system.B, atol=1e-9)


def test_from_discrete_refuses_a_matrix_no_sampling_gives() -> None:
    with pytest.raises(ValueError, match=r"eigenvalue\(s\) -0.5 on the closed negative real axis"):
        dynamics.LinearSystem.from_discrete([[-0.5]], [[1.0]], dt=0.1)


def test_transfer_function_goes_through_control_ss() -> None:
    """1/(s² + 0.5 s + 1) as a transfer function: the realisation of control.ss, whose
    characteristic polynomial is the denominator."""
    tf = control.tf([1.0], [1.0, 0.5, 1.0])
    system = dynamics.LinearSystem.from_statespace(tf, dt=0.05, horizon=40)
    ss = control.ss(tf)
    np.testing.assert_array_equal(system.A, ss.A)
    np.testing.assert_array_equal(system.B, ss.B)
    np.testing.assert_allclose(np.poly(system.A), [1.0, 0.5, 1.0], atol=1e-12)
    assert (system.dt, system.horizon) == (0.05, 40)
    with pytest.raises(ValueError, match=r"needs a control.StateSpace or control.TransferFunction; got ndarray"):
        dynamics.LinearSystem.from_statespace(np.eye(2))
