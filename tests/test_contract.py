"""The shared contract of every controller × every system it applies to (DESIGN section 3).

To add controllers (e.g. the SEDC family), append `Entry` rows to `CONTROLLERS`: a name, a
``build(system, seed)`` factory using a small preset, and an ``applies(system)`` predicate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pytest
import torch

import classical
import dynamics
import sedc
from comparisons import methods


@dataclass(frozen=True)
class Entry:
    """One controller under contract."""

    name: str
    build: Callable[[dynamics.ControlSystem, int], Any]
    applies: Callable[[dynamics.ControlSystem], bool]
    #: systems on which this controller's case takes long enough to be marked slow
    slow_on: tuple[str, ...] = ()


def _classical(name: str, slow_on: tuple[str, ...] = ()) -> Entry:
    return Entry(
        name,
        lambda system, seed: classical.from_name(name, system, preset="smoke", seed=seed),
        lambda system: classical.applicable(name, system),
        slow_on,
    )


CONTROLLERS: list[Entry] = [
    _classical("pid"),
    _classical("min-energy"),
    _classical("linear-mpc", slow_on=("burgers",)),
    _classical("nmpc", slow_on=("swing39",)),
    _classical("oracle", slow_on=("burgers",)),
    _classical("learned-mpc"),
    _classical("bc"),
    _classical("bppo"),
    # SEDC and its peers: every configuration and peer (rdm, diffphycon) on kuramoto (angles,
    # M = 8) and rank_deficient (a singular input map); `sedc` itself on every system. The
    # remaining pairs run with -m slow (the variants share SEDC's code paths).
    *[
        Entry(name, (lambda system, seed, _n=name: sedc.from_name(_n, system, preset="smoke", seed=seed)),
              lambda system: True,
              slow_on=tuple(n for n in dynamics.names() if name != "sedc" and n not in ("kuramoto", "rank_deficient"))
              + (("burgers", "pendulum") if name == "sedc" else ()))
        for name in sedc.names()  # every METHODS configuration and the PEERS
    ],
    # SEDC's plan warm-starting MPC (comparisons.hybrid): on the oscillator by default, the
    # rest with -m slow (the parts are SEDC's and the MPCs' own, under contract above)
    *[
        Entry(name, (lambda system, seed, _n=name: methods.build(_n, system, "smoke", seed)),
              (lambda system, _n=name: methods.lookup(_n).applies(system)),
              slow_on=tuple(n for n in dynamics.names() if n != "oscillator"))
        for name in ("sedc-mpc", "sedc-mpc-full", "sedc-mpc-learned")
    ],
    Entry(
        "data-driven-min-energy",
        lambda system, seed: classical.DataDrivenMinimumEnergy(system),
        lambda system: isinstance(system, dynamics.LinearSystem),
    ),
]

N_DATA, N_TASKS = 40, 2
_SYSTEMS = {name: dynamics.make(name) for name in dynamics.names()}


def _cases() -> list[Any]:
    cases = []
    for entry in CONTROLLERS:
        for name, system in _SYSTEMS.items():
            if entry.applies(system):
                marks = [pytest.mark.slow] if name in entry.slow_on else []
                cases.append(pytest.param(entry, name, id=f"{entry.name}-{name}", marks=marks))
    return cases


def _fitted(entry: Entry, system: dynamics.ControlSystem, seed: int = 0) -> Any:
    return entry.build(system, seed).fit(system.dataset(N_DATA, seed=0))


@pytest.mark.parametrize(("entry", "system_name"), _cases())
def test_contract(entry: Entry, system_name: str) -> None:
    system = _SYSTEMS[system_name]
    y0, yf = system.tasks(N_TASKS, seed=1)
    T, N, M = system.horizon, system.state_dim, system.control_dim

    ctrl = _fitted(entry, system)
    assert isinstance(ctrl, dynamics.Controller)
    plan = ctrl.plan(y0, yf)
    assert isinstance(plan, dynamics.Plan)
    assert isinstance(plan.u, np.ndarray) and plan.u.dtype == np.float64
    assert plan.u.shape == (N_TASKS, T, M)
    assert np.all(np.isfinite(plan.u))
    if plan.y_pred is not None:
        assert plan.y_pred.shape == (N_TASKS, T + 1, N)
    assert len(plan.info["status"]) == N_TASKS
    if "solve_seconds" in plan.info:  # per-task solvers (MPC) time each task; batched ones need not
        assert len(plan.info["solve_seconds"]) == N_TASKS
    score = dynamics.evaluate(system, y0, yf, plan.u)
    assert score["target_loss"].shape == (N_TASKS,)

    again = _fitted(entry, system).plan(y0, yf)
    np.testing.assert_array_equal(again.u, plan.u)

    torch_plan = ctrl.plan(torch.as_tensor(y0), torch.as_tensor(yf))
    np.testing.assert_allclose(torch_plan.u, plan.u, rtol=0, atol=1e-9)

    with pytest.raises(ValueError, match=r"shape \(B, "):
        ctrl.plan(np.zeros((N_TASKS, N + 1)), yf)
    with pytest.raises(ValueError, match="shape"):
        ctrl.plan(y0[0], yf[0])
    bad = y0.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ctrl.plan(bad, yf)
    with pytest.raises(ValueError, match="yf"):
        ctrl.plan(y0, yf[:1])


def test_registry_covers_every_method_and_refuses_the_rest() -> None:
    assert {e.name for e in CONTROLLERS} >= set(classical.METHODS)
    with pytest.raises(ValueError, match="unknown classical method"):
        classical.from_name("no-such-method", _SYSTEMS["pendulum"])
    with pytest.raises(ValueError, match="LinearSystem"):
        classical.from_name("min-energy", _SYSTEMS["pendulum"])
    with pytest.raises(ValueError, match="impractical"):
        classical.from_name("nmpc", _SYSTEMS["burgers"])
    with pytest.raises(ValueError, match="first-order effect"):
        classical.from_name("pid", _SYSTEMS["nonaffine_mimo"])
    for name in classical.METHODS:
        assert classical.applicable(name, _SYSTEMS["oscillator"])
