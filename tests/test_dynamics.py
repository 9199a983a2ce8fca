"""The system cards: integrators against scipy, CasADi against the simulator, data streams."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import torch

import dynamics
from dynamics.base import TASK_STREAM
from dynamics.ops import NumpyOps

ODE_SYSTEMS = [n for n in dynamics.names() if n != "burgers"]


def _solve_ivp_reference(system: dynamics.ControlSystem, y0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per-trajectory DOP853 (rtol 1e-10) under the same held controls, interval by interval."""
    out = np.empty((y0.shape[0], u.shape[1] + 1, system.state_dim))
    for b in range(y0.shape[0]):
        y = y0[b].copy()
        out[b, 0] = y
        for t in range(u.shape[1]):
            ut = u[b, t][None]
            f = lambda _s, z: system.rhs(z[None], ut, NumpyOps)[0]  # noqa: E731
            sol = scipy.integrate.solve_ivp(f, (0.0, system.dt), y, method="DOP853", rtol=1e-10, atol=1e-12)
            y = sol.y[:, -1]
            out[b, t + 1] = y
    return out


@pytest.mark.parametrize("name", ODE_SYSTEMS)
def test_simulate_matches_solve_ivp(name: str) -> None:
    system = dynamics.make(name)
    data = system.dataset(3, seed=1, cache=False)
    ref = _solve_ivp_reference(system, data.y[:, 0], data.u)
    assert np.max(np.abs(data.y - ref)) <= 1e-6


def test_hand_built_linear_system_matches_solve_ivp() -> None:
    rng = np.random.default_rng(3)
    system = dynamics.LinearSystem(rng.normal(size=(3, 3)), rng.normal(size=(3, 2)), dt=0.05, horizon=12)
    data = system.dataset(2, seed=0, cache=False)
    assert np.max(np.abs(data.y - _solve_ivp_reference(system, data.y[:, 0], data.u))) <= 1e-6


@pytest.mark.parametrize("name", dynamics.names())
def test_casadi_step_matches_simulate(name: str) -> None:
    system = dynamics.make(name)
    data = system.dataset(2, seed=2, cache=False)
    step = system.casadi_step()
    for b in range(2):
        for t in (0, system.horizon - 1):
            got = np.asarray(step(data.y[b, t], data.u[b, t])).ravel()
            assert np.max(np.abs(got - data.y[b, t + 1])) <= 1e-10


@pytest.mark.parametrize("name", dynamics.names())
def test_torch_and_numpy_agree_and_batch_of_one(name: str) -> None:
    system = dynamics.make(name)
    data = system.dataset(2, seed=0, cache=False)
    y_np = system.simulate(data.y[:1, 0], data.u[:1])
    assert isinstance(y_np, np.ndarray) and y_np.shape == (1, system.horizon + 1, system.state_dim)
    y_t = system.simulate(torch.as_tensor(data.y[:1, 0]), torch.as_tensor(data.u[:1]))
    assert isinstance(y_t, torch.Tensor) and y_t.dtype == torch.float64
    np.testing.assert_allclose(y_t.numpy(), y_np, rtol=0, atol=1e-12)
    np.testing.assert_allclose(y_np, data.y[:1], rtol=0, atol=1e-12)
    step = system.step(data.y[:1, 0], data.u[:1, 0])
    np.testing.assert_allclose(step, y_np[:, 1], rtol=0, atol=1e-12)


def test_torch_simulation_is_differentiable() -> None:
    system = dynamics.make("pendulum")
    u = torch.zeros(2, system.horizon, 1, dtype=torch.float64, requires_grad=True)
    y = system.simulate(torch.tensor([[0.1, 0.0], [-0.2, 0.1]], dtype=torch.float64), u)
    y[:, -1].pow(2).sum().backward()
    assert u.grad is not None and torch.isfinite(u.grad).all() and u.grad.abs().sum() > 0


@pytest.mark.parametrize("name", dynamics.names())
def test_dataset_and_tasks_reproducible_and_disjoint(name: str) -> None:
    system = dynamics.make(name)
    n = 4
    a = system.dataset(n, seed=5)
    b = system.dataset(n, seed=5, cache=False)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)
    assert a.y.shape == (n, system.horizon + 1, system.state_dim)
    assert a.u.shape == (n, system.horizon, system.control_dim)
    y0, yf = system.tasks(n, seed=5)
    y0b, yfb = system.tasks(n, seed=5)
    np.testing.assert_array_equal(y0, y0b)
    np.testing.assert_array_equal(yf, yfb)
    assert y0.shape == yf.shape == (n, system.state_dim)
    # no task start equals any training start (disjoint random streams)
    dist = np.abs(y0[:, None, :] - a.y[None, :, 0, :]).max(-1)
    assert dist.min() > 1e-9
    assert not np.array_equal(system.dataset(n, seed=6, cache=False).u, a.u)


def test_dataset_cache_written_and_reused(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("SEDC_CACHE_DIR", str(tmp_path))
    system = dynamics.make("kuramoto", n=4)
    first = system.dataset(7, seed=1)
    files = list(tmp_path.glob("kuramoto-*-n7-seed1.npz"))
    assert len(files) == 1
    other = dynamics.make("kuramoto", n=4, gamma=2.0).dataset(7, seed=1)
    assert len(list(tmp_path.glob("kuramoto-*.npz"))) == 2  # parameters enter the key
    assert not np.array_equal(first.y, other.y)
    np.testing.assert_array_equal(system.dataset(7, seed=1).y, first.y)


@pytest.mark.parametrize("name", dynamics.names())
def test_cache_key_is_stable_across_use(name: str) -> None:
    """A system's cache key does not move when it is used (simulation, tasks), so a dataset
    written once is found again, and equal systems share it."""
    system = dynamics.make(name)
    key = system.cache_key("data", 3, 0)
    y0, _ = system.tasks(2, seed=0)
    system.simulate(y0, np.zeros((2, system.horizon, system.control_dim)))
    assert system.cache_key("data", 3, 0) == key == dynamics.make(name).cache_key("data", 3, 0)


def test_cache_key_tells_apart_what_params_leave_out() -> None:
    """Settings outside ``params`` that change the data (a linear system's substeps, a
    polynomial oscillator's power) and a different class of the same name give other keys."""
    from dynamics.oscillator import PolynomialOscillator

    A, B = [[0.0, 1.0], [-1.0, -0.5]], [[0.0], [1.0]]
    assert dynamics.LinearSystem(A, B).cache_key("data", 5, 0) != dynamics.LinearSystem(A, B, substeps=20).cache_key("data", 5, 0)
    assert PolynomialOscillator(2).cache_key("data", 5, 0) != PolynomialOscillator(3).cache_key("data", 5, 0)

    class Other(dynamics.LinearSystem):
        """The same system as a subclass of another name."""

    assert Other(A, B).cache_key("data", 5, 0) != dynamics.LinearSystem(A, B).cache_key("data", 5, 0)


def test_code_digest_of_a_class_without_a_source_file_reads_its_compiled_code() -> None:
    """A system class compiled from a string (a notebook cell) has no file to read: its digest
    comes from its functions' compiled code, so an edited ``rhs`` still gives another digest,
    and the same code the same one."""
    from dynamics.base import code_digest

    def compiled(body: str) -> type:
        ns = {"__name__": "cell", "ControlSystem": dynamics.ControlSystem}
        exec(compile(f"class Mine(ControlSystem):\n    def rhs(self, y, u, ns):\n        return {body}\n", "<cell>", "exec"), ns)
        return ns["Mine"]

    assert code_digest(compiled("y + u")) == code_digest(compiled("y + u")) != code_digest(compiled("-y + u"))


def test_editing_ones_own_system_retires_its_cached_data(tmp_path, monkeypatch) -> None:
    """A system written in one's own module: after its ``rhs`` is edited, ``dataset`` draws
    the data afresh instead of returning what the old code cached (the cache key holds the
    module's source, `dynamics.base.code_digest`)."""
    import importlib
    import sys

    monkeypatch.setenv("SEDC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.syspath_prepend(str(tmp_path))
    source = """
import numpy as np
from dynamics.base import ControlSystem


class Mine(ControlSystem):
    name = "mine"
    state_dim, control_dim, horizon, dt = 1, 1, 4, 0.1

    def __init__(self):
        self.params = {}

    def rhs(self, y, u, ns):
        return GAIN * y + u

    def _sample_initial(self, rng, n):
        return rng.uniform(-1, 1, size=(n, 1))

    def _sample_controls(self, rng, n):
        return rng.standard_normal((n, self.horizon, 1))
"""
    module = tmp_path / "mine_system.py"
    module.write_text("GAIN = -1.0\n" + source)
    first = importlib.import_module("mine_system").Mine().dataset(3, seed=0)
    module.write_text("GAIN = +1.0\n" + source)
    sys.modules.pop("mine_system")
    importlib.invalidate_caches()
    edited = importlib.import_module("mine_system").Mine()
    again = edited.dataset(3, seed=0)
    sys.modules.pop("mine_system")
    assert len(list((tmp_path / "cache").glob("mine-*-n3-seed0.npz"))) == 2
    np.testing.assert_array_equal(first.u, again.u)  # the same draws ...
    assert not np.allclose(first.y, again.y)  # ... through the edited dynamics
    np.testing.assert_array_equal(again.y, edited.dataset(3, seed=0, cache=False).y)


@pytest.mark.parametrize("name", dynamics.names())
def test_task_ends_are_reachable_by_the_data_distribution(name: str) -> None:
    """`ControlSystem.tasks` draws the start and end of held-out random trajectories: regenerated
    from the task stream of the seed (``SeedSequence(seed, spawn_key=(TASK_STREAM,))``, initial states then
    controls of the data distribution), y0 is their start and yf their simulated end, so every
    task is reachable by some control. swing39 has tasks of its own: y0 the fault-cleared
    state at a clearing time drawn from the same stream, yf the equilibrium 0."""
    system = dynamics.make(name)
    y0, yf = system.tasks(3, seed=0)
    assert np.isfinite(y0).all() and np.isfinite(yf).all()
    rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(TASK_STREAM,)))
    if name == "swing39":
        np.testing.assert_array_equal(y0, system.fault_state(rng.uniform(0.05, 0.2, size=3)))
        np.testing.assert_array_equal(yf, np.zeros_like(y0))
        return
    assert type(system).tasks is dynamics.ControlSystem.tasks, f"{name} has tasks of its own: test them here"
    start = system._sample_initial(rng, 3)
    u = system._sample_controls(rng, 3)
    y = system.simulate(start, u)
    np.testing.assert_array_equal(y0, start)
    np.testing.assert_allclose(yf, y[:, -1], rtol=1e-12, atol=1e-12)
    assert not np.allclose(yf, y0)  # the ends are states the controls moved to, not the starts


def test_kuramoto_parameters() -> None:
    system = dynamics.make("kuramoto", n=5, gamma=2.0)
    assert system.state_dim == system.control_dim == 5 and system.angular == tuple(range(5))
    # sync state with zero control stays put; a ring phase difference relaxes
    y = system.simulate(np.full((1, 5), 0.3), np.zeros((1, 15, 5)))
    np.testing.assert_allclose(y[0, -1], 0.3, atol=1e-14)
    theta = np.array([[0.0, 0.5, 0.0, 0.0, 0.0]])
    f = system.rhs(theta, np.zeros((1, 5)), NumpyOps)
    np.testing.assert_allclose(f[0], [2 * np.sin(0.5), -4 * np.sin(0.5), 2 * np.sin(0.5), 0, 0], atol=1e-15)


def test_oscillators_take_c() -> None:
    lin = dynamics.make("oscillator", c=0.2)
    assert isinstance(lin, dynamics.LinearSystem)
    np.testing.assert_allclose(lin.A, [[0, 1], [-0.8, -0.5]])
    cub = dynamics.make("oscillator_cubic", c=0.3)
    f = cub.rhs(np.array([[2.0, 1.0]]), np.array([[0.5]]), NumpyOps)
    np.testing.assert_allclose(f, [[1.0, -2.0 - 0.5 + 0.3 * 8 + 0.5]])
    quad = dynamics.make("oscillator_quadratic")
    f = quad.rhs(np.array([[2.0, 1.0]]), np.array([[0.0]]), NumpyOps)
    np.testing.assert_allclose(f, [[1.0, -2.0 - 0.5 + 0.5 * 4]])


def test_pendulum_and_nonaffine_fields() -> None:
    p = dynamics.make("pendulum")
    f = p.rhs(np.array([[np.pi / 2, 1.0]]), np.array([[2.0]]), NumpyOps)
    np.testing.assert_allclose(f, [[1.0, 9.81 - 0.1 + 2.0]])
    m = dynamics.make("nonaffine_mimo")
    f = m.rhs(np.array([[0.5, 1.0]]), np.array([[0.3, -0.2]]), NumpyOps)
    np.testing.assert_allclose(f, [[0.5, np.sin(0.5) - 0.5 + 0.09 - 0.04]])
    assert dynamics.make("rank_deficient").control_dim == 2


# ----------------------------------------------------------------------------- own systems
class _Saturated(dynamics.ControlSystem):
    """A pendulum with a tanh actuator, written as a user would (module-level: picklable)."""

    name, state_dim, control_dim, horizon, dt = "saturated", 2, 1, 12, 0.05

    def __init__(self, a: float = 1.5) -> None:
        self.a, self.params = float(a), {"a": float(a)}

    def rhs(self, y, u, ns):
        th, om = y[:, 0:1], y[:, 1:2]
        return ns.cat([om, -9.81 * ns.sin(th) + self.a * ns.tanh(u[:, 0:1] / self.a)])

    def _sample_initial(self, rng, n):
        return rng.uniform(-1, 1, size=(n, 2))

    def _sample_controls(self, rng, n):
        return rng.normal(0, 1, size=(n, self.horizon, 1))


class _Broadcasting(_Saturated):
    """Returns only the acceleration, shape (B, 1) for N = 2: broadcast, it would be wrong."""

    def rhs(self, y, u, ns):
        return -9.81 * ns.sin(y[:, 0:1]) + u[:, 0:1]


_X = np.array([[0.3, 1.7, 0.05], [0.9, 0.2, 1.2]])  # inside every function's domain (arcsin: |x| < 1 after /2)


@pytest.mark.parametrize("fn", dynamics.ops.UNARY)
def test_ops_unary_agree_in_numpy_torch_casadi(fn: str) -> None:
    import casadi as ca

    x = _X / 2 if fn in ("arcsin", "arccos") else _X
    want = getattr(dynamics.ops.NumpyOps, fn)(x)
    got_t = getattr(dynamics.ops.TorchOps, fn)(torch.tensor(x)).numpy()
    sym = ca.SX.sym("x", 1, 3)
    f = ca.Function("f", [sym], [getattr(dynamics.ops.CasadiOps, fn)(sym)])
    got_c = np.vstack([np.asarray(f(row[None])) for row in x])
    np.testing.assert_allclose(got_t, want, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(got_c, want, rtol=1e-14, atol=1e-15)
    assert want.shape == x.shape  # elementwise


def test_ops_binary_and_structure_agree() -> None:
    import casadi as ca

    a, b = _X, _X[::-1] - 0.5
    cases = {
        "arctan2": lambda ns, p, q: ns.arctan2(p, q), "minimum": lambda ns, p, q: ns.minimum(p, q),
        "maximum": lambda ns, p, q: ns.maximum(p, 0.4), "clip": lambda ns, p, q: ns.clip(p, 0.25, 1.0),
        "sum": lambda ns, p, q: ns.sum(p), "cat": lambda ns, p, q: ns.cat([p, q]),
        "matmul": lambda ns, p, q: ns.matmul(p, ns.const(np.arange(6.0).reshape(3, 2), p)),
    }
    np.testing.assert_allclose(cases["arctan2"](dynamics.ops.NumpyOps, a, b), np.arctan2(a, b))
    np.testing.assert_allclose(cases["sum"](dynamics.ops.NumpyOps, a, b), a.sum(1, keepdims=True))
    for name, f in cases.items():
        want = f(dynamics.ops.NumpyOps, a, b)
        got_t = f(dynamics.ops.TorchOps, torch.tensor(a), torch.tensor(b)).numpy()
        p, q = ca.SX.sym("p", 1, 3), ca.SX.sym("q", 1, 3)
        fc = ca.Function("f", [p, q], [f(dynamics.ops.CasadiOps, p, q)])
        got_c = np.vstack([np.asarray(fc(r[None], s[None])) for r, s in zip(a, b)])
        np.testing.assert_allclose(got_t, want, rtol=1e-14, err_msg=name)
        np.testing.assert_allclose(got_c, want, rtol=1e-14, err_msg=name)
    assert dynamics.ops.namespace_of(torch.zeros(1)) is dynamics.ops.TorchOps
    assert dynamics.ops.namespace_of(ca.SX.sym("x")) is dynamics.ops.CasadiOps
    assert dynamics.ops.namespace_of(np.zeros(1)) is dynamics.ops.NumpyOps


def test_own_system_works_everywhere() -> None:
    """A subclass written with the public namespace: NumPy, torch and CasADi give one model,
    and the data and tasks streams work on it."""
    system = _Saturated().validate()
    data = system.dataset(3, seed=0, cache=False)
    y_t = system.simulate(torch.tensor(data.y[:, 0]), torch.tensor(data.u))
    np.testing.assert_allclose(y_t.numpy(), data.y, atol=1e-12)
    step = system.casadi_step()
    np.testing.assert_allclose(np.asarray(step(data.y[0, 3], data.u[0, 3])).ravel(), data.y[0, 4], atol=1e-12)
    # the known answer at a point: θ'' = -g sin θ + a tanh(u / a)
    f = system.rhs(np.array([[0.5, 2.0]]), np.array([[3.0]]), dynamics.ops.NumpyOps)
    np.testing.assert_allclose(f, [[2.0, -9.81 * np.sin(0.5) + 1.5 * np.tanh(2.0)]])


def test_rhs_of_the_wrong_shape_is_refused() -> None:
    """An rhs returning (B, 1) for N = 2 raises instead of being broadcast into wrong dynamics,
    in every backend and in validate()."""
    bad = _Broadcasting()
    with pytest.raises(ValueError, match=r"must return dy/dt of shape \(B, N\) = \(3, 2\).*returned shape \(3, 1\)"):
        bad.simulate(np.zeros((3, 2)), np.zeros((3, 12, 1)))
    with pytest.raises(ValueError, match=r"returned shape \(1, 1\)"):
        bad.step(torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"returned shape \(1, 1\)"):
        bad.casadi_step()
    with pytest.raises(ValueError, match=r"returned shape \(2, 1\)"):
        bad.validate()


def test_validate_names_the_bad_attribute() -> None:
    system = _Saturated()
    system.horizon = 0
    with pytest.raises(ValueError, match=r"horizon must be a positive int; got 0"):
        system.validate()
    system = _Saturated()
    system.dt = float("nan")
    with pytest.raises(ValueError, match=r"dt must be a positive number of seconds; got nan"):
        system.validate()


def test_make_builds_a_system_from_module_and_factory(tmp_path, monkeypatch) -> None:
    (tmp_path / "my_systems.py").write_text(
        "import dynamics\n\n"
        "class Cart(dynamics.ControlSystem):\n"
        "    name, state_dim, control_dim, horizon, dt = 'cart', 2, 1, 5, 0.1\n"
        "    def __init__(self, mass=1.0):\n"
        "        self.mass, self.params = float(mass), {'mass': float(mass)}\n"
        "    def rhs(self, y, u, ns):\n"
        "        return ns.cat([y[:, 1:2], u[:, 0:1] / self.mass])\n"
        "    def _sample_initial(self, rng, n):\n"
        "        return rng.uniform(-1, 1, (n, 2))\n"
        "    def _sample_controls(self, rng, n):\n"
        "        return rng.normal(0, 1, (n, self.horizon, 1))\n\n"
        "def make(mass=1.0):\n"
        "    return Cart(mass)\n\n"
        "def not_a_system():\n"
        "    return 3\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    system = dynamics.make("my_systems:make", mass=2.0)
    assert system.name == "cart" and system.params == {"mass": 2.0}
    assert dynamics.make("my_systems:Cart").params == {"mass": 1.0}
    y = system.simulate(np.zeros((1, 2)), np.ones((1, 5, 1)))  # x'' = 1/2: x(t) = t²/4
    np.testing.assert_allclose(y[0, -1], [0.25 * 0.5**2, 0.5 * 0.5], atol=1e-12)
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) masss .*valid parameters: mass=1.0"):
        dynamics.make("my_systems:make", masss=2.0)
    with pytest.raises(ValueError, match=r"module 'my_systems' has no attribute 'nope'"):
        dynamics.make("my_systems:nope")
    with pytest.raises(ValueError, match=r"must return a dynamics.ControlSystem; it returned int"):
        dynamics.make("my_systems:not_a_system")
    with pytest.raises(ValueError, match=r"cannot import module 'no_such_module_here'.*PYTHONPATH"):
        dynamics.make("no_such_module_here:make")


def test_nonfinite_parameter_is_refused_at_make() -> None:
    """``gamma=nan`` names the parameter (it used to surface later as non-finite tasks)."""
    with pytest.raises(ValueError, match=r"parameter gamma of 'kuramoto' must be a finite number; got nan"):
        dynamics.make("kuramoto", gamma=float("nan"))
    with pytest.raises(ValueError, match=r"parameter c of 'oscillator' must be a finite number; got inf"):
        dynamics.make("oscillator", c=float("inf"))


def test_lists_are_accepted_as_states_and_controls() -> None:
    """Nested lists give the same numbers as arrays (they used to raise AttributeError)."""
    system = dynamics.make("oscillator")
    y0, u = [[0.5, -0.2]], [[[0.1]] * system.horizon]
    want = system.simulate(np.array(y0), np.array(u))
    np.testing.assert_array_equal(system.simulate(y0, u), want)
    np.testing.assert_array_equal(system.step(y0, [[0.1]]), want[:, 1])
    scores = dynamics.evaluate(system, y0, [[0.0, 0.0]], u)
    np.testing.assert_allclose(scores["target_loss"], np.mean(want[:, -1] ** 2, axis=1))
    np.testing.assert_allclose(dynamics.energy(u, system.dt), [system.horizon * system.dt * 0.01])
    np.testing.assert_allclose(dynamics.target_loss([[1.0, 2.0]], [[0.0, 0.0]]), [2.5])
    with pytest.raises(ValueError, match=r"y0 must be an array of numbers"):
        system.simulate([[0.5], [1.0, 2.0]], u)


def test_read_only_cache_folder_does_not_stop_dataset(tmp_path, monkeypatch) -> None:
    """A cache folder that cannot be written costs the cache, not the data: a warning, and the
    same data as without a cache. (The folder lies below a regular file, so that the write
    fails even for root; a read-only folder fails the same way for other users.)"""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("SEDC_CACHE_DIR", str(blocker / "cache"))
    system = dynamics.make("oscillator")
    with pytest.warns(RuntimeWarning, match="could not write the dataset cache"):
        data = system.dataset(5, seed=3)
    np.testing.assert_array_equal(data.y, system.dataset(5, seed=3, cache=False).y)
