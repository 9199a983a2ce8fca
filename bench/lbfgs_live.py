"""L-BFGS final steps that drop their stopped samples from the batch, against the toolkit's
`sedc.guidance.LimitedMemoryBFGS`, on the same weights and tasks (a candidate, not in the
toolkit).

The toolkit's form evaluates J on every sample of the batch at every iteration until all have
stopped (a stopped sample keeps its iterate). `LiveRowsBFGS` below runs the same iteration on
the samples still iterating only: once a sample stops, its iterate is written out and its rows
leave every tensor (iterate, gradient, memory), so later evaluations of J, and of the network
inside it, cost less. ``condition`` is bound to the whole batch (each sample's start and
target), so it still sees every row, the stopped ones at their final iterates. Per sample the
arithmetic is the same; only the batch J is evaluated on shrinks.

For each system named: the model saved in ``--load FOLDER/<system>`` (by `bench/sedc.py`'s
``--save``) plans the 50 tasks of `bench/sedc.py` open and closed loop, once untimed with the
toolkit's form (so one-off costs of a first plan, such as the model's constraints cache, fall on
neither form), then with each form in turn (``--repeat`` times, the fastest kept), and prints
the planning seconds and their ratio, the rows J was evaluated on, the largest difference
between the two forms' controls, and the mean target loss and energy of each (re-simulated by
`dynamics.evaluate`), with the number of tasks on which they are equal. On a system where final
steps do not apply (burgers) the two forms are the same planner.

    python bench/sedc.py pendulum kuramoto --threads 1 --set train_steps=200 --set inverse_steps=200 --set gsf_rounds=0 --save runs/small
    python bench/lbfgs_live.py pendulum kuramoto --load runs/small
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Callable

# This file sits beside a benchmark named like a package: drop its own folder from the import path.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np  # noqa: E402
import torch  # noqa: E402

import sedc  # noqa: E402
import sedc.diffusion  # noqa: E402
from dynamics.metrics import evaluate  # noqa: E402
from sedc.guidance import ARMIJO, LBFGS_HISTORY, MAX_HALVINGS, ROUNDING, LimitedMemoryBFGS, _dot, value_and_grad  # noqa: E402


class LiveRowsBFGS(LimitedMemoryBFGS):
    """`sedc.guidance.LimitedMemoryBFGS` on the samples still iterating only.

    The same two-loop direction, Armijo backtracking and stopping rule per sample (see the
    parent); a sample that stops (its iteration lowered J by at most `ROUNDING` units of J's
    rounding, or its line search failed) is written to the output and its rows dropped from the
    iterate ``x (B', L, D)``, J, the gradient, the first-step scale and every stored pair, so the
    next iteration evaluates J on ``B' − 1`` rows. ``condition`` sees the whole batch
    ``(B, L, D)``: the live rows are put back in their places, the others at their final
    iterates."""

    def minimize(self, x0_hat: torch.Tensor, steps: int) -> torch.Tensor:
        """``steps`` L-BFGS iterations from ``condition(x0_hat) (B, L, D)``; returns the last iterate."""
        cost, condition = self.cost, self.condition
        x = condition(x0_hat.detach())
        out = x.clone()  # each sample's last iterate, written as it stops
        B = x.shape[0]
        live = torch.arange(B, device=x.device)  # the samples still iterating: the tensors below hold their rows only
        shape = (-1, *[1] * (x.dim() - 1))
        origin = condition(torch.zeros_like(x))

        def clean(v: torch.Tensor) -> torch.Tensor:
            if live.numel() == B:
                return condition(v)
            full = out.clone()
            full[live] = v
            return condition(full)[live]

        P = lambda v: clean(v) - origin[live]  # noqa: E731  the set's directions
        f, g = value_and_grad(cost, x)
        g = P(g)
        gamma = torch.clamp(1.0 / g.abs().flatten(1).sum(1).clamp(min=1e-30), max=self.scale)
        memory: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        with torch.no_grad():
            for _ in range(steps):
                if live.numel() == 0:
                    break
                q, alphas = g.clone(), []
                for s, y, rho in reversed(memory):
                    a = rho * _dot(s, q)
                    alphas.append(a)
                    q = q - a.view(shape) * y
                r = gamma.view(shape) * q
                for (s, y, rho), a in zip(memory, reversed(alphas)):
                    r = r + (a - rho * _dot(y, r)).view(shape) * s
                d = -P(r)
                slope = _dot(g, d)
                uphill = ~(slope < 0)
                d = torch.where(uphill.view(shape), -gamma.view(shape) * g, d)
                slope = torch.where(uphill, _dot(g, d), slope)
                t = torch.ones_like(f)
                trial = clean(x + d)
                f_t, g_t = value_and_grad(cost, trial)
                worse = ~(f_t <= f + ARMIJO * t * slope)
                halved = torch.zeros_like(worse)
                for _ in range(MAX_HALVINGS):
                    if not worse.any():
                        break
                    t = torch.where(worse, t / 2, t)
                    halved |= worse
                    rows = worse.nonzero().squeeze(1)
                    trial = torch.where(worse.view(shape), clean(x + t.view(shape) * d), trial)
                    f_t[rows] = cost(trial[rows])
                    worse[rows] = ~(f_t[rows] <= f[rows] + ARMIJO * t[rows] * slope[rows])
                redo = (halved & ~worse).nonzero().squeeze(1)
                if redo.numel():
                    g_t[redo] = value_and_grad(cost, trial[redo])[1]
                x_new = torch.where(worse.view(shape), x, trial)
                f_new = torch.where(worse, f, f_t)
                stop = f - f_new <= ROUNDING * torch.finfo(f.dtype).eps * f.abs()
                g_new = torch.where(worse.view(shape), g, P(g_t))
                s, y = x_new - x, g_new - g
                sy = _dot(s, y)
                valid = sy > 1e-10 * torch.sqrt(_dot(s, s) * _dot(y, y))
                rho = torch.where(valid, 1.0 / torch.where(valid, sy, torch.ones_like(sy)), torch.zeros_like(sy))
                zero = ~valid.view(shape)
                memory.append((s.masked_fill(zero, 0.0), y.masked_fill(zero, 0.0), rho))
                if len(memory) > LBFGS_HISTORY:
                    memory.pop(0)
                gamma = torch.where(valid, sy / _dot(y, y).clamp(min=1e-30), gamma)
                x, f, g = x_new, f_new, g_new
                if stop.any():
                    out[live[stop]] = x[stop]
                    keep = ~stop
                    live, x, f, g, gamma = live[keep], x[keep], f[keep], g[keep], gamma[keep]
                    memory = [(s[keep], y[keep], rho[keep]) for s, y, rho in memory]
        out[live] = x
        return out


def counted(form: type[LimitedMemoryBFGS], rows: list[int]) -> type[LimitedMemoryBFGS]:
    """``form`` with its cost wrapped to append the rows of every evaluation of J to ``rows``."""

    class Counted(form):  # type: ignore[misc, valid-type]
        def __init__(self, cost: Callable[[torch.Tensor], torch.Tensor], scale: float,
                     condition: Callable[[torch.Tensor], torch.Tensor]) -> None:
            def counting(x: torch.Tensor) -> torch.Tensor:
                rows.append(x.shape[0])
                return cost(x)

            super().__init__(counting, scale, condition)

    return Counted


def compare(name: str, args: argparse.Namespace) -> None:
    """Plan the tasks with both forms on ``name``'s saved model and print them side by side."""
    model = sedc.SEDC.load(os.path.join(args.load, name))
    model.config = dataclasses.replace(model.config, quiet=True)
    y0, yf = model.system.tasks(args.tasks, seed=args.seed)
    threads = "one thread" if args.threads == 1 else f"{args.threads} threads"
    print(f"{name}: {args.tasks} tasks, final steps {model.final_guidance_steps}, {threads}, fastest of {args.repeat}")
    for execution in ("open-loop", "closed-loop"):
        model.plan(y0, yf, execution=execution)  # untimed: one-off costs of the first plan fall on neither form
        results = {}
        for label, form in (("toolkit", LimitedMemoryBFGS), ("live rows", LiveRowsBFGS)):
            best, rows = float("inf"), []
            for _ in range(args.repeat):
                rows.clear()
                sedc.diffusion.LimitedMemoryBFGS = counted(form, rows)
                try:
                    t0 = time.perf_counter()
                    plan = model.plan(y0, yf, execution=execution)
                    best = min(best, time.perf_counter() - t0)
                finally:
                    sedc.diffusion.LimitedMemoryBFGS = LimitedMemoryBFGS
            results[label] = (best, sum(rows), np.asarray(plan.u), evaluate(model.system, y0, yf, plan.u))
        (t_a, r_a, u_a, e_a), (t_b, r_b, u_b, e_b) = results["toolkit"], results["live rows"]
        same = int(np.sum((e_a["target_loss"] == e_b["target_loss"]) & (e_a["energy"] == e_b["energy"])))
        print(f"  {execution}: planning {t_b:.1f} s against {t_a:.1f} s ({t_a / t_b:.2f}x); J evaluated on "
              f"{r_b} rows against {r_a}; largest |du| {np.abs(u_b - u_a).max():.1e}; equal target loss and energy "
              f"on {same} of {len(y0)} tasks")
        for label, (_, _, _, e) in results.items():
            print(f"    {label:9s}  target loss {e['target_loss'].mean():.3e}, energy {e['energy'].mean():.4e}")


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("systems", nargs="+", help="systems whose models lie in --load FOLDER/<system>")
    p.add_argument("--load", required=True, help="folder of bench/sedc.py --save")
    p.add_argument("--tasks", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="seed of the tasks (bench/sedc.py's --seed)")
    p.add_argument("--repeat", type=int, default=1, help="plans per form and execution; the fastest is kept")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.tasks < 1 or args.repeat < 1 or args.threads < 1:
        raise SystemExit("--tasks, --repeat and --threads must be positive integers")
    torch.set_num_threads(args.threads)
    for name in args.systems:
        compare(name, args)


if __name__ == "__main__":
    main()
