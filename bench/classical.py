"""Time per task and IPOPT iterations of the classical controllers.

    python bench/classical.py [--tasks 5] [--train-size 300] [--preset cpu] [--burgers-iters 3] [--threads 1]

For each controller on pendulum and kuramoto (and the oracle on burgers, with an IPOPT
iteration cap) prints: fit seconds, plan seconds per task, IPOPT iterations per task (mean;
for receding NMPC summed over its steps), and the mean target loss and energy of the plans
re-simulated in the true system. Targets: oracle ≤ 1 s per kuramoto task, ≤ 2 s per
pendulum task.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# run as a script, this file's folder comes first on sys.path and its name would shadow the
# `classical` package
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

import numpy as np  # noqa: E402

import classical  # noqa: E402
import dynamics  # noqa: E402
from comparisons.executors import set_threads  # noqa: E402


def run(method: str, system: dynamics.ControlSystem, n_tasks: int, data: dynamics.Trajectories, preset: str, **kw: object) -> dict[str, object]:
    ctrl = classical.NonlinearMPC(system, preset=preset, **kw) if kw else classical.from_name(method, system, preset=preset)
    start = time.perf_counter()
    ctrl.fit(data)
    fit_s = time.perf_counter() - start
    y0, yf = system.tasks(n_tasks, seed=0)
    start = time.perf_counter()
    plan = ctrl.plan(y0, yf)
    plan_s = (time.perf_counter() - start) / n_tasks
    score = dynamics.evaluate(system, y0, yf, plan.u)
    iters = plan.info.get("iterations")
    ok = sum(s in ("ok", "optimal", "Solve_Succeeded") for s in plan.info["status"])
    return {
        "system": system.name, "method": method, "fit_s": fit_s, "plan_s": plan_s,
        "iters": float(np.mean(iters)) if iters is not None else None,
        "target_loss": float(np.mean(score["target_loss"])), "energy": float(np.mean(score["energy"])),
        "ok": f"{ok}/{n_tasks}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=5)
    parser.add_argument("--train-size", type=int, default=300)
    parser.add_argument("--preset", default="cpu", choices=["smoke", "cpu", "paper"])
    parser.add_argument("--burgers-iters", type=int, default=3, help="IPOPT iteration cap of the burgers oracle")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch and BLAS threads (comparisons.executors.set_threads; default 1)")
    args = parser.parse_args()
    set_threads(args.threads)

    rows = []
    for name in ("pendulum", "kuramoto"):
        system = dynamics.make(name)
        data = system.dataset(args.train_size, seed=0)
        for method in ("pid", "linear-mpc", "nmpc", "oracle", "learned-mpc"):
            rows.append(run(method, system, args.tasks, data, args.preset))
            print(_fmt(rows[-1]), flush=True)
    burgers = dynamics.make("burgers")
    rows.append(run("oracle", burgers, 1, burgers.dataset(2, seed=0), args.preset, max_iter=args.burgers_iters))
    rows[-1]["method"] = f"oracle (max_iter={args.burgers_iters})"
    print(_fmt(rows[-1]), flush=True)

    print("\n| system | method | fit s | plan s/task | IPOPT iters/task | target loss | energy | solved |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        it = "-" if r["iters"] is None else f"{r['iters']:.1f}"
        print(f"| {r['system']} | {r['method']} | {r['fit_s']:.2f} | {r['plan_s']:.3f} | {it} | {r['target_loss']:.3e} | {r['energy']:.4g} | {r['ok']} |")


def _fmt(r: dict[str, object]) -> str:
    return " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())


if __name__ == "__main__":
    main()
