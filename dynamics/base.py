"""The `ControlSystem` base class: batched zero-order-hold simulation with RK4.

Conventions (DESIGN section 2): states ``y`` are ``(B, T+1, N)`` with ``y[:, 0] = y0``,
controls ``u`` are ``(B, T, M)`` and ``u[:, t]`` is held constant on
``[t*dt, (t+1)*dt)``. ODE systems advance each interval with ``substeps`` equal classical
RK4 steps of length ``h = dt / substeps``:

    k1 = f(y, u), k2 = f(y + h/2 k1, u), k3 = f(y + h/2 k2, u), k4 = f(y + h k3, u)
    y <- y + h/6 (k1 + 2 k2 + 2 k3 + k4)

Simulation runs in float64. NumPy in gives NumPy out; a torch tensor in (either argument)
gives a float64 tensor out on the same device, differentiable with autograd.
"""

from __future__ import annotations

import abc
import hashlib
import inspect
import json
import marshal
import os
import warnings
from pathlib import Path
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import torch

from .ops import CasadiOps, NumpyOps, TorchOps
from .data import Trajectories

Array = Any  # numpy.ndarray or torch.Tensor

#: Spawn keys of the two disjoint random streams drawn by `dataset` and `tasks`.
DATA_STREAM, TASK_STREAM = 0, 1


def cache_dir() -> Path:
    """Folder for cached datasets: ``$SEDC_CACHE_DIR``, else ``$XDG_CACHE_HOME/sedc-toolkit``,
    else ``~/.cache/sedc-toolkit``."""
    if os.environ.get("SEDC_CACHE_DIR"):
        return Path(os.environ["SEDC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sedc-toolkit"


_PACKAGE_DIGEST: list[str] = []


def code_digest(cls: type) -> str:
    """SHA-256 (hex) of the code a system's data come from: the bytes of every source file of
    the `dynamics` package and of its data files (the 39-bus constants; read once per process), and for each class of ``cls``'s method
    resolution order defined outside it (a user's system) the bytes of its module's file, or
    where it has none (a class defined in a notebook) the compiled code of its functions.
    Keys `ControlSystem.cache_key`, so that editing a card or one's own system retires its
    cached datasets."""
    if not _PACKAGE_DIGEST:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent
        for path in sorted([*root.glob("*.py"), *(p for p in (root / "data").rglob("*") if p.is_file())]):
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
        _PACKAGE_DIGEST.append(h.hexdigest())
    h = hashlib.sha256(_PACKAGE_DIGEST[0].encode())
    for klass in cls.__mro__:
        module = klass.__module__
        if klass is object or module == "dynamics" or module.startswith("dynamics."):
            continue
        try:
            source = Path(inspect.getsourcefile(klass) or "")
            h.update(module.encode() + b"\0" + source.read_bytes())
            continue
        except (OSError, TypeError):
            pass
        for name, attr in sorted(vars(klass).items()):
            for fn in (attr.fget, attr.fset) if isinstance(attr, property) else (getattr(attr, "__func__", attr),):
                code = getattr(fn, "__code__", None)
                if code is not None:
                    h.update(name.encode() + b"\0" + marshal.dumps(code))
    return h.hexdigest()


def _is_torch(*xs: Any) -> bool:
    return any(isinstance(x, torch.Tensor) for x in xs)


def as_array(x: Any, name: str) -> Array:
    """``x`` itself if it is a NumPy array or a torch tensor, else ``x`` (a list, a tuple of
    numbers, ...) as a float64 NumPy array; ValueError if it is not numeric and rectangular."""
    if isinstance(x, (np.ndarray, torch.Tensor)):
        return x
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of numbers (NumPy array, torch tensor or nested list of equal "
                         f"lengths); got {type(x).__name__}: {exc}") from None


def _check_finite(name: str, x: Array) -> None:
    finite = torch.isfinite(x).all().item() if isinstance(x, torch.Tensor) else np.isfinite(x).all()
    if not finite:
        raise ValueError(f"{name} must be finite; got NaN or inf values")


class ControlSystem(abc.ABC):
    """Base class of every controlled system ``dy/dt = f(y, u)``, built-in or your own.

    Subclasses set ``name``, ``state_dim`` (N), ``control_dim`` (M), ``horizon`` (T control
    intervals), ``dt`` (seconds per interval), optionally ``substeps`` (RK4 steps per
    interval, 10), ``angular`` and ``dx``, and ``params`` (the keyword arguments that rebuild
    the system: recorded in results.json), and implement

    * ``rhs(y, u, ns)``: the vector field ``dy/dt`` as a ``(B, N)`` array, from ``y`` of shape
      ``(B, N)`` and ``u`` of shape ``(B, M)``, written with the operations of the namespace
      ``ns`` (`dynamics.ops`: ``ns.sin``, ``ns.tanh``, ``ns.exp``, ``ns.cat``, ...) so that one
      definition serves NumPy, torch and CasADi. A result of any other shape (say ``(B, 1)``
      for N = 2, which NumPy would broadcast into wrong dynamics) raises ``ValueError``;
    * ``_sample_initial(rng, n)`` -> ``(n, N)`` and ``_sample_controls(rng, n)`` ->
      ``(n, T, M)``: the data distribution of `dataset` and `tasks` (``rng`` a NumPy
      ``Generator``).

    Everything else (`simulate`, `step`, `casadi_step`, `energy`, `dataset`, `tasks`, and every
    controller of the toolkit) then works on the new system. A Van der Pol oscillator::

        class VanDerPol(dynamics.ControlSystem):
            name, state_dim, control_dim, horizon, dt = "van_der_pol", 2, 1, 30, 0.1

            def __init__(self, mu: float = 1.0) -> None:
                self.mu, self.params = float(mu), {"mu": float(mu)}

            def rhs(self, y, u, ns):          # x1' = x2, x2' = mu (1 - x1^2) x2 - x1 + u
                x1, x2 = y[:, 0:1], y[:, 1:2]
                return ns.cat([x2, self.mu * (1 - x1**2) * x2 - x1 + u[:, 0:1]])

            def _sample_initial(self, rng, n):
                return rng.uniform(-1, 1, size=(n, 2))

            def _sample_controls(self, rng, n):
                return rng.normal(0, 1, size=(n, self.horizon, 1))

    On the command line, ``--system mymodule:VanDerPol --param mu=2`` builds it (the module
    must be importable, e.g. on ``PYTHONPATH``); `validate` checks the attributes.

    Attributes
    ----------
    dx : float
        Quadrature weight of the control norm in the energy: the grid spacing for a PDE field,
        1 for ODEs, so ``J = sum_t dt * dx * sum_i u_t[i]**2``.
    angular : tuple of int
        Indices of angle-valued state components (learned models embed them as sin/cos).
    field : bool
        True when state and control are one scalar field sampled on a uniform 1-D grid, state
        and control component i at the same point, with zero boundary values (learned models
        may then use convolutions over the grid, e.g. SEDC's inverse model).
    frames : (C, H, W) or None
        Set when the observation (`observe`) begins with a C × H × W image, channel-major,
        followed by ``observation_dim − C·H·W`` other components (the jellyfish: its pooled
        (u, v, p) and θ); learned models may then use 2-D convolutions over the image.
    """

    name: ClassVar[str] = "system"
    state_dim: int
    control_dim: int
    horizon: int
    dt: float
    substeps: int = 10
    dx: float = 1.0
    angular: tuple[int, ...] = ()
    field: bool = False
    frames: tuple[int, int, int] | None = None
    params: dict[str, Any]

    # ------------------------------------------------------------------ dynamics
    @abc.abstractmethod
    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """Vector field ``f(y, u)``: ``(B, N)`` from ``(B, N)``, ``(B, M)`` arrays (namespace ``ns``,
        see `dynamics.ops`)."""

    def check_rhs_shape(self, k: Any, y: Any) -> None:
        """Refuse an ``rhs`` result ``k`` whose shape is not that of ``y`` (B, N) with a
        ValueError: broadcasting it would integrate different dynamics without a word. Every
        RK4 substep and every CasADi model built from ``rhs`` calls it."""
        got, want = (tuple(k.shape) if hasattr(k, "shape") else np.shape(k)), tuple(y.shape)
        if got != want:
            raise ValueError(
                f"{type(self).__name__}.rhs must return dy/dt of shape (B, N) = {want} (one derivative per state "
                f"component, state_dim={self.state_dim}); it returned shape {got}"
            )

    def _interval(self, y: Any, u: Any, ns: Any) -> Any:
        """Advance one control interval ``dt`` under the held control ``u`` (RK4 substeps)."""
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            k1 = self.rhs(y, u, ns)
            self.check_rhs_shape(k1, y)
            k2 = self.rhs(y + (0.5 * h) * k1, u, ns)
            k3 = self.rhs(y + (0.5 * h) * k2, u, ns)
            k4 = self.rhs(y + h * k3, u, ns)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y

    # ------------------------------------------------------------------ validation
    def check_states(self, y0: Array, name: str = "y0") -> Array:
        """Validate a (B, N) batch of finite states; raises ValueError naming what was expected.

        Returns ``y0``; a list or other array-like comes back as a float64 NumPy array."""
        y0 = as_array(y0, name)
        shape = tuple(y0.shape)
        if len(shape) != 2 or shape[1] != self.state_dim:
            raise ValueError(
                f"{name} must have shape (B, {self.state_dim}) for {self.name} "
                f"(batch first, state_dim={self.state_dim}); got shape {shape}"
            )
        if shape[0] < 1:
            raise ValueError(f"{name} must hold at least one task; got shape {shape}")
        _check_finite(name, y0)
        return y0

    def check_controls(self, u: Array, batch: int | None = None, name: str = "u") -> Array:
        """Validate a (B, T, M) batch of finite controls (batch ``batch`` if given); returns it,
        a list as a float64 NumPy array."""
        u = as_array(u, name)
        shape = tuple(u.shape)
        if len(shape) != 3 or shape[2] != self.control_dim or shape[1] < 1:
            raise ValueError(
                f"{name} must have shape (B, T, {self.control_dim}) for {self.name} "
                f"(T >= 1 control intervals, control_dim={self.control_dim}); got shape {shape}"
            )
        if batch is not None and shape[0] != batch:
            raise ValueError(f"{name} has batch size {shape[0]} but y0 has batch size {batch}")
        _check_finite(name, u)
        return u

    def validate(self) -> "ControlSystem":
        """Check the attributes a subclass sets (see the class docstring) and the shape of one
        NumPy ``rhs`` evaluation at ``y = 0, u = 0``; raises ValueError naming the first that is
        wrong, returns ``self``. `dynamics.make` calls it for systems from ``module:factory``."""
        for attr in ("state_dim", "control_dim", "horizon", "substeps"):
            v = getattr(self, attr, None)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{type(self).__name__}.{attr} must be a positive int; got {v!r}")
        dt = getattr(self, "dt", None)
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"{type(self).__name__}.dt must be a positive number of seconds; got {dt!r}")
        if not isinstance(getattr(self, "name", None), str) or not self.name:
            raise ValueError(f"{type(self).__name__}.name must be a non-empty str; got {getattr(self, 'name', None)!r}")
        if not isinstance(getattr(self, "params", None), dict):
            raise ValueError(f"{type(self).__name__}.params must be a dict of the keyword arguments that rebuild it; "
                             f"got {getattr(self, 'params', None)!r}")
        bad = [i for i in self.angular if not (isinstance(i, (int, np.integer)) and 0 <= i < self.state_dim)]
        if bad:
            raise ValueError(f"{type(self).__name__}.angular must hold state indices in [0, {self.state_dim}); got {bad}")
        with np.errstate(all="ignore"):
            k = self.rhs(np.zeros((2, self.state_dim)), np.zeros((2, self.control_dim)), NumpyOps)
        self.check_rhs_shape(k, np.zeros((2, self.state_dim)))
        return self

    @staticmethod
    def _convert(*xs: Array) -> tuple[list[Any], Any, bool]:
        """Cast to float64 NumPy, or to float64 torch when any input is a tensor."""
        if _is_torch(*xs):
            dev = next(x.device for x in xs if isinstance(x, torch.Tensor))
            out = [torch.as_tensor(x, dtype=torch.float64, device=dev) for x in xs]
            return out, TorchOps, True
        return [np.asarray(x, dtype=np.float64) for x in xs], NumpyOps, False

    # ------------------------------------------------------------------ public API
    def simulate(self, y0: Array, u: Array) -> Array:
        """Simulate ``B`` trajectories under zero-order-hold controls.

        Parameters
        ----------
        y0 : (B, N) array or tensor
            Initial states.
        u : (B, T, M) array or tensor
            Controls, ``u[:, t]`` held on ``[t*dt, (t+1)*dt)``; any ``T >= 1``.

        Returns
        -------
        (B, T+1, N) states in float64, of the input's kind, with ``y[:, 0] = y0``.
        """
        y0 = self.check_states(y0)
        u = self.check_controls(u, batch=y0.shape[0])
        (y, u), ns, is_torch = self._convert(y0, u)
        states = [y]
        for t in range(u.shape[1]):
            y = self._interval(y, u[:, t], ns)
            states.append(y)
        return torch.stack(states, dim=1) if is_torch else np.stack(states, axis=1)

    def step(self, y: Array, u: Array) -> Array:
        """Advance ``(B, N)`` states one control interval under ``(B, M)`` held controls."""
        y = self.check_states(y, "y")
        u = as_array(u, "u")
        shape = tuple(u.shape)
        if shape != (y.shape[0], self.control_dim):
            raise ValueError(
                f"u must have shape ({y.shape[0]}, {self.control_dim}) for one step of "
                f"{self.name}; got shape {shape}"
            )
        _check_finite("u", u)
        (y, u), ns, _ = self._convert(y, u)
        return self._interval(y, u, ns)

    def casadi_step(self) -> ca.Function:
        """CasADi function ``(y (N,1), u (M,1)) -> y_next (N,1)``: one control interval with
        the same scheme and the same right-hand side as `simulate`."""
        y = ca.SX.sym("y", self.state_dim)
        u = ca.SX.sym("u", self.control_dim)
        y_next = self._interval(y.T, u.T, CasadiOps).T
        return ca.Function(f"{self.name}_step", [y, u], [y_next], ["y", "u"], ["y_next"])

    # ------------------------------------------------------------------ observation
    @property
    def observation_dim(self) -> int:
        """Components of `observe`'s output: ``state_dim`` unless the system observes less
        than its solver state (the jellyfish)."""
        return self.state_dim

    def observe(self, y: Array) -> Array:
        """What learned methods see of states ``y`` (..., N), and what target loss compares:
        ``y`` itself for every system but one whose solver state is larger than its
        observation (`dynamics.Jellyfish`: (..., N) -> (..., observation_dim))."""
        return y

    def check_observations(self, y: Array, name: str = "yf") -> Array:
        """Validate a (B, observation_dim) batch of finite observations (targets ``yf``);
        `check_states` where the observation is the state."""
        return self.check_states(y, name)

    def simulate_observed(self, y0: Array, u: Array) -> Array:
        """``observe(simulate(y0, u))``: (B, T+1, observation_dim)."""
        return self.observe(self.simulate(y0, u))

    def energy(self, u: Array) -> Array:
        """Control energy per task, ``J = sum_t dt * dx * ||u_t||^2``; (B, T, M) -> (B,)."""
        from .metrics import energy

        return energy(u, self.dt, self.dx)

    # ------------------------------------------------------------------ data
    @abc.abstractmethod
    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``(n, N)`` initial states of the data distribution."""

    @abc.abstractmethod
    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``(n, T, M)`` controls of the data distribution."""

    def _rng(self, seed: int, stream: int) -> np.random.Generator:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative int; got {seed!r}")
        return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(stream,)))

    @staticmethod
    def _check_count(n: int) -> int:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive int; got {n!r}")
        return int(n)

    def _random_trajectories(self, rng: np.random.Generator, n: int) -> Trajectories:
        y0 = self._sample_initial(rng, n)
        u = self._sample_controls(rng, n)
        return Trajectories(self.simulate(y0, u), u)

    def cache_key(self, kind: str, n: int, seed: int) -> str:
        """File name of a cached dataset, ``{name}-{digest}-{kind}-n{n}-seed{seed}.npz``. The
        12-hex digest is the SHA-256 of the system's name, ``params``, class, its scalar
        attributes (``substeps``, a polynomial's power, ...) and `code_digest` of its class, so
        that a dataset is found again only for the same system built the same way from the
        same code: an edited ``rhs`` or data distribution draws its data afresh."""
        state = {k: v.item() if isinstance(v, np.generic) else v for k, v in vars(self).items()
                 if isinstance(v, (bool, int, float, str, np.integer, np.floating))}
        blob = json.dumps({"name": self.name, "params": self.params, "class": f"{type(self).__module__}.{type(self).__qualname__}",
                           "state": state, "code": code_digest(type(self))}, sort_keys=True, default=float)
        digest = hashlib.sha256(blob.encode()).hexdigest()[:12]
        return f"{self.name}-{digest}-{kind}-n{n}-seed{seed}.npz"

    def dataset(self, n: int, seed: int = 0, cache: bool = True) -> Trajectories:
        """``n`` training trajectories from the card's data distribution: `Trajectories` with
        ``y`` (n, T+1, N) and ``u`` (n, T, M), float64.

        Drawn from the data stream of ``seed`` (disjoint from the task stream), simulated in
        this system, and cached on disk (see `cache_dir`) keyed by system, parameters, code
        (`cache_key`), ``n`` and ``seed``; ``cache=False`` neither reads nor writes the cache. A cache folder that
        cannot be written (read-only, full) gives a ``RuntimeWarning`` and the data uncached.
        """
        n = self._check_count(n)
        path = cache_dir() / self.cache_key("data", n, int(seed))
        if cache and path.exists():
            data = Trajectories.load(path)
            if data.y.shape[1:] == (self.horizon + 1, self.state_dim):
                return data
        data = self._random_trajectories(self._rng(seed, DATA_STREAM), n)
        if cache:
            try:
                data.save(path)
            except OSError as exc:  # a read-only or full cache folder costs the cache, not the data
                warnings.warn(f"could not write the dataset cache {path} ({exc}); continuing without it "
                              "(set SEDC_CACHE_DIR to a writable folder to cache datasets)", RuntimeWarning, stacklevel=2)
        return data

    def tasks(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``n`` test tasks ``(y0, yf)``, each ``(n, N)``: the start and end states of held-out
        random trajectories drawn from the task stream of ``seed`` (disjoint from `dataset`)."""
        n = self._check_count(n)
        traj = self._random_trajectories(self._rng(seed, TASK_STREAM), n)
        return traj.y[:, 0].copy(), traj.y[:, -1].copy()

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"
