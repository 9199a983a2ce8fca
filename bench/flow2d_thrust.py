"""Grid study of the two-wing body's force (branch issue-21's first step towards the jellyfish).

A `dynamics.flow2d.TwoWingBody` (hinge at (0.5, 0.5) of a 2 × 1 periodic box, wing length
0.27, thickness 0.035) flaps with θ(t) = 0.65 + 0.45 sin(2πt) in fluid at rest (ν = 1e-3,
step h = 0.002, Brinkman η = 1e-3, a sponge of width 0.1 at the periodic seam), for
``--periods`` periods (default 4, at least 2); prints per resolution, coarsest first, the wall
seconds, the mean x-force of each period, the mean over all periods but the first, and the
relative L2 difference of the force history (after the first period) to the next finer
resolution given.

    python bench/flow2d_thrust.py 64 128 256
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from dynamics import flow2d  # noqa: E402


def run(n: int, periods: int = 2, nu: float = 1e-3, h: float = 0.002, eta: float = 1e-3) -> np.ndarray:
    """The x-force at every step of ``periods`` flapping periods on a (n, 2n) grid."""
    g = flow2d.PeriodicGrid(2 * n, n, lx=2.0, ly=1.0)
    body = flow2d.TwoWingBody(g, hinge=(0.5, 0.5), length=0.27, thickness=0.035)
    sp = flow2d.sponge(g, 0.1)[None]
    u = torch.zeros(1, n, 2 * n, dtype=torch.float64)
    v = torch.zeros_like(u)
    zero = torch.zeros_like(u)
    force = []
    for k in range(round(periods / h)):
        t = k * h
        th = torch.tensor([0.65 + 0.45 * math.sin(2 * math.pi * t)], dtype=torch.float64)
        thd = torch.tensor([0.45 * 2 * math.pi * math.cos(2 * math.pi * t)], dtype=torch.float64)
        chi, ub, vb = body.fields(th, thd)
        u, v = g.advect((u, v), u, v, h)
        u, v = g.diffuse(u, nu, h), g.diffuse(v, nu, h)
        fx, _ = flow2d.body_force(g, u, v, chi, ub, vb, h, eta)
        force.append(fx.item())
        u, v = flow2d.penalize(u, v, chi, ub, vb, h, eta)
        u, v = flow2d.penalize(u, v, sp, zero, zero, h, 0.05)
        u, v, _ = g.project(u, v, h)
    return np.array(force)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sizes", nargs="+", type=int, help="cells across the box's height (the width has twice as many)")
    p.add_argument("--periods", type=int, default=4)
    args = p.parse_args()
    if args.periods < 2:
        p.error(f"--periods must be at least 2 (the first period is left out of the means); got {args.periods}")
    if min(args.sizes) < 1:
        p.error(f"sizes must be positive; got {' '.join(map(str, args.sizes))}")
    torch.set_num_threads(1)
    forces = {}
    for n in sorted(set(args.sizes)):  # coarsest first: each resolution is compared with the next finer
        start = time.perf_counter()
        f = forces[n] = run(n, periods=args.periods)
        per = np.array_split(f, args.periods)
        print(f"{n:4d} × {2 * n}: {time.perf_counter() - start:6.1f} s  mean Fx per period "
              f"{', '.join(f'{x.mean():+.4f}' for x in per)}; periods 2-{args.periods}: {np.concatenate(per[1:]).mean():+.4f}", flush=True)
    sizes = list(forces)
    for a, b in zip(sizes, sizes[1:]):
        k = len(forces[a]) // args.periods
        fa, fb = forces[a][k:], forces[b][k:]
        print(f"{a} against {b}: relative L2 difference of Fx(t) after the first period {np.linalg.norm(fa - fb) / np.linalg.norm(fb):.2f}")


if __name__ == "__main__":
    main()
