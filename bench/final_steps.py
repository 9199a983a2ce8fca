"""The final guidance steps' forms on the same weights: the earlier guided FISTA form against
L-BFGS final steps after unguided denoising (preset cpu's) and after guided denoising, per system.

For each system named: one `sedc` model at preset cpu without GSF (so every form plans with the
same weights; ``--steps`` shortens the initial training and the inverse model's steps), then 50
tasks planned open and closed loop with ``guidance_final_method="fista",
guidance_final_only=False`` (the earlier form), with ``"lbfgs", True`` (preset cpu's) and with
``"lbfgs", False`` (L-BFGS after guided denoising: which of the two changes does what), and
with ``--lbfgs-steps 16,32`` preset cpu's form with the L-BFGS iterations capped there (in
place of ``guidance_final_steps``: a minimisation stopped earlier, a candidate for systems
where converging it costs target loss). The training data is drawn before the clock starts, so
the training seconds leave it out. Before each execution's timed plans, one untimed plan with
the earlier form takes the one-off costs of a first plan. Prints the planning seconds and the
mean target loss and energy (± standard error, re-simulated by `dynamics.evaluate`) of each
form, and the two-sided Wilcoxon signed-rank p of the per-task differences of each form against
the earlier one. On a system where final steps do not apply (`SEDC.final_guidance_steps` is
None: burgers) every form is the same planner.

    python bench/final_steps.py nonaffine_mimo swing39 rank_deficient --steps 1000
    python bench/final_steps.py swing39 --steps 1000 --lbfgs-steps 8,32,48,64,96
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

# This file sits beside a benchmark named like a package: drop its own folder from the import path.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np  # noqa: E402
import torch  # noqa: E402
from scipy.stats import wilcoxon  # noqa: E402

import dynamics  # noqa: E402
import sedc  # noqa: E402

FORMS = {
    "fista, guided": dict(guidance_final_method="fista", guidance_final_only=False),
    "lbfgs, final only": dict(guidance_final_method="lbfgs", guidance_final_only=True),
    "lbfgs, guided": dict(guidance_final_method="lbfgs", guidance_final_only=False),
}


def _mean_se(x: np.ndarray) -> str:
    return f"{x.mean():.3e} ± {x.std(ddof=1) / np.sqrt(len(x)):.1e}"


def forms(lbfgs_steps: list[int]) -> dict[str, dict[str, object]]:
    """`FORMS`, then preset cpu's form with each of ``lbfgs_steps`` L-BFGS iterations."""
    return {**FORMS, **{f"lbfgs, final only, {n} steps": dict(guidance_final_method="lbfgs", guidance_final_only=True,
                                                              guidance_final_steps=n) for n in lbfgs_steps}}


def run(name: str, args: argparse.Namespace) -> None:
    """Train one model on ``name`` and print every form's figures side by side."""
    system = dynamics.make(name)
    budget = {} if args.steps is None else dict(train_steps=args.steps, inverse_steps=args.steps)
    data = system.dataset(args.train_size, seed=args.seed)
    t0 = time.perf_counter()
    model = sedc.SEDC(system, preset="cpu", seed=args.seed, gsf_rounds=0, quiet=True, **budget)
    model.fit(data)
    print(f"{name}: trained in {time.perf_counter() - t0:.0f} s without GSF {budget or ''}; final steps "
          f"{model.final_guidance_steps}; {args.tasks} tasks", flush=True)
    y0, yf = system.tasks(args.tasks, seed=args.seed)
    base = model.config
    scores: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    table = forms(args.lbfgs_steps)
    first, *others = table
    for execution in ("open-loop", "closed-loop"):
        model.config = dataclasses.replace(base, **table[first])
        model.plan(y0, yf, execution=execution)  # untimed: one-off costs of a first plan fall on no form
        for form, fields in table.items():
            model.config = dataclasses.replace(base, **fields)
            t1 = time.perf_counter()
            plan = model.plan(y0, yf, execution=execution)
            seconds = time.perf_counter() - t1
            ev = dynamics.evaluate(system, y0, yf, plan.u)
            scores[execution, form] = {k: np.asarray(ev[k], dtype=float) for k in ("target_loss", "energy")}
            print(f"  {execution:11s} {form:29s} {seconds:6.1f} s  target loss {_mean_se(scores[execution, form]['target_loss'])}"
                  f"  energy {_mean_se(scores[execution, form]['energy'])}", flush=True)
        a = scores[execution, first]
        for form in others:
            b = scores[execution, form]
            ps = {k: (wilcoxon(a[k], b[k]).pvalue if np.any(a[k] != b[k]) else 1.0) for k in a}
            print(f"  {execution:11s} {form} against {first}, paired p: target loss {ps['target_loss']:.2g}, "
                  f"energy {ps['energy']:.2g}", flush=True)
    model.config = base


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("systems", nargs="+")
    p.add_argument("--steps", type=int, default=None, help="initial and inverse-model training steps (default: the preset's)")
    p.add_argument("--train-size", type=int, default=2000)
    p.add_argument("--tasks", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--lbfgs-steps", type=lambda t: [int(x) for x in t.split(",") if x], default=[],
                   help="comma-separated L-BFGS iteration caps to add as forms (e.g. 8,32)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    for name in args.systems:
        run(name, args)


if __name__ == "__main__":
    main()
