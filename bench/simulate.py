"""Simulation throughput per system against a per-trajectory scipy ``solve_ivp`` loop.

Run by hand (not in CI):

    python bench/simulate.py                 # the issue's sizes
    python bench/simulate.py --quick         # small sizes, seconds
    python bench/simulate.py --threads 2     # two torch and BLAS threads (default one)

For each system it times ``system.simulate`` on a batch of the dataset's size (kuramoto
20 000, pendulum 90 000; 20 000 for the small cards), on burgers a reduced batch of 1 000 (its
dataset's size is 90 000), and a scipy loop
(``solve_ivp``, RK45, rtol 1e-6, one trajectory and one held interval at a time) on a few
trajectories, and prints both per-trajectory costs and their ratio, measured in this run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.integrate

import dynamics
from comparisons.executors import set_threads
from dynamics.ops import NumpyOps

SIZES = {"kuramoto": 20_000, "pendulum": 90_000, "burgers": 1_000, "swing39": 20_000}
TARGETS = {"kuramoto": 2.0, "pendulum": 20.0, "burgers": 30.0}


def scipy_loop(system: dynamics.ControlSystem, y0: np.ndarray, u: np.ndarray) -> float:
    """Seconds for a per-trajectory, per-interval solve_ivp loop over the batch."""
    start = time.perf_counter()
    for b in range(y0.shape[0]):
        y = y0[b]
        for t in range(u.shape[1]):
            ut = u[b, t][None]
            sol = scipy.integrate.solve_ivp(lambda _s, z: system.rhs(z[None], ut, NumpyOps)[0], (0, system.dt), y, rtol=1e-6, atol=1e-9)
            y = sol.y[:, -1]
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="1/20 of the sizes")
    parser.add_argument("--systems", default=",".join(dynamics.names()))
    parser.add_argument("--scipy-trajectories", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch and BLAS threads (comparisons.executors.set_threads; default 1)")
    args = parser.parse_args()
    set_threads(args.threads)
    print(f"{'system':22s} {'batch':>7s} {'seconds':>9s} {'traj/s':>10s} {'scipy s/traj':>13s} {'speed-up':>9s} {'target':>8s}")
    for name in args.systems.split(","):
        system = dynamics.make(name)
        n = SIZES.get(name, 20_000) // (20 if args.quick else 1)
        rng = np.random.default_rng(0)
        y0, u = system._sample_initial(rng, n), system._sample_controls(rng, n)
        start = time.perf_counter()
        system.simulate(y0, u)
        ours = time.perf_counter() - start
        k = min(args.scipy_trajectories, n)
        ref = scipy_loop(system, y0[:k], u[:k]) / k
        target = TARGETS.get(name)
        verdict = "" if target is None or args.quick else (f"<= {target:.0f}s " + ("ok" if ours <= target else "MISSED"))
        print(f"{name:22s} {n:7d} {ours:9.3f} {n / ours:10.0f} {ref:13.4f} {ref * n / ours:8.0f}x {verdict}")


if __name__ == "__main__":
    main()
