"""Where the reproduction page's unit-minutes go: trainings, planning, the rest.

Reads a report folder (default ``docs/results``) and nothing else; nothing runs. For each unit
with a record (``units/<unit>.json``) it splits the unit's seconds (`comparisons.report.unit_seconds`,
all tries) into

* ``train``: the training seconds of the methods that trained their own model, read from the
  unit's ``run.json`` (``compare`` units) or ``results.json`` (the experiments). A method whose
  record names a ``shared_training`` (``sedc-cl`` after ``sedc``, or a model another unit
  trained) adds nothing, as it loaded that model, except one that started from a round-0 copy
  ("... before its GSF rounds"), which adds its own GSF rounds; of ``train``, ``gsf`` is the
  part the GSF rounds took (the ``seconds`` of each round in the method's ``gsf`` history);
* ``plan``: the planning seconds of every method (``plan_seconds``; the robustness study's
  ``seconds_per_task`` × tasks per condition, its SEDC open-loop plan, made once and counted
  in each condition and in each ``sedc-mpc`` row's seconds, counted once);
* ``rest``: the unit's seconds less both: the training sets' and the tasks' simulation (the
  dataset cache is per machine), the zero-control reference, loading shared models, writing,
  and every phase a unit's files do not itemise (the linear check records no per-method
  seconds, so all of its time falls here).

A unit whose own trainings and planning add up to more than its seconds did not run them one
after another in one process: it ran with ``--jobs 2`` (two worker processes side by side, so its
minutes are wall clock, not one core's; the record does not say), or it loaded trainings that an
earlier, stopped try saved in the training store (``<out>/.trainings``). Such a unit is flagged
``*``, and the ``from empty`` column gives ``train + plan`` for it, what it costs one process
from an empty folder, less its unknown ``rest`` (shown as 0); for every other unit it is the
unit's minutes.

It then prints the page's totals in each part and the ``--top`` largest single items (one
method's own training or planning in one unit), the figures a choice of what to cut from a
report that must fit a time budget starts from. The seconds are those of the runs the folder
holds, on the machine and code version that its units table gives for each unit.

    python bench/report_cost.py                        # docs/results
    python bench/report_cost.py --out runs/page --top 20
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, Iterator

ROOT = Path(__file__).resolve().parents[1]
# run as a script, this file's folder leads sys.path, and bench/sedc.py would shadow the package
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]
sys.path.insert(0, str(ROOT))

from comparisons.report import unit_seconds  # noqa: E402


def _method_records(obj: Any, name: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    """Every method record in a unit's results: a dict with a numeric ``train_seconds`` or
    ``plan_seconds``, named by the key it stands under (a seed's or row's key is skipped)."""
    if isinstance(obj, dict):
        if isinstance(obj.get("train_seconds"), (int, float)) or isinstance(obj.get("plan_seconds"), (int, float)):
            yield name, obj
            return
        for key, value in obj.items():
            yield from _method_records(value, key)
    elif isinstance(obj, list):
        for value in obj:
            yield from _method_records(value, name)


def unit_items(folder: Path) -> list[tuple[str, str, float]]:
    """``(kind, method, seconds)`` for one unit folder: ``train`` and ``gsf`` (a part of the
    same method's ``train``) for each method that trained its own model, ``plan`` for every
    method's planning. Reads ``run.json`` where the unit has one, else ``results.json``."""
    path = folder / "run.json"
    if not path.exists():
        path = folder / "results.json"
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    items: list[tuple[str, str, float]] = []
    if isinstance(data.get("train_seconds"), dict):  # the robustness study: one training per method
        n_tasks = int(data.get("n_tasks", 0))
        for method, seconds in data["train_seconds"].items():
            items.append(("train", method, float(seconds)))
        rows = data.get("rows", {})
        for i, row in enumerate(rows.values() if isinstance(rows, dict) else rows):
            for method, rec in row.get("methods", {}).items():
                per_task = rec.get("seconds_per_task")
                if not isinstance(per_task, (int, float)) or (method == "sedc" and i > 0):
                    continue  # SEDC's open-loop plan is made once and counted in every row it serves
                items.append(("plan", method, (float(per_task) - float(rec.get("sedc_seconds_per_task") or 0.0)) * n_tasks))
        return items
    for method, rec in _method_records(data.get("results", data.get("rows", data))):
        info = rec.get("info", {}) if isinstance(rec.get("info"), dict) else {}
        shared = str(rec.get("shared_training") or info.get("shared_training") or "")
        rounds = rec.get("gsf") or info.get("gsf") or []
        gsf = sum(float(r.get("seconds", 0.0)) for r in rounds if isinstance(r, dict))
        if not shared and isinstance(rec.get("train_seconds"), (int, float)):
            items.append(("train", method, float(rec["train_seconds"])))
            if gsf:
                items.append(("gsf", method, gsf))
        elif "before its GSF rounds" in shared and gsf:  # a round-0 copy: its own GSF rounds ran here
            items += [("train", method, gsf), ("gsf", method, gsf)]
        if isinstance(rec.get("plan_seconds"), (int, float)):
            items.append(("plan", method, float(rec["plan_seconds"])))
    return items


def main() -> None:
    """Print the per-unit split, the totals and the largest items."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results", help="report folder (default docs/results)")
    parser.add_argument("--top", type=int, default=12, help="largest single items to list (default 12)")
    args = parser.parse_args()
    records = sorted((args.out / "units").glob("*.json"))
    if not records:
        raise SystemExit(f"no unit records in {args.out / 'units'}: expected a report folder")
    totals = {"unit": 0.0, "empty": 0.0, "train": 0.0, "gsf": 0.0, "plan": 0.0, "rest": 0.0}
    largest: list[tuple[float, str]] = []
    print(f"{'unit':22s} {'minutes':>8s} {'from empty':>10s} {'train':>8s} {'of it GSF':>10s} {'plan':>8s} {'rest':>8s}  version")
    for path in records:
        record = json.loads(path.read_text())
        unit = record["unit"]
        seconds = unit_seconds(record)
        items = unit_items(args.out / unit)
        part = {k: sum(s for kind, _, s in items if kind == k) for k in ("train", "gsf", "plan")}
        itemised = part["train"] + part["plan"]
        flag = "*" if itemised > seconds else " "
        rest = max(seconds - itemised, 0.0)
        empty = max(seconds, itemised)
        for key, value in (("unit", seconds), ("rest", rest), ("empty", empty), *part.items()):
            totals[key] += value
        largest += [(s, f"{unit}: {method} {kind}") for kind, method, s in items if kind != "gsf"]
        print(f"{unit:22s} {seconds / 60:8.1f}{flag}{empty / 60:10.1f} {part['train'] / 60:8.1f} {part['gsf'] / 60:10.1f} "
              f"{part['plan'] / 60:8.1f} {rest / 60:8.1f}  {record.get('code_version', '—')}")
    print(f"{'total':22s} {totals['unit'] / 60:8.1f} {totals['empty'] / 60:10.1f} {totals['train'] / 60:8.1f} "
          f"{totals['gsf'] / 60:10.1f} {totals['plan'] / 60:8.1f} {totals['rest'] / 60:8.1f}")
    print("* its own trainings and planning exceed its minutes: it ran with --jobs 2 or loaded an earlier try's trainings")
    share = {k: 100 * totals[k] / totals["empty"] for k in ("train", "gsf", "plan", "rest")}
    print(f"shares of the from-empty minutes: own trainings {share['train']:.0f} % (their GSF rounds {share['gsf']:.0f} %), "
          f"planning {share['plan']:.0f} %, the rest {share['rest']:.0f} %")
    print(f"\nthe {args.top} largest single items (minutes):")
    for seconds, label in sorted(largest, reverse=True)[: args.top]:
        print(f"  {seconds / 60:7.1f}  {label}")


if __name__ == "__main__":
    main()
