"""The jellyfish card: 2-D incompressible flow around a flapping two-wing body (the seed paper's
high-dimensional appendix, after DiffPhyCon's benchmark), on the solver of `dynamics.flow2d`.

System card (every value a keyword of `Jellyfish`; what DiffPhyCon's public code leaves open is
this card's decision, named here):

* **Fluid.** ``∂u/∂t + (u·∇)u = −∇p + ν ∇²u + f_body + f_sponge``, ``∇·u = 0``, density 1, on
  the periodic unit box ``[0, 1)²`` (``n × n`` cells, ``n = 128``), ``ν = 1e-3``: with the
  wing length ``L = 0.27`` and a unit velocity scale, ``Re = L / ν = 270``. Decision: a
  periodic box (spectral pressure, exact in the solver) with a **sponge**, a strip of width
  0.05 at the seam x = 0 ≡ 1 (cos² ramps of 0.05 either side, `flow2d.sponge`) where the
  velocity relaxes to the free stream ``(inflow, 0)`` on the time scale ``η_s = 0.05``, so the
  wake does not re-enter the box; the free stream is 0 by default (the body flaps in fluid at
  rest, its wake streaming downstream, +x).
* **Body.** Two mirror-image ellipse wings (length 0.27, thickness 0.035 of the box, DiffPhyCon's
  figure), hinged at their tips at ``(0.3, 0.5)``, wing ``s = ±1`` along the angle ``s·θ``
  from +x (`flow2d.TwoWingBody`); the mask ``χ`` falls from 1 to 0 across the wing's edge
  over the width ``smoothing = 0.01`` (box units, 1.3 cells at n = 128). Decision: a fixed
  width in box units, not one cell, so the body is the same on every grid. With a one-cell
  width the body changed with the grid and so did the thrust; with the fixed width the
  thrust and the observations converge with the grid (README, ``python bench/jellyfish.py
  --grid``). The body turns rigidly about the hinge; the fluid feels it through Brinkman penalisation with ``η = 1e-4`` (implicit; at the
  substep h = 0.005 it imposes 98 % of the body's velocity per substep).
* **Time.** ``T = 20`` control intervals (DiffPhyCon's 20-frame windows) of ``dt = 0.05``,
  ``substeps = 10`` solver steps each (h = 0.005; advective CFL ≈ 0.5 at a wing tip moving at
  0.8). A solver step (`flow2d.step`): MacCormack semi-Lagrangian advection, Brinkman body and
  sponge, exact spectral diffusion and Leray projection (first order in h).
* **Control.** ``u = dθ/dt`` (rad per time unit), held over each interval. Within a substep
  ``θ ← clip(θ + h u, 0.2, 1.1)`` (DiffPhyCon's bounds): θ **stops at the bounds**, and the
  wing moves at ``(θ_new − θ_old) / h`` (zero once stopped) at the midpoint angle. Energy
  ``J = Σ_t dt u_t²`` (dx = 1): DiffPhyCon's work ``Σ_t (Δθ_t)²`` is ``dt · J`` when θ does not
  stop.
* **State** ``y`` (N = 3 n² + 1): the velocity components ``u``, ``v`` and the pressure ``p``
  of the last solver step on the grid (row-major, y then x; p is the projection's pressure, a
  diagnostic that does not feed back), then θ. float64 (the toolkit's convention).
* **Observation** ``observe(y)`` (3 073 = 3 × 32 × 32 + 1): ``(u, v, p)`` set to zero inside the
  body (weight ``1 − χ``, as DiffPhyCon's stored frames), averaged over blocks of ``n / 32``
  cells to 32 × 32, divided by the fixed scales ``(velocity_scale, velocity_scale,
  pressure_scale)`` (defaults measured on the training data, see `SCALES`), channel-major,
  then θ. Target loss is on the observation: ``mean_i (observe(y_T) − yf)_i²``.
* **Data** (`dataset`, `tasks`): from rest, θ follows a random smooth curve
  ``θ(t) = m + a (sin(2π f₁ t + φ₁) + b sin(2π f₂ t + φ₂)) / (1 + b)`` with
  ``a ~ U(0.1, 0.45)``, ``m ~ U(0.2 + a, 1.1 − a)`` (so θ stays within the bounds),
  ``f₁, f₂ ~ U(0.5, 2)`` periods per time unit, ``b ~ U(0, 0.5)``, phases ``U(0, 2π)``; the
  controls are its difference quotients ``u_t = (θ(t_{t+1}) − θ(t_t)) / dt``. The first
  ``warmup = 10`` intervals from rest are discarded; the state after them is ``y0``.
  `dataset` stores observations only (and the full ``y0`` in ``Trajectories.x0``, for methods
  that simulate from the data's starts), in float32, memory-mapped from the cache.

Tasks are ``(y0, yf)`` with ``y0`` a full state ``(n, N)`` and ``yf`` an observation
``(n, 3073)``: the start and the observed end of held-out trajectories.
"""

from __future__ import annotations

import math
import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from . import flow2d
from .base import (
    DATA_STREAM,
    TASK_STREAM,
    ControlSystem,
    _check_finite,
    as_array,
    cache_dir,
)
from .data import Trajectories, atomic_write

Array = Any

#: Default observation scales (velocity, pressure): the 99.9th percentiles of |pooled u, v| and
#: of |pooled p| over data trajectories at unit scales (``python bench/jellyfish.py --scales
#: 64``), rounded up, so that the observed channels lie mostly within [−1, 1].
SCALES = (1.0, 3.0)


class Jellyfish(ControlSystem):
    """The jellyfish: 2-D Navier–Stokes flow around a two-wing body flapping with ``u = dθ/dt``
    (module docstring: the full card).

    Parameters
    ----------
    n : int
        Cells per side of the unit box (a multiple of 32; 128 by default).
    nu : float
        Kinematic viscosity (box units² per time unit).
    dt, substeps, horizon : control interval, solver steps per interval, intervals per task.
    theta_min, theta_max : float
        Bounds of the half opening angle θ (rad).
    hinge, length, thickness : the body (box units).
    smoothing : float
        Width of the body mask's smooth edge (box units): fixed, not a number of cells, so the
        body is the same on every grid.
    eta : float
        Brinkman permeability of the body (time units).
    inflow : float
        Free-stream velocity that the sponge relaxes to (+x).
    warmup : int
        Intervals from rest discarded before a data trajectory's ``y0``.
    velocity_scale, pressure_scale : float
        Observation scales (`SCALES`).
    """

    name: ClassVar[str] = "jellyfish"
    control_dim = 1
    substeps = 10
    #: The observed grid (cells per side of the pooled frames).
    OBSERVED = 32
    frames = (3, OBSERVED, OBSERVED)
    SPONGE_WIDTH = 0.05
    SPONGE_ETA = 0.05

    def __init__(self, n: int = 128, nu: float = 1e-3, dt: float = 0.05, substeps: int = 10, horizon: int = 20,
                 theta_min: float = 0.2, theta_max: float = 1.1, hinge: tuple[float, float] = (0.3, 0.5),
                 length: float = 0.27, thickness: float = 0.035, smoothing: float = 0.01, eta: float = 1e-4,
                 inflow: float = 0.0,
                 warmup: int = 10, velocity_scale: float = SCALES[0], pressure_scale: float = SCALES[1]) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < self.OBSERVED or n % self.OBSERVED:
            raise ValueError(f"n must be a positive multiple of {self.OBSERVED} (cells per side); got {n!r}")
        for key, value in (("nu", nu), ("dt", dt), ("eta", eta), ("length", length), ("thickness", thickness),
                           ("smoothing", smoothing),
                           ("velocity_scale", velocity_scale), ("pressure_scale", pressure_scale)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be a positive finite number; got {value!r}")
        for key, value in (("substeps", substeps), ("horizon", horizon)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{key} must be a positive int; got {value!r}")
        if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)) or warmup < 0:
            raise ValueError(f"warmup must be a non-negative int; got {warmup!r}")
        if not 0 < theta_min < theta_max < math.pi / 2:
            raise ValueError(f"need 0 < theta_min < theta_max < pi/2; got {theta_min!r}, {theta_max!r}")
        self.n, self.nu, self.dt, self.substeps, self.horizon = int(n), float(nu), float(dt), int(substeps), int(horizon)
        self.theta_min, self.theta_max = float(theta_min), float(theta_max)
        self.hinge = (float(hinge[0]), float(hinge[1]))
        self.length, self.thickness, self.eta, self.inflow = float(length), float(thickness), float(eta), float(inflow)
        self.smoothing = float(smoothing)
        self.warmup = int(warmup)
        self.velocity_scale, self.pressure_scale = float(velocity_scale), float(pressure_scale)
        self.params = {"n": self.n, "nu": self.nu, "dt": self.dt, "substeps": self.substeps, "horizon": self.horizon,
                       "theta_min": self.theta_min, "theta_max": self.theta_max, "hinge": list(self.hinge),
                       "length": self.length, "thickness": self.thickness, "smoothing": self.smoothing,
                       "eta": self.eta, "inflow": self.inflow,
                       "warmup": self.warmup, "velocity_scale": self.velocity_scale,
                       "pressure_scale": self.pressure_scale}
        self.cells = self.n * self.n
        self.state_dim = 3 * self.cells + 1
        self._grids: dict[Any, tuple[flow2d.PeriodicGrid, flow2d.TwoWingBody, torch.Tensor]] = {}

    # ------------------------------------------------------------------ the solver
    def _solver(self, dtype: torch.dtype, device: torch.device) -> tuple[flow2d.PeriodicGrid, flow2d.TwoWingBody, torch.Tensor]:
        key = (dtype, device)
        if key not in self._grids:
            grid = flow2d.PeriodicGrid(self.n, self.n, dtype=dtype, device=device)
            body = flow2d.TwoWingBody(grid, self.hinge, self.length, self.thickness, eps=self.smoothing)
            self._grids[key] = (grid, body, flow2d.sponge(grid, self.SPONGE_WIDTH)[None])
        return self._grids[key]

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """Not an ODE: the flow advances by `flow2d.step` (see `step`); raises NotImplementedError."""
        raise NotImplementedError("jellyfish is a flow solver, not an ODE right-hand side; use simulate or step")

    def casadi_step(self) -> Any:
        """Not available: a 49 153-dimensional flow state has no CasADi model here."""
        raise NotImplementedError("jellyfish has no CasADi model (its state is a 2-D flow field); "
                                  "use simulate, or gradients through it with torch")

    def _unpack(self, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        B, n = y.shape[0], self.n
        c = self.cells
        return (y[:, :c].reshape(B, n, n), y[:, c:2 * c].reshape(B, n, n), y[:, 2 * c:3 * c].reshape(B, n, n), y[:, -1])

    def _pack(self, u: torch.Tensor, v: torch.Tensor, p: torch.Tensor, th: torch.Tensor) -> torch.Tensor:
        B = u.shape[0]
        return torch.cat([u.reshape(B, -1), v.reshape(B, -1), p.reshape(B, -1), th.reshape(B, 1)], dim=1)

    def _advance(self, state: tuple[torch.Tensor, ...], rate: torch.Tensor, thrust: list[torch.Tensor] | None = None
                 ) -> tuple[torch.Tensor, ...]:
        """One control interval of the solver on unpacked ``(u, v, p, θ)`` under the held rates
        ``rate`` (B,); appends each substep's thrust (B,) to ``thrust`` if given."""
        u, v, p, th = state
        grid, body, sp = self._solver(u.dtype, u.device)
        h = self.dt / self.substeps
        a_s = (h / self.SPONGE_ETA) * sp
        for _ in range(self.substeps):
            th_new = torch.clamp(th + h * rate, self.theta_min, self.theta_max)
            chi, ub, vb = body.fields(0.5 * (th + th_new), (th_new - th) / h)
            u, v = grid.advect((u, v), u, v, h)
            if thrust is not None:
                thrust.append(-flow2d.body_force(grid, u, v, chi, ub, vb, h, self.eta)[0])
            u, v = flow2d.penalize(u, v, chi, ub, vb, h, self.eta)
            u, v = (u + a_s * self.inflow) / (1 + a_s), v / (1 + a_s)
            u, v, p = grid.project(u, v, h, nu=self.nu)
            th = th_new
        return u, v, p, th

    def _observe_parts(self, u: torch.Tensor, v: torch.Tensor, p: torch.Tensor, th: torch.Tensor) -> torch.Tensor:
        _, body, _ = self._solver(u.dtype, u.device)
        chi, _, _ = body.fields(th, torch.zeros_like(th))
        fluid = 1 - chi
        frames = torch.stack([fluid * u / self.velocity_scale, fluid * v / self.velocity_scale,
                              fluid * p / self.pressure_scale], dim=1)
        k = self.n // self.OBSERVED
        pooled = torch.nn.functional.avg_pool2d(frames, k) if k > 1 else frames
        return torch.cat([pooled.reshape(u.shape[0], -1), th.reshape(-1, 1)], dim=1)

    # ------------------------------------------------------------------ the contract
    @property
    def observation_dim(self) -> int:
        """3 × 32 × 32 + 1 = 3 073: the pooled (u, v, p) frames and θ."""
        return 3 * self.OBSERVED**2 + 1

    def check_states(self, y0: Array, name: str = "y0") -> Array:
        """Validate a (B, N) batch of finite full states whose θ lies within the bounds."""
        y0 = super().check_states(y0, name)
        th = y0[:, -1].detach() if isinstance(y0, torch.Tensor) else y0[:, -1]
        lo, hi = float(th.min()), float(th.max())
        if lo < self.theta_min - 1e-9 or hi > self.theta_max + 1e-9:
            raise ValueError(f"{name}'s last component θ must lie in [{self.theta_min}, {self.theta_max}] rad for "
                             f"{self.name}; got values from {lo:.4g} to {hi:.4g}")
        return y0

    def check_observations(self, y: Array, name: str = "yf") -> Array:
        """Validate a (B, 3073) batch of finite observations."""
        y = as_array(y, name)
        shape = tuple(y.shape)
        if len(shape) != 2 or shape[1] != self.observation_dim or shape[0] < 1:
            raise ValueError(f"{name} must have shape (B, {self.observation_dim}) for {self.name} (observations: "
                             f"(u, v, p) pooled to 3 × {self.OBSERVED} × {self.OBSERVED}, then θ); got shape {shape}")
        _check_finite(name, y)
        return y

    def observe(self, y: Array) -> Array:
        """Observation of full states ``y`` (..., N) -> (..., 3073) (module docstring), of the
        input's kind (NumPy float64, or a differentiable tensor)."""
        y = as_array(y, "y")
        if tuple(y.shape)[-1:] != (self.state_dim,):
            raise ValueError(f"observe needs full states (..., {self.state_dim}) of {self.name} (n = {self.n}); "
                             f"got shape {tuple(y.shape)}")
        is_torch = isinstance(y, torch.Tensor)
        t = torch.as_tensor(y, dtype=torch.float64) if not is_torch else y.to(torch.float64)
        lead = t.shape[:-1]
        flat = t.reshape(-1, self.state_dim)
        out = self._observe_parts(*self._unpack(flat)).reshape(*lead, self.observation_dim)
        return out if is_torch else out.detach().numpy()

    def _rollout(self, y0: Array, u: Array, full: bool) -> Array:
        y0 = self.check_states(y0)
        u = self.check_controls(u, batch=y0.shape[0])
        (y, uu), is_torch = _tensors(y0, u)
        state = self._unpack(y)
        make = self._pack if full else self._observe_parts
        out = [make(*state)]
        for t in range(uu.shape[1]):
            state = self._advance(state, uu[:, t, 0])
            out.append(make(*state))
        traj = torch.stack(out, dim=1)
        return traj if is_torch else traj.detach().numpy()

    def simulate(self, y0: Array, u: Array) -> Array:
        """Full states (B, T+1, N) from full states ``y0`` (B, N) under controls ``u`` (B, T, 1)
        (rad per time unit, held per interval); float64, of the input's kind, differentiable
        with torch. ``simulate_observed`` gives the observations without holding full states."""
        return self._rollout(y0, u, full=True)

    def simulate_observed(self, y0: Array, u: Array) -> Array:
        """``observe(simulate(y0, u))``, (B, T+1, 3073), without holding the full trajectory."""
        return self._rollout(y0, u, full=False)

    def step(self, y: Array, u: Array) -> Array:
        """Advance full states (B, N) one control interval under rates (B, 1)."""
        y = self.check_states(y, "y")
        u = as_array(u, "u")
        if tuple(u.shape) != (y.shape[0], 1):
            raise ValueError(f"u must have shape ({y.shape[0]}, 1) for one step of {self.name}; got shape {tuple(u.shape)}")
        _check_finite("u", u)
        (yy, uu), is_torch = _tensors(y, u)
        out = self._pack(*self._advance(self._unpack(yy), uu[:, 0]))
        return out if is_torch else out.numpy()

    def vorticity(self, y: Array) -> np.ndarray:
        """Vorticity ω = ∂v/∂x − ∂u/∂y [1/time] of full states ``y`` (..., N) -> (..., n, n)
        (spectral derivatives on the solver's grid; row index y, column index x)."""
        t = torch.as_tensor(np.asarray(self.check_states(np.asarray(y, dtype=np.float64).reshape(-1, self.state_dim))))
        grid, _, _ = self._solver(t.dtype, t.device)
        u, v, _, _ = self._unpack(t)
        lead = np.shape(y)[:-1]
        return grid.vorticity(u, v).numpy().reshape(*lead, self.n, self.n)

    def body(self, theta: Array) -> np.ndarray:
        """The body's mask χ ∈ [0, 1] (1 inside the wings) at opening angles ``theta`` (...,) rad,
        (..., n, n)."""
        th = torch.as_tensor(np.asarray(theta, dtype=np.float64))
        _, body, _ = self._solver(torch.float64, torch.device("cpu"))
        chi, _, _ = body.fields(th.reshape(-1), torch.zeros(th.numel(), dtype=torch.float64))
        return chi.numpy().reshape(*th.shape, self.n, self.n)

    def thrust(self, y0: Array, u: Array) -> np.ndarray:
        """Mean thrust per interval, (B, T): the −x component of the force the fluid exerts on
        the body (`flow2d.body_force`, per unit depth, box units), averaged over each interval's
        substeps; positive when the body is pushed upstream (−x), its wake going downstream."""
        y0 = self.check_states(y0)
        u = self.check_controls(u, batch=y0.shape[0])
        (y, uu), _ = _tensors(y0, u)
        state, out = self._unpack(y), []
        with torch.no_grad():
            for t in range(uu.shape[1]):
                per: list[torch.Tensor] = []
                state = self._advance(state, uu[:, t, 0], per)
                out.append(torch.stack(per).mean(0))
        return torch.stack(out, dim=1).numpy()

    def rest(self, theta: Array) -> np.ndarray:
        """Full states (B, N) of the fluid at the free stream (rest by default), zero pressure,
        with the wings at ``theta`` (B,) rad."""
        th = np.asarray(theta, dtype=np.float64).reshape(-1)
        y = np.zeros((th.size, self.state_dim))
        y[:, : self.cells] = self.inflow
        y[:, -1] = th
        return self.check_states(y, "the rest state")

    # ------------------------------------------------------------------ data
    def curves(self, seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The data distribution's angle curves, one per seed: angles at the interval ends
        (k, warmup + T + 1) and their difference quotients, the controls (k, warmup + T, 1)
        (module docstring)."""
        theta = np.empty((len(seeds), self.warmup + self.horizon + 1))
        t = np.arange(theta.shape[1]) * self.dt
        for i, seed in enumerate(seeds):
            rng = np.random.default_rng(seed)
            a = rng.uniform(0.1, 0.45)
            mid = rng.uniform(self.theta_min + a, self.theta_max - a)
            f1, f2, b = rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0), rng.uniform(0.0, 0.5)
            p1, p2 = rng.uniform(0, 2 * math.pi, 2)
            s = np.sin(2 * math.pi * f1 * t + p1) + b * np.sin(2 * math.pi * f2 * t + p2)
            theta[i] = mid + a * s / (1 + b)
        return theta, (np.diff(theta, axis=1) / self.dt)[..., None]

    def simulate_curves(self, theta: np.ndarray, rates: np.ndarray, batch: int = 4
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Data trajectories of given curves (`curves`): from rest at ``theta[:, 0]``, the
        ``warmup`` intervals discarded; returns full starts ``x0`` (k, N), observations
        (k, T+1, 3073) and the recorded controls (k, T, 1), float64. Simulated ``batch`` at a
        time."""
        k = theta.shape[0]
        x0 = np.empty((k, self.state_dim))
        obs = np.empty((k, self.horizon + 1, self.observation_dim))
        with torch.no_grad():
            for s in range(0, k, batch):
                rows = slice(s, min(s + batch, k))
                state = self._unpack(torch.as_tensor(self.rest(theta[rows, 0])))
                r = torch.as_tensor(rates[rows, :, 0], dtype=torch.float64)
                for t in range(self.warmup):
                    state = self._advance(state, r[:, t])
                x0[rows] = self._pack(*state).numpy()
                seq = [self._observe_parts(*state)]
                for t in range(self.warmup, self.warmup + self.horizon):
                    state = self._advance(state, r[:, t])
                    seq.append(self._observe_parts(*state))
                obs[rows] = torch.stack(seq, dim=1).numpy()
        return x0, obs, rates[:, self.warmup:].copy()

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Refused: a start state is the flow after a warm-up under its own curve, so starts and
        controls are drawn together (`curves`, `simulate_curves`), not apart as on the ODE cards."""
        raise NotImplementedError("jellyfish draws whole trajectories (see curves)")

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Refused, as `_sample_initial`."""
        raise NotImplementedError("jellyfish draws whole trajectories (see curves)")

    def _trajectories(self, rng: np.random.Generator, n: int, workers: int | None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``n`` trajectories of a stream: one seed per trajectory drawn here, in order, the
        curves and flows made from them in ``workers`` processes (blocks of consecutive rows),
        so the result does not depend on ``workers``."""
        seeds = [int(q) for q in rng.integers(0, 2**63 - 1, size=n)]
        workers = min(n, max(1, default_workers() if workers is None else int(workers)))
        if workers == 1:
            return self.simulate_curves(*self.curves(seeds))
        blocks = [list(b) for b in np.array_split(np.asarray(seeds, dtype=np.int64), workers)]
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            parts = list(pool.map(_simulate_seeds, [self.params] * workers, [[int(q) for q in b] for b in blocks]))
        return tuple(np.concatenate([part[i] for part in parts]) for i in range(3))  # type: ignore[return-value]

    def tasks(self, n: int, seed: int = 0, workers: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``n`` tasks: full start states (n, N) and observed ends (n, 3073) of held-out
        trajectories from the task stream of ``seed`` (disjoint from `dataset`'s)."""
        x0, obs, _ = self._trajectories(self._rng(seed, TASK_STREAM), self._check_count(n), workers)
        return x0, obs[:, -1].copy()

    def dataset(self, n: int, seed: int = 0, cache: bool = True, workers: int | None = None) -> Trajectories:
        """``n`` training trajectories: observations ``y`` (n, T+1, 3073) and controls ``u``
        (n, T, 1) with their full start states ``x0`` (n, N), in float32.

        Simulated in ``workers`` processes (`default_workers`, one torch thread each); the data
        do not depend on ``workers``. Cached as float32 .npy files in a folder under
        `dynamics.cache_dir` keyed by the card's parameters, ``n`` and ``seed``, and
        memory-mapped when read; ``cache=False`` neither reads nor writes the cache.

        Trajectory i has its own seed, the i-th draw of the stream of ``seed``, so
        ``dataset(n)`` is the first n rows of ``dataset(m)`` for any m > n: where no folder of
        ``n`` is cached but one of a larger m is (the smallest such), its first n rows are
        returned (memory-mapped, nothing simulated or written).
        """
        n = self._check_count(n)
        folder = cache_dir() / self.cache_key("data", n, int(seed)).replace(".npz", "")
        if cache:
            for source, rows in [(folder, n), *self._larger_caches(n, int(seed))]:
                if (source / "u.npy").exists():
                    try:
                        data = self._load(source)
                    except (OSError, ValueError):
                        continue  # a damaged folder: the next, or made again
                    return data if rows == n else data[:n]
        x0, obs, u = self._trajectories(self._rng(seed, DATA_STREAM), n, workers)
        data = Trajectories(obs.astype(np.float32), u.astype(np.float32), x0=x0.astype(np.float32))
        if cache:
            try:
                for key in ("x0", "y", "u"):  # u last: its presence marks a complete folder
                    atomic_write(folder / f"{key}.npy", lambda tmp, key=key: np.save(tmp, getattr(data, key)))
                return self._load(folder)
            except OSError as exc:
                warnings.warn(f"could not write the dataset cache {folder} ({exc}); continuing without it "
                              "(set SEDC_CACHE_DIR to a writable folder to cache datasets)", RuntimeWarning, stacklevel=2)
        return data

    def _larger_caches(self, n: int, seed: int) -> list[tuple[Path, int]]:
        """Cached data folders of this card and ``seed`` with more than ``n`` trajectories,
        smallest first, as (folder, size)."""
        head, tail = self.cache_key("data", n, seed).replace(".npz", "").split(f"-n{n}-")
        found = []
        for path in cache_dir().glob(f"{head}-n*-{tail}"):
            size = path.name[len(head) + 2:-len(tail) - 1]
            if size.isdigit() and int(size) > n:
                found.append((path, int(size)))
        return sorted(found, key=lambda item: item[1])

    def _load(self, folder: Path) -> Trajectories:
        data = Trajectories(np.load(folder / "y.npy", mmap_mode="r"), np.load(folder / "u.npy", mmap_mode="r"),
                            x0=np.load(folder / "x0.npy", mmap_mode="r"))
        if data.y.shape[1:] != (self.horizon + 1, self.observation_dim) or data.x0.shape[1:] != (self.state_dim,):
            raise ValueError(f"cached data in {folder} do not fit the card")
        return data


def _tensors(*xs: Array) -> tuple[list[torch.Tensor], bool]:
    """float64 tensors of ``xs`` (on the device of the first tensor among them) and whether
    any was a tensor (then the results stay tensors)."""
    out, _, is_torch = ControlSystem._convert(*xs)  # float64 tensors, or float64 NumPy arrays
    return [torch.as_tensor(x) for x in out], is_torch


def default_workers() -> int:
    """Processes that `Jellyfish.dataset` simulates in: the CPU count, at most 8."""
    return max(1, min(8, os.cpu_count() or 1))


def _simulate_seeds(params: dict[str, Any], seeds: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Worker of `Jellyfish._trajectories`: the trajectories of ``seeds`` in one process."""
    torch.set_num_threads(1)
    system = Jellyfish(**{k: tuple(v) if k == "hinge" else v for k, v in params.items()})
    return system.simulate_curves(*system.curves(seeds))
