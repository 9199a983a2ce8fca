"""Choose λ of the published SEDC's guidance per system from the paper's set, on training data.

The seed paper guides with λ ∈ {0.1, 0.01, 0.001} and does not say which per system. This
benchmark picks one the way a user of the paper would, without the test tasks: it trains
``sedc-paper`` without GSF on ``--train-size`` trajectories (preset cpu, ``--budget`` may
shorten it), plans the start/target pairs of the model's held-out *training* trajectories (its
validation split) open loop with every λ of the set, simulates them, and keeps the λ with the
lowest mean energy among those whose mean target loss is at most ``--tolerance`` (2) times the
smallest over the set. ``--write`` stores the choices in ``sedc/data/paper_guidance.json``, where
`sedc.paper_guidance_scale` reads them (systems not in the file get its ``default``, 0.01).

    python bench/paper_guidance.py kuramoto pendulum burgers swing39 --budget train_steps=1000 --write
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import torch

import dynamics
import sedc
from dynamics.metrics import evaluate

TABLE = Path(sedc.__file__).parent / "data" / "paper_guidance.json"


def choose(system: dynamics.ControlSystem, train_size: int, seed: int, budget: dict, pairs: int, tolerance: float) -> dict:
    """Train, plan the held-out training pairs with every λ, and pick (see the module docstring)."""
    data = system.dataset(train_size, seed=seed)
    t0 = time.perf_counter()
    model = sedc.from_name("sedc-paper", system, preset="cpu", seed=seed, budget={**budget, "gsf_rounds": 0}, quiet=True).fit(data)
    train_s = time.perf_counter() - t0
    held_out = model._split(data)[1][:pairs]
    y0, yf = held_out.y[:, 0], held_out.y[:, -1]
    rows = {}
    for lam in sedc.PAPER_GUIDANCE_SCALES:
        t0 = time.perf_counter()
        ev = evaluate(system, y0, yf, model.plan(y0, yf, guidance_scale=lam).u)
        rows[lam] = {"target_loss": float(ev["target_loss"].mean()), "energy": float(ev["energy"].mean()),
                     "plan_seconds": time.perf_counter() - t0}
    best = min(r["target_loss"] for r in rows.values())
    ok = [lam for lam, r in rows.items() if r["target_loss"] <= tolerance * best]
    pick = min(ok, key=lambda lam: rows[lam]["energy"])
    return {"choice": pick, "rows": rows, "pairs": int(len(y0)), "train_seconds": train_s}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("systems", nargs="+", help=f"systems among {', '.join(dynamics.names())}")
    p.add_argument("--train-size", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pairs", type=int, default=64, help="held-out training pairs planned per λ")
    p.add_argument("--tolerance", type=float, default=2.0)
    p.add_argument("--budget", action="append", default=[], metavar="FIELD=VALUE", help="SEDCConfig field (JSON value)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--write", action="store_true", help="store the choices in sedc/data/paper_guidance.json")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    budget = {k: json.loads(v) for k, v in (b.split("=", 1) for b in args.budget)}
    table = json.loads(TABLE.read_text())
    for name in args.systems:
        out = choose(dynamics.make(name), args.train_size, args.seed, budget, args.pairs, args.tolerance)
        print(f"{name}: {out['pairs']} held-out training pairs, sedc-paper trained {out['train_seconds']:.0f} s without GSF")
        for lam, r in out["rows"].items():
            mark = " <- chosen" if lam == out["choice"] else ""
            print(f"  λ = {lam:g}: target loss {r['target_loss']:.3e}, energy {r['energy']:.4g}, plan {r['plan_seconds']:.1f} s{mark}")
        table[name] = out["choice"]
        sys.stdout.flush()
    if args.write:
        TABLE.write_text(json.dumps(table, indent=2, sort_keys=True) + "\n")
        print(f"wrote {TABLE}")


if __name__ == "__main__":
    main()
