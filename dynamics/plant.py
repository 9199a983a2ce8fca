"""The plant a closed loop runs in: the true system, or a perturbed copy of it.

A controller is built with a model (a `ControlSystem`); a closed-loop controller runs its loop
against a plant. By default the plant is the model itself. A `Plant` adds what a real process
adds to its model, per task ``b`` and control interval ``t``:

    y_{t+1} = F_p(y_t, u_t) + w_{b,t} + [t + 1 = t_d] · d_b

* ``F_p``: one control interval of ``system`` (`ControlSystem.step`), which may be built with
  parameters other than the controller's model (parameter mismatch);
* ``w`` (B, T, N): additive process noise per interval, drawn once and indexed by task and step,
  so that every method meets the same realisation (common random numbers);
* ``d`` (B, N): an impulse that kicks the state once, on arrival at step ``t_d``.

The re-simulation that scores a method (`Plant.simulate`) applies the same ``w`` and ``d`` to
the method's applied controls, so the states a closed loop measured and the states its
controls re-simulate to are the same. A `Plant` without noise and impulse is the system itself:
`Plant.step` is ``system.step`` and `Plant.simulate` is ``system.simulate``, bit for bit.

Rows: a `Plant` holds ``w`` and ``d`` for a fixed list of tasks. A loop that advances only some
of its tasks names them (``rows``, indices into the plant's tasks); `Plant.tasks` gives the
plant of a subset (the tasks one ``plan`` call receives).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import ControlSystem


class Plant:
    """A process to control: ``system``'s interval map plus noise and an impulse (module docstring).

    Parameters
    ----------
    system : ControlSystem
        The plant's own dynamics ``F_p`` (a mismatched copy of the model, or the model itself).
    noise : (B, T, N) array, optional
        Additive state noise ``w[b, t]`` added after interval ``t`` of task ``b`` (state units).
    impulse : (B, N) array, optional
        The kick ``d[b]`` added to the state on arrival at step ``impulse_step``.
    impulse_step : int, optional
        ``t_d`` in 1..T; required with ``impulse``.
    label : str
        A name for tables ("nominal", "noise 0.1", …).
    """

    def __init__(self, system: ControlSystem, noise: Any = None, impulse: Any = None,
                 impulse_step: int | None = None, label: str = "nominal") -> None:
        if not isinstance(system, ControlSystem):
            raise ValueError(f"Plant needs a dynamics.ControlSystem; got {type(system).__name__}")
        self.system = system
        N, T = system.state_dim, system.horizon
        self.noise = None if noise is None else np.array(noise, dtype=np.float64)
        if self.noise is not None and (self.noise.ndim != 3 or self.noise.shape[1:] != (T, N) or not np.isfinite(self.noise).all()):
            raise ValueError(f"noise must be a finite array of shape (B, {T}, {N}) for {system.name}; got shape {self.noise.shape}")
        self.impulse = None if impulse is None else np.array(impulse, dtype=np.float64)
        if self.impulse is not None:
            if self.impulse.ndim != 2 or self.impulse.shape[1] != N or not np.isfinite(self.impulse).all():
                raise ValueError(f"impulse must be a finite array of shape (B, {N}) for {system.name}; got shape {self.impulse.shape}")
            if isinstance(impulse_step, bool) or not isinstance(impulse_step, (int, np.integer)) or not 1 <= impulse_step <= T:
                raise ValueError(f"impulse_step must be an int in 1..{T} with an impulse; got {impulse_step!r}")
        if self.noise is not None and self.impulse is not None and len(self.noise) != len(self.impulse):
            raise ValueError(f"noise and impulse must cover the same tasks; got {len(self.noise)} and {len(self.impulse)}")
        self.impulse_step = None if self.impulse is None else int(impulse_step)  # type: ignore[arg-type]
        self.label = str(label)

    # the system's face, so that a loop can read sizes from a plant as from a system
    @property
    def name(self) -> str:
        """The system's name."""
        return self.system.name

    @property
    def state_dim(self) -> int:
        """N, the state's size (the system's)."""
        return self.system.state_dim

    @property
    def control_dim(self) -> int:
        """M, the control's size (the system's)."""
        return self.system.control_dim

    @property
    def horizon(self) -> int:
        """T, the number of control intervals (the system's)."""
        return self.system.horizon

    @property
    def dt(self) -> float:
        """The control interval in seconds (the system's)."""
        return self.system.dt

    @property
    def dx(self) -> float:
        """The grid spacing of a field system's energy (the system's; 1 for a lumped one)."""
        return self.system.dx

    @property
    def n_tasks(self) -> int | None:
        """How many tasks the noise and impulse cover (None: any number, the plant is deterministic)."""
        for a in (self.noise, self.impulse):
            if a is not None:
                return len(a)
        return None

    @property
    def perturbed(self) -> bool:
        """Whether anything is added to ``system``'s interval map."""
        return self.noise is not None or self.impulse is not None

    def tasks(self, rows: Any) -> "Plant":
        """The plant of tasks ``rows`` (indices into this plant's tasks): their noise and impulse."""
        if not self.perturbed:
            return self
        rows = self._rows(rows, None)
        return Plant(self.system, None if self.noise is None else self.noise[rows],
                     None if self.impulse is None else self.impulse[rows], self.impulse_step, self.label)

    def _rows(self, rows: Any, batch: int | None) -> np.ndarray:
        n = self.n_tasks
        rows = np.arange(n if batch is None else batch) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)
        if n is not None and (rows.size and (rows.min() < 0 or rows.max() >= n)):
            raise ValueError(f"rows must index the plant's {n} tasks; got {rows.min()}..{rows.max()}")
        if batch is not None and rows.size != batch:
            raise ValueError(f"rows names {rows.size} tasks for a batch of {batch}")
        return rows

    def step(self, y: Any, u: Any, t: int, rows: Any = None) -> np.ndarray:
        """``y_{t+1}`` (B, N) of tasks ``rows`` (default: all, in order) from ``y`` (B, N) under ``u`` (B, M)
        held over interval ``t`` (0-based)."""
        y_next = np.asarray(self.system.step(y, u), dtype=np.float64)
        if not self.perturbed:
            return y_next
        if not 0 <= int(t) < self.horizon:
            raise ValueError(f"t must be a step in 0..{self.horizon - 1}; got {t!r}")
        r = self._rows(rows, y_next.shape[0])
        if self.noise is not None:
            y_next = y_next + self.noise[r, int(t)]
        if self.impulse is not None and int(t) + 1 == self.impulse_step:
            y_next = y_next + self.impulse[r]
        return y_next

    def simulate(self, y0: Any, u: Any, rows: Any = None) -> np.ndarray:
        """The states (B, T+1, N) of ``u`` (B, T, M) applied from ``y0`` (B, N) in the plant,
        interval by interval with the noise and impulse of tasks ``rows``. A task whose state
        becomes non-finite stays NaN from there on (a diverged re-simulation, not an error)."""
        if not self.perturbed:
            return np.asarray(self.system.simulate(y0, u), dtype=np.float64)
        y = np.asarray(self.system.check_states(y0), dtype=np.float64)
        u = np.asarray(self.system.check_controls(u, batch=y.shape[0]), dtype=np.float64)
        r = self._rows(rows, y.shape[0])
        states = [y]
        for t in range(u.shape[1]):
            live = np.isfinite(y).all(axis=1)
            nxt = np.full_like(y, np.nan)
            if live.any():
                with np.errstate(all="ignore"):
                    nxt[live] = self.step(y[live], u[live, t], t, r[live])
            y = nxt
            states.append(y)
        return np.stack(states, axis=1)

    def __repr__(self) -> str:
        return f"Plant({self.system!r}, {self.label})"


def as_plant(plant: Any, model: ControlSystem) -> Plant:
    """The plant a controller of ``model`` runs in: ``plant`` (a `Plant` or a `ControlSystem`),
    or ``model`` itself when ``plant`` is None. Its state and control sizes and horizon must be
    the model's (ValueError otherwise)."""
    p = Plant(model) if plant is None else plant if isinstance(plant, Plant) else Plant(plant) if isinstance(plant, ControlSystem) else None
    if p is None:
        raise ValueError(f"plant must be a dynamics.Plant or dynamics.ControlSystem; got {type(plant).__name__}")
    want = (model.state_dim, model.control_dim, model.horizon)
    if (p.state_dim, p.control_dim, p.horizon) != want:
        raise ValueError(f"plant must be a system with (state_dim, control_dim, horizon) = {want} like the model {model.name}; "
                         f"got {(p.state_dim, p.control_dim, p.horizon)}")
    return p
