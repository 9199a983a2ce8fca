"""Pieces shared by the learned-policy baselines `bc` and `bppo`.

* **Goal-conditioned features** of ``(y_t, g, k)``: the state, the goal and their difference,
  with angle-valued components (``system.angular``) embedded as ``(sin, cos)`` (of the angle,
  and of the angular difference ``g - y``), plus the fraction of the horizon still to go
  ``k / T``. Features are standardised with statistics of the training pairs.
* **Hindsight relabelling** (`sample_pairs`, `relabel_batch`): a pair ``(t, s)``, ``t < s``, of
  one training trajectory turns the recorded control ``u_t`` into a demonstration of
  "reach ``g = y_s`` in ``k = s - t`` intervals from ``y_t``". With ``s = T`` the goal is the
  trajectory's final state (the test-task distribution: start and end of one trajectory);
  with an intermediate ``s`` the pair is still a valid task because every system here is
  autonomous (``rhs(y, u)`` has no explicit time), so only the intervals left matter.
* **Gaussian MLP policy** (`GaussianPolicy`): ``π(u | y, g, k) = N(μ_θ(x), diag σ²)`` in
  standardised control units, ``σ`` state independent.
* **Closed-loop execution** (`closed_loop`): ``u_t = μ(y_t, yf, T - t)`` applied to the plant
  with ``system.step``, batched over tasks.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from torch import nn

from dynamics import ControlSystem, Plant, as_plant

#: Goal relabelling schemes: the final state only, or the final state mixed with future states.
RELABELS = ("final", "future")


def split_trajectories(n: int, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random split of ``n`` trajectory indices into (train, validation); the validation part
    holds ``max(1, round(fraction * n))`` rows, and is the training set itself when ``n < 2``."""
    if n < 2:
        idx = np.arange(n)
        return idx, idx
    k = min(n - 1, max(1, int(round(fraction * n))))
    perm = rng.permutation(n)
    return np.sort(perm[k:]), np.sort(perm[:k])


def sample_pairs(
    traj: np.ndarray, T: int, size: int, rng: np.random.Generator, relabel: str, final_fraction: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw ``size`` relabelled pairs ``(i, t, s)``: trajectory ``i`` from ``traj``, control
    interval ``t``, goal index ``s > t``.

    ``relabel="final"``: ``s = T`` always, ``t`` uniform on ``0..T-1``.
    ``relabel="future"``: a fraction ``final_fraction`` as above; the rest uniform over all
    ``T (T + 1) / 2`` pairs ``0 <= t < s <= T``.
    """
    i = traj[rng.integers(0, len(traj), size)]
    t = rng.integers(0, T, size)
    s = np.full(size, T)
    if relabel == "future":
        a = rng.integers(0, T + 1, size)
        b = rng.integers(0, T, size)
        b = b + (b >= a)  # two distinct indices of 0..T, uniform over unordered pairs
        future = rng.random(size) >= final_fraction
        t = np.where(future, np.minimum(a, b), t)
        s = np.where(future, np.maximum(a, b), s)
    elif relabel != "final":
        raise ValueError(f"unknown relabel {relabel!r}; expected one of {', '.join(RELABELS)}")
    return i, t, s


def final_pairs(traj: np.ndarray, T: int, cap: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every ``(i, t, T)`` of the trajectories ``traj`` (the task distribution), subsampled
    without replacement to at most ``cap`` rows."""
    i, t = np.meshgrid(traj, np.arange(T), indexing="ij")
    i, t = i.ravel(), t.ravel()
    if len(i) > cap:
        keep = np.sort(rng.choice(len(i), size=cap, replace=False))
        i, t = i[keep], t[keep]
    return i, t, np.full(len(i), T)


def relabel_batch(y: np.ndarray, u: np.ndarray, i: np.ndarray, t: np.ndarray, s: np.ndarray) -> dict[str, np.ndarray]:
    """Hindsight-relabelled rows from trajectories ``y`` (n, T+1, N), ``u`` (n, T, M):

    ``state = y[i, t]``, ``control = u[i, t]``, ``next_state = y[i, t + 1]``,
    ``goal = y[i, s]`` and ``remaining = s - t`` (control intervals left, ``>= 1``).
    """
    return {
        "state": y[i, t],
        "control": u[i, t],
        "next_state": y[i, t + 1],
        "goal": y[i, s],
        "remaining": (s - t).astype(np.float64),
    }


def raw_features(y: torch.Tensor, g: torch.Tensor, remaining: torch.Tensor, angular: tuple[int, ...], horizon: int) -> torch.Tensor:
    """Unnormalised features ``[φ(y), φ(g), δ(g, y), k / T]`` of (B, N), (B, N), (B,) inputs.

    ``φ`` keeps plain components and maps angular ones to ``(sin, cos)``; ``δ`` is ``g - y`` on
    every component plus ``(sin(g - y), cos(g - y))`` on angular ones. The raw difference stays
    for angles too because the target loss compares unwrapped angles: ``g`` and ``g + 2π`` are
    different targets. Shape (B, 3N + 4|A| + 1) for |A| angular components.
    """
    N = y.shape[1]
    ang = list(angular)
    lin = [j for j in range(N) if j not in set(ang)]
    parts = []
    for v in (y, g):
        parts += [v[:, lin], torch.sin(v[:, ang]), torch.cos(v[:, ang])]
    d = g - y
    parts += [d, torch.sin(d[:, ang]), torch.cos(d[:, ang]), (remaining / horizon)[:, None]]
    return torch.cat(parts, dim=1)


def mlp(inputs: int, hidden: int, layers: int, outputs: int) -> nn.Sequential:
    """``layers`` hidden layers of width ``hidden`` with SiLU, then a linear output layer."""
    mods: list[nn.Module] = []
    width = inputs
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.SiLU()]
        width = hidden
    mods.append(nn.Linear(width, outputs))
    return nn.Sequential(*mods)


class Standardizer(nn.Module):
    """Per-component affine map ``z = (x - mean) / std`` with stored statistics (buffers)."""

    def __init__(self, x: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("mean", x.mean(0))
        self.register_buffer("std", x.std(0).clamp_min(1e-6) if len(x) > 1 else torch.ones(x.shape[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / std`` for (B, D) rows."""
        return (x - self.mean) / self.std

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """``z * std + mean`` for (B, D) rows (back to physical units)."""
        return z * self.std + self.mean


class GoalEncoder(nn.Module):
    """Standardised goal-conditioned features ``x(y, g, k)`` (see `raw_features`) of a system."""

    def __init__(self, system: ControlSystem, y: torch.Tensor, g: torch.Tensor, remaining: torch.Tensor) -> None:
        super().__init__()
        self.angular, self.horizon = tuple(system.angular), int(system.horizon)
        self.norm = Standardizer(raw_features(y, g, remaining, self.angular, self.horizon))
        self.dim = int(self.norm.mean.shape[0])

    def forward(self, y: torch.Tensor, g: torch.Tensor, remaining: torch.Tensor) -> torch.Tensor:
        """Features (B, dim) of states (B, N), goals (B, N) and intervals left (B,)."""
        return self.norm(raw_features(y, g, remaining, self.angular, self.horizon))


class GaussianPolicy(nn.Module):
    """``π(u | y, g, k) = N(μ_θ(x), diag exp(2 log σ))`` in standardised control units.

    ``x`` are the `GoalEncoder` features; ``controls`` maps standardised controls back to the
    system's units (``u = z * std_u + mean_u``). ``log_std`` (M,) is state independent.
    """

    def __init__(self, encoder: GoalEncoder, controls: Standardizer, hidden: int, layers: int) -> None:
        super().__init__()
        self.encoder, self.controls = encoder, controls
        M = int(controls.mean.shape[0])
        self.net = mlp(encoder.dim, hidden, layers, M)
        self.log_std = nn.Parameter(torch.zeros(M))

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised mean control μ_θ(x), (B, M)."""
        return self.net(x)

    def log_prob(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``log π(z | x)`` summed over the M control components, (B,)."""
        return torch.distributions.Normal(self.net(x), self.log_std.exp()).log_prob(z).sum(-1)

    def entropy(self) -> torch.Tensor:
        """Entropy of the (state-independent) diagonal Gaussian, a scalar."""
        return (0.5 + 0.5 * np.log(2 * np.pi) + self.log_std).sum()

    def sample(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Standardised controls ``z ~ π(· | x)`` drawn with ``generator``, (B, M)."""
        mu = self.net(x)
        return mu + self.log_std.exp() * torch.randn(mu.shape, generator=generator, dtype=mu.dtype)

    @torch.no_grad()
    def act(self, y: np.ndarray, g: np.ndarray, remaining: np.ndarray) -> np.ndarray:
        """Mean control in system units, float64 (B, M), for (B, N) states and goals."""
        x = self.encoder(*(torch.as_tensor(a, dtype=torch.float32) for a in (y, g, remaining)))
        return self.controls.inverse(self.net(x)).to(torch.float64).numpy()


def seeded(seed: int, build: Any) -> Any:
    """``build()`` under a private copy of torch's global RNG seeded with ``seed`` (for the
    default initialisers of ``nn.Linear``); the caller's global RNG state is left untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy of ``module`` with gradients off (a fixed reference policy or target net)."""
    out = copy.deepcopy(module)
    for p in out.parameters():
        p.requires_grad_(False)
    return out


def closed_loop(system: ControlSystem, policy: GaussianPolicy, y0: np.ndarray, yf: np.ndarray,
                plant: Plant | ControlSystem | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Run ``u_t = μ(y_t, yf, T - t)`` against the plant, ``y_{t+1} = plant.step(y_t, u_t, t)``
    (``plant``: default ``system``; row b is the plant's task b, `dynamics.Plant`).

    Returns ``u`` (B, T, M), the visited states ``y`` (B, T+1, N) and a per-task status: ``"ok"``,
    or ``"diverged at interval t"`` when the plant state became non-finite (that task's later
    controls are then zero and its later states repeat the last finite state).
    """
    plant = as_plant(plant, system)
    B, T = y0.shape[0], system.horizon
    u = np.zeros((B, T, system.control_dim))
    y = np.zeros((B, T + 1, system.state_dim))
    y[:, 0] = y0
    alive = np.ones(B, dtype=bool)
    status = ["ok"] * B
    for t in range(T):
        rows = np.flatnonzero(alive)
        y[:, t + 1] = y[:, t]
        if len(rows) == 0:
            continue
        u_t = policy.act(y[rows, t], yf[rows], np.full(len(rows), float(T - t)))
        bad = ~np.isfinite(u_t).all(1)
        u_t[bad] = 0.0
        with np.errstate(all="ignore"):
            nxt = np.asarray(plant.step(y[rows, t], u_t, t, rows), dtype=np.float64)
        u[rows, t] = u_t
        finite = np.isfinite(nxt).all(1) & ~bad
        y[rows[finite], t + 1] = nxt[finite]
        for r in rows[~finite]:
            status[r] = f"diverged at interval {t}"
        alive[rows[~finite]] = False
    return u, y, status
