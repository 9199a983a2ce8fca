"""Which diffusion trainings the report's units ask for, and how many the units share.

Runs each unit of `comparisons.report` with `harness.run_method` replaced by a stand-in that
builds every method as the unit would (preset, budget, seed), notes its training on its data
(`training_key`, `initial_training_key`, `comparisons.trainings.data_digest`) and returns
without training or planning. Nothing trains, so the whole page is counted in minutes (most
of them the training sets' simulation). Per unit, in the page's order, it prints how many of
the unit's diffusion methods

* train a model no earlier row has (``new``),
* take a training from earlier in the same unit (``in unit``: ``sedc-cl`` after ``sedc``),
* take one that an earlier unit trained (``from unit``: what the report's training store,
  `comparisons.trainings`, saves),
* start from a round-0 copy and run only their own GSF rounds (``round 0``),

and the page's totals: the trainings a report runs with the store, and without it (each
unit on its own). It names the earlier units each unit takes from, and every such pair
that `comparisons.report.TRAINING_GROUPS` does not put in one group (units of two groups may
run side by side and then both train what they share). The linear check and the robustness studies train outside
`harness.run_method` and are left out (they share nothing); so are the jellyfish units by
default, whose training sets take hours to simulate (``--units`` names any units).

    python bench/report_trainings.py                    # every unit but the three above and the jellyfish
    python bench/report_trainings.py --units main-kuramoto,noise-kuramoto
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

torch.set_num_threads(1)
# run as a script, this file's folder leads sys.path, and bench/sedc.py would shadow the package
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

from comparisons import harness, report  # noqa: E402
from comparisons import methods as registry  # noqa: E402
from comparisons.trainings import data_digest  # noqa: E402

#: Units that train outside `harness.run_method` (nothing to count) or whose data take hours.
SKIPPED = ("linear-check", "robustness-kuramoto", "robustness-pendulum", "jellyfish", "jellyfish-published")


def events(units: list[report.Unit], preset: str, n_tasks: int) -> list[tuple[str, tuple[str, str], tuple[str, str] | None]]:
    """Every diffusion method each unit builds, in order: (unit, (training key, data digest),
    (initial training key, data digest) or None)."""
    out: list[tuple[str, tuple[str, str], tuple[str, str] | None]] = []
    original = harness.run_method
    current = {"unit": ""}

    def stand_in(name: str, system: Any, data: Any, y0: Any, yf: Any, preset: str = "cpu", seed: int = 0,
                 controller: Any = None, trained: Any = None, budget: Any = None) -> harness.MethodResult:
        ctrl = registry.build(name, system, preset, seed, budget)
        if hasattr(ctrl, "training_key"):
            digest = data_digest(data)
            initial = (ctrl.initial_training_key(), digest) if hasattr(ctrl, "initial_training_key") else None
            out.append((current["unit"], (ctrl.training_key(), digest), initial))
        return harness.MethodResult(name, "failed: counted by bench/report_trainings.py, not run")

    harness.run_method = stand_in
    try:
        with tempfile.TemporaryDirectory(prefix="report-trainings-") as tmp:
            ctx = report.Context(Path(tmp), preset, [0], n_tasks, 1, 1, None)
            for unit in units:
                current["unit"] = unit.name
                before = len(out)
                try:
                    unit.run(ctx)
                except Exception as exc:  # noqa: BLE001 - a unit's own tables need scores; its methods are built by then
                    if len(out) == before:  # it stopped before building any diffusion method: say so, do not count it as 0
                        print(f"{unit.name}: stopped before any diffusion method was built: {type(exc).__name__}: {exc}",
                              file=sys.stderr)
    finally:
        harness.run_method = original
    return out


def count(evs: list[tuple[str, tuple[str, str], tuple[str, str] | None]], across: bool
          ) -> tuple[dict[str, dict[str, int]], dict[str, set[str]]]:
    """Per unit: ``new``, ``in unit``, ``from unit`` and ``round 0`` (the module docstring),
    sharing across units (``across``: the report with its store) or only inside each; and
    per unit the earlier units it takes a training or a round-0 copy from."""
    page: dict[tuple[str, str], str] = {}  # (key, digest) -> the unit that trained it first
    own: dict[str, dict[tuple[str, str], str]] = {}  # the same, each unit on its own
    rows: dict[str, dict[str, int]] = {}
    donors: dict[str, set[str]] = {}
    for unit, full, initial in evs:
        row = rows.setdefault(unit, {"new": 0, "in unit": 0, "from unit": 0, "round 0": 0})
        took = donors.setdefault(unit, set())
        seen = page if across else own.setdefault(unit, {})
        if full in seen:
            row["in unit" if seen[full] == unit else "from unit"] += 1
            took.add(seen[full])
        elif initial is not None and initial in seen:
            row["round 0"] += 1
            took.add(seen[initial])
            seen[full] = unit
        else:
            row["new"] += 1
            seen[full] = unit
            if initial is not None:
                seen.setdefault(initial, unit)
    for unit, took in donors.items():
        took.discard(unit)
    return rows, donors


def main() -> None:
    """Print the table (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--tasks", type=int, default=50, help="the report's default tasks per unit (TASKS may lower it)")
    p.add_argument("--units", default="", help="comma-separated unit names (default: every unit but SKIPPED)")
    args = p.parse_args()
    names = tuple(x for x in args.units.split(",") if x)
    units = report.select_units((), names) if names else [u for u in report.UNITS if u.name not in SKIPPED]
    evs = events(units, args.preset, args.tasks)
    (shared, donors), (alone, _) = count(evs, across=True), count(evs, across=False)
    print("| unit | budget | new | in unit | from unit | round 0 | new without the store | takes from | group |")
    print("|---|---|---|---|---|---|---|---|---|")
    ctx = report.Context(Path("."), args.preset, [0], args.tasks, 1, 1, None)
    for unit, r in shared.items():
        budget = "preset" if ctx.budget(unit) is None else "shortened"
        print(f"| {unit} | {budget} | {r['new']} | {r['in unit']} | {r['from unit']} | {r['round 0']} | {alone[unit]['new']} "
              f"| {', '.join(sorted(donors[unit])) or '—'} | {report.unit_group(unit) or '—'} |")
    total = lambda rows, k: sum(r[k] for r in rows.values())  # noqa: E731
    print(f"\ntrainings from scratch: {total(shared, 'new')} with the store, {total(alone, 'new')} without it; "
          f"GSF rounds from a round-0 copy: {total(shared, 'round 0')} with it, {total(alone, 'round 0')} without")
    # units of different groups may run side by side (report.unit_group) and then both train what they share
    apart = sorted(f"{u} takes from {d}" for u, ds in donors.items() for d in ds
                   if report.unit_group(u) is None or report.unit_group(u) != report.unit_group(d))
    print("units that share a training across report.TRAINING_GROUPS: " + ("; ".join(apart) if apart else "none"))


if __name__ == "__main__":
    main()
