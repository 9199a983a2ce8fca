"""Dead units of `sedc`'s inverse network, and the cost of its activation.

For each seed, fits `sedc` on kuramoto (or ``--system``) as `python -m comparisons compare`
does, at the report units' budget without GSF (train_steps=1000, inverse_steps=1200), and
prints after the joint training, with ``--activation relu`` only, the share of each trunk
layer's units active (output > 0) on some training transition (a ReLU unit active on none is
dead: zero output and zero gradient on all of them; a SiLU unit passes a gradient at negative
inputs too, so with ``silu`` the share is not printed), then the held-out MSE (standardized
controls) of the network and of its linear part alone before and after the inverse model's own
steps. ``--time`` instead times one forward and backward pass of the network (batch 2048, one
thread) with ReLU and with SiLU, side by side.

    python bench/inverse_units.py --seeds 1,2 --activation relu
    python bench/inverse_units.py --time
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# this folder holds a bench/sedc.py: keep it from shadowing the package
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import torch  # noqa: E402

import dynamics  # noqa: E402
import sedc  # noqa: E402
from comparisons import experiments  # noqa: E402
from sedc import methods, model as sedc_model, training  # noqa: E402


def trace(system_name: str, seed: int, activation: str) -> None:
    system = dynamics.make(system_name)
    data = system.dataset(experiments.default_train_size(system, "cpu"), seed=seed)
    budget = dict(train_steps=1000, inverse_steps=1200, gsf_rounds=0, quiet=True, inverse_activation=activation)
    m = methods.from_name("sedc", system, "cpu", seed=seed, budget=budget)
    _, val = m._split(data)
    original = sedc_model.train_inverse

    def traced(model: sedc.SEDC, train: dynamics.Trajectories, gen: torch.Generator) -> float:
        feats, _ = training.transitions(model, train)
        vf, vu = training.transitions(model, val)
        inv = model.inverse
        if activation != "relu":  # no SiLU unit is dead: it passes a gradient at negative inputs too
            print(f"{system_name} seed {seed} {activation}: units active per trunk layer not counted (ReLU only)",
                  flush=True)
        else:
            with torch.no_grad():
                h = feats
                for i, mod in enumerate(inv.trunk):
                    h = mod(h)
                    if not isinstance(mod, torch.nn.Linear):
                        print(f"{system_name} seed {seed} {activation}: trunk layer {i // 2 + 1}: units active "
                              f"(output > 0) on some training transition {(h > 0).any(0).float().mean().item():.1%}",
                              flush=True)

        def report(step: int) -> None:
            with torch.no_grad():
                net = ((inv(vf) - vu) ** 2).mean().item()
                lin = ((inv.linear(vf) - vu) ** 2).mean().item()
            print(f"  inverse step {step}: held-out MSE {net:.3g} (linear part alone {lin:.3g})", flush=True)

        report(0)
        seconds = original(model, train, gen)
        report(model.config.inverse_steps)
        return seconds

    sedc_model.train_inverse = traced
    try:
        m.fit(data)
    finally:
        sedc_model.train_inverse = original


def timing() -> None:
    torch.set_num_threads(1)
    f, u = torch.randn(2048, 152), torch.randn(2048, 8)
    best: dict[str, float] = {}
    for activation in ("relu", "silu", "relu", "silu"):
        torch.manual_seed(0)
        inv = sedc.InverseDynamics(152, 8, 256, 3, activation=activation)
        with torch.no_grad():
            inv.head.weight.normal_()
        for _ in range(5):
            ((inv.teacher_forced(f, u) - u) ** 2).mean().backward()
        t = time.perf_counter()
        for _ in range(50):
            ((inv.teacher_forced(f, u) - u) ** 2).mean().backward()
        best[activation] = min(best.get(activation, 1e9), (time.perf_counter() - t) / 50 * 1e3)
    print(f"forward+backward, batch 2048, 152 features: relu {best['relu']:.2f} ms, silu {best['silu']:.2f} ms "
          f"(silu / relu {best['silu'] / best['relu']:.2f})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="kuramoto")
    p.add_argument("--seeds", default="1,2")
    p.add_argument("--activation", choices=("relu", "silu"), default="relu")
    p.add_argument("--time", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.time:
        timing()
        return
    for s in args.seeds.split(","):
        trace(args.system, int(s), args.activation)


if __name__ == "__main__":
    main()
