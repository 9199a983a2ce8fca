"""What Ray costs on one machine, and what a second node buys: report units, same numbers.

Default: the preset smoke report units (`--sections`, default every unit of `report.UNITS`, 2 tasks each) run once
on the local pool with 2 processes (`report --units-at-once 2`) and once on a local Ray
instance of 2 CPUs (`report --executor ray`), one after the other in this one process; prints
both wall clocks (Ray's including starting and stopping its instance, and that start alone)
and their ratio, and checks that every unit's scores are the same (every field of its record but
the measured times and the trainings' provenance, which it prints where it differs). Each run
starts from an empty dataset cache of its own (``SEDC_CACHE_DIR``), so both simulate their training data.

``--nodes``: instead, the same units on a Ray cluster of two nodes of one CPU each
(`ray.cluster_utils.Cluster`, both on this machine) against one node of one CPU: the speed-up
of a second node. On one machine the nodes share its cores, memory and disk, so this shows
the scheduling across nodes and its overhead, not the speed-up of two machines.

The Ray instances listen on the loopback address only (they serve this process alone).

    python bench/ray_overhead.py [--sections rank-deficient,linear-check] [--nodes]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only (read when Ray is imported)
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from comparisons import report as rep  # noqa: E402
from comparisons.executors import RayExecutor  # noqa: E402


def _timing_key(key: str) -> bool:
    """Whether a record's field is a measured time (``seconds``, ``train_seconds``,
    ``seconds_per_task``, ...): the only numbers that may differ between two runs."""
    return key == "seconds" or key.endswith("_seconds") or "seconds_per" in key


def _scores(out: Path, units: list[str]) -> tuple[dict[str, object], dict[str, list[tuple[str, str]]]]:
    """Every unit's data without its measured times and its trainings' provenance, and that
    provenance: per unit, each (path, origin) of a method that loaded its training from another
    unit or method (``shared_training``). Which of two units that share a training trains it and
    which loads it depends on which starts first (and a Ray task trains its own); the loaded
    model is the one the unit would train, but it made no simulator calls in ``fit``, so the
    ``fit`` count of ``simulator_access`` is left out too."""
    shared: dict[str, list[tuple[str, str]]] = {u: [] for u in units}

    def strip(obj: object, unit: str, path: str, parent: str = "") -> object:
        if isinstance(obj, dict):
            if obj.get("shared_training"):
                shared[unit].append((path, str(obj["shared_training"])))
            return {k: strip(v, unit, f"{path}/{k}", k) for k, v in obj.items()
                    if not _timing_key(k) and k != "shared_training" and not (parent == "simulator_access" and k == "fit")}
        return [strip(v, unit, f"{path}[{i}]") for i, v in enumerate(obj)] if isinstance(obj, list) else obj

    scores = {u: strip(json.loads((out / "units" / f"{u}.json").read_text())["data"], u, "") for u in units}
    return scores, shared


def _first_difference(a: object, b: object, path: str = "") -> str | None:
    """The path of the first field where ``a`` and ``b`` differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                return f"{path}/{k} (in one run only)"
            d = _first_difference(a[k], b[k], f"{path}/{k}")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path} (lengths {len(a)} and {len(b)})"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else f"{path}: {a!r} against {b!r}"


def _compare(a: Path, b: Path, units: list[str]) -> None:
    """Print whether every unit's scores agree between the two runs, and where they do not."""
    (sa, ha), (sb, hb) = _scores(a, units), _scores(b, units)
    print(f"scores identical: {sa == sb}")
    for u in units:
        d = _first_difference(sa[u], sb[u])
        if d:
            print(f"  {u} differs first at {d}")
    for u in units:
        if ha[u] != hb[u]:
            print(f"  {u} shared other trainings (provenance only): {ha[u] or 'none'} against {hb[u] or 'none'}")


def _timed(what: str, run) -> float:
    start = time.perf_counter()
    run()
    seconds = time.perf_counter() - start
    print(f"{what}: {seconds:.1f} s", flush=True)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default=",".join(u.name for u in rep.UNITS), help="report units (default: all)")
    parser.add_argument("--tasks", type=int, default=2, help="tasks per unit (default 2)")
    parser.add_argument("--nodes", action="store_true", help="two Ray nodes of one CPU against one node of one CPU")
    parser.add_argument("--keep", default=None, metavar="DIR", help="copy both runs' report folders (a, b) into DIR")
    args = parser.parse_args()
    torch.set_num_threads(1)
    units = [u.name for u in rep.select_units(tuple(args.sections.split(",")))]
    kw = dict(preset="smoke", n_tasks=args.tasks, units=tuple(units), progress=None, threads=1)
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "a", Path(tmp) / "b"

        def cold(name: str) -> None:  # an empty dataset cache, seen by the workers started after this
            os.environ["SEDC_CACHE_DIR"] = str(Path(tmp) / f"cache-{name}")
        if not args.nodes:
            print(f"{len(units)} smoke report units, {args.tasks} tasks each, one torch thread per unit; {os.cpu_count()} cores")
            cold("local")
            first = _timed("local pool, 2 processes (--units-at-once 2)", lambda: rep.report(a, units_at_once=2, **kw))
            start = {}

            def on_ray() -> None:
                cold("ray")
                t = time.perf_counter()
                with RayExecutor(num_cpus=2) as ex:
                    start["s"] = time.perf_counter() - t
                    rep.report(b, executor=ex, **kw)

            second = _timed("Ray, local instance of 2 CPUs (--executor ray), start and stop included", on_ray)
            print(f"  of which starting the Ray instance: {start['s']:.1f} s")
            print(f"Ray / local: {second / first:.2f}")
        else:
            from ray.cluster_utils import Cluster

            def on(nodes: int, out: Path) -> None:
                cold(f"{nodes}-nodes")
                cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
                for _ in range(nodes - 1):
                    cluster.add_node(num_cpus=1)
                cluster.wait_for_nodes()
                try:
                    with RayExecutor(address=cluster.address) as ex:
                        rep.report(out, executor=ex, **kw)
                finally:
                    cluster.shutdown()

            print(f"{len(units)} smoke report units, {args.tasks} tasks each, one CPU per node; {os.cpu_count()} cores")
            first = _timed("Ray, 1 node of 1 CPU (cluster start included)", lambda: on(1, a))
            second = _timed("Ray, 2 nodes of 1 CPU each (cluster start included)", lambda: on(2, b))
            print(f"speed-up of the second node: {first / second:.2f}")
        _compare(a, b, units)
        if args.keep:
            shutil.copytree(tmp, args.keep, dirs_exist_ok=True, ignore=shutil.ignore_patterns("cache-*"))


if __name__ == "__main__":
    main()
