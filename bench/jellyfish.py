"""The jellyfish card's solver: step time, observation scales, grid convergence, data time.

Parts (each with its flag; default ``--timing --grid``), one torch thread:

* ``--timing``: seconds per control interval (``substeps`` solver steps) at batch 1, 4 and 16
  on the grid of ``--n`` (the card's, 128, by default), float64, without and with autograd (the
  gradient reference's case);
* ``--scales K``: the 99.9th percentiles of |pooled u, v| and |pooled p| over K data
  trajectories at unit scales (what `dynamics.jellyfish.SCALES` holds, rounded);
* ``--grid``: one fixed flapping curve (θ = 0.65 + 0.35 sin(2π t), from rest, warm-up and T
  intervals) at each of ``--sizes`` cells per side (default 64, 128, 256): the mean thrust
  (`Jellyfish.thrust`) over the recorded intervals, its relative L2 difference per interval to
  the finest grid, and the observation's relative L2 difference to the finest grid's at the end;
* ``--sampling``: seconds per guided diffusion step per plan of ``sedc`` at preset cpu (60 plans,
  4 diffusion steps, weights after 2 training steps on 200 cached data trajectories: the
  sampler's cost, not its accuracy);
* ``--training``: seconds per training step of each diffusion method at preset cpu (the fit with
  12 steps less the fit with 2, over 10; 200 cached data trajectories, no GSF, one
  inverse-model step) and its trainable parameters: what sizes the report's jellyfish unit;
* ``--dataset N``: the wall time of ``dataset(N)`` in `default_workers` processes (no cache;
  with ``--cache`` it is written, for later runs).

    python bench/jellyfish.py --timing --grid
    python bench/jellyfish.py --scales 64
    python bench/jellyfish.py --dataset 2000
    python bench/jellyfish.py --sampling
    python bench/jellyfish.py --training
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [str(ROOT)] + [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np  # noqa: E402
import torch  # noqa: E402

import dynamics  # noqa: E402
from dynamics.jellyfish import default_workers  # noqa: E402


def timing(n: int) -> None:
    s = dynamics.make("jellyfish", n=n)
    for B in (1, 4, 16):
        theta, rates = s.curves(list(range(B)))
        y = torch.as_tensor(s.rest(theta[:, 0]))
        u = torch.as_tensor(rates[:, :3])
        s.simulate_observed(y, u[:, :1])  # warm-up
        t0 = time.perf_counter()
        with torch.no_grad():
            s.simulate_observed(y, u)
        plain = (time.perf_counter() - t0) / 3
        ug = u.clone().requires_grad_(True)
        t0 = time.perf_counter()
        s.simulate_observed(y, ug)[:, -1].square().sum().backward()
        grad = (time.perf_counter() - t0) / 3
        print(f"n = {n}, batch {B:2d}: {plain:.3f} s per control interval ({plain / B:.3f} s per trajectory); "
              f"with the backward pass {grad:.3f} s", flush=True)


def scales(k: int, n: int) -> None:
    s = dynamics.make("jellyfish", n=n)
    t0 = time.perf_counter()
    _, obs, _ = s.simulate_curves(*s.curves(list(range(10_000, 10_000 + k))))
    c = s.OBSERVED**2
    q = [float(np.quantile(np.abs(obs[..., i * c:(i + 1) * c]), 0.999)) for i in range(3)]
    print(f"{k} trajectories at n = {n} ({time.perf_counter() - t0:.0f} s): 99.9th percentile of |u| {q[0]:.3f}, "
          f"|v| {q[1]:.3f}, |p| {q[2]:.3f}")


def grid(sizes: list[int]) -> None:
    runs = {}
    for n in sizes:
        s = dynamics.make("jellyfish", n=n)
        t = np.arange(s.warmup + s.horizon + 1) * s.dt
        theta = (0.65 + 0.35 * np.sin(2 * math.pi * t))[None]
        rates = (np.diff(theta, axis=1) / s.dt)[..., None]
        t0 = time.perf_counter()
        full = s.rest(theta[:, 0])
        y = s.simulate(full, rates[:, : s.warmup])[:, -1]
        thrust = s.thrust(y, rates[:, s.warmup:])[0]
        obs = s.simulate_observed(y, rates[:, s.warmup:])[0, -1]
        runs[n] = (thrust, obs)
        print(f"n = {n:3d}: {time.perf_counter() - t0:6.1f} s; mean thrust over the T intervals {thrust.mean():+.5f}",
              flush=True)
    fine = max(sizes)
    for n in sizes:
        if n == fine:
            continue
        th, ob = runs[n]
        print(f"n = {n:3d} against {fine}: thrust per interval differs by {np.linalg.norm(th - runs[fine][0]) / np.linalg.norm(runs[fine][0]):.2e} "
              f"(relative L2), the final observation by {np.linalg.norm(ob - runs[fine][1]) / np.linalg.norm(runs[fine][1]):.2e}")


def sampling(n: int) -> None:
    import sedc

    s = dynamics.make("jellyfish", n=n)
    data = s.dataset(200)
    model = sedc.from_name("sedc", s, preset="cpu", seed=0, quiet=True, train_steps=2, inverse_steps=2, gsf_rounds=0,
                           diffusion_steps=4).fit(data)
    y0, yT = (np.asarray(data.y[:60, i], dtype=np.float64) for i in (0, -1))
    t0 = time.perf_counter()
    model.generate_controls(y0, yT, 1.0, seed=1, batch=60)
    wall = time.perf_counter() - t0
    print(f"sedc guided sampling at n = {n}: {wall:.1f} s for 4 steps of 60 plans ({wall / 240 * 1e3:.0f} ms per plan and step)")


TRAINING_METHODS = ("sedc", "sedc-paper", "decision-diffuser", "decision-diffuser-toolkit", "adaptdiffuser",
                    "adaptdiffuser-toolkit", "diffphycon", "diffphycon-toolkit")


def training(n: int, methods: list[str]) -> None:
    import sedc

    s = dynamics.make("jellyfish", n=n)
    data = s.dataset(200)
    for name in methods:
        seconds = []
        for steps in (2, 12):
            t0 = time.perf_counter()
            model = sedc.from_name(name, s, preset="cpu", seed=0, quiet=True,
                                   budget={"train_steps": steps, "inverse_steps": 1, "gsf_rounds": 0}).fit(data)
            seconds.append(time.perf_counter() - t0)
        params = model.num_parameters()["total"]
        print(f"{name:26s} {(seconds[1] - seconds[0]) / 10:6.2f} s per training step, {params / 1e6:7.2f} M trainable parameters",
              flush=True)


def dataset(count: int, n: int, cache: bool) -> None:
    s = dynamics.make("jellyfish", n=n)
    if cache:  # time the making, not a read of an earlier run's cache
        folder = dynamics.cache_dir() / s.cache_key("data", count, 0).replace(".npz", "")
        if (folder / "u.npy").exists():
            raise SystemExit(f"{folder} exists already: remove it to time dataset({count}) with --cache")
    t0 = time.perf_counter()
    data = s.dataset(count, cache=cache)
    wall = time.perf_counter() - t0
    finite = bool(np.isfinite(data.y).all() and np.isfinite(data.x0).all())
    print(f"dataset({count}) at n = {n}: {wall:.0f} s in {default_workers()} processes; all fields finite: {finite}; "
          f"observations {data.y.shape} {data.y.dtype}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timing", action="store_true")
    p.add_argument("--scales", type=int, default=0, metavar="K")
    p.add_argument("--grid", action="store_true")
    p.add_argument("--sizes", default="64,128,256", help="grids of --grid (default 64,128,256)")
    p.add_argument("--sampling", action="store_true")
    p.add_argument("--training", action="store_true")
    p.add_argument("--methods", default=",".join(TRAINING_METHODS), help="methods of --training")
    p.add_argument("--dataset", type=int, default=0, metavar="N")
    p.add_argument("--cache", action="store_true", help="--dataset writes the cache (seed 0), for later runs to read")
    p.add_argument("--n", type=int, default=128, help="grid of --timing, --scales, --sampling, --training and --dataset (default 128)")
    args = p.parse_args()
    torch.set_num_threads(1)
    if not (args.timing or args.scales or args.grid or args.dataset or args.sampling or args.training):
        args.timing = args.grid = True
    if args.timing:
        timing(args.n)
    if args.scales:
        scales(args.scales, args.n)
    if args.grid:
        grid([int(v) for v in args.sizes.split(",")])
    if args.sampling:
        sampling(args.n)
    if args.training:
        training(args.n, [m.strip() for m in args.methods.split(",") if m.strip()])
    if args.dataset:
        dataset(args.dataset, args.n, args.cache)


if __name__ == "__main__":
    main()
