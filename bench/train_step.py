"""One SEDC training step on CPU: what the candidate speed-ups of the speed issue buy.

On one system's `sedc` model at preset cpu (its real parameters and real training losses), one
torch thread unless ``--threads``:

* Adam's three forms (per-tensor loop, the default on CPU; ``foreach``; ``fused``): ms per
  ``step()`` on fixed gradients, and the largest weight difference from the loop after the
  same steps;
* the gradient-norm clip, per-tensor against ``foreach``: ms per call;
* the denoiser's forward and backward pass with mkldnn convolutions on and off: ms, its
  floating-point operations (counted by `torch.utils.flop_counter.FlopCounterMode`) and the
  rate they run at, beside a 1024 × 1024 matrix product's rate in the same run (how close the
  pass is to what the core does at best);
* the same pass with the denoiser's weights and inputs in bfloat16 (fast on a CPU with AMX or
  AVX512-BF16 matrix units): ms and the output's relative difference from float32;
* a whole training step (`sedc.training.optimise`) per batch size: ms per step and per
  trajectory (after three warm-up steps, a call of ``1 + --repeat`` steps less a call of one,
  over ``--repeat``: each call builds a fresh Adam, whose state its first step creates);
* with ``--ops``: the pass's self time per operator family (convolutions, Mish, GroupNorm, copies,
  the rest), from `torch.profiler`, as shares of the pass;
* with ``--compile``: the denoiser under ``torch.compile`` (compile seconds, then ms per
  forward and backward pass against eager);
* with ``--mish``: the toolkit's Mish (`sedc.unet.mish`: closed form ``x · w / (w + 2)`` with
  ``w = eˣ (eˣ + 2)``, one exponential, the analytic derivative ``t + x σ(x) (1 − t²)``) against
  PyTorch's kernel (``torch.nn.functional.mish``) and the plain composition ``x · tanh(softplus(x))``
  (softplus with PyTorch's threshold 20; backward by autograd through the three kernels): the
  largest difference of each from a float64 reference; ms forward and forward + backward at the
  U-Net's activation size (batch × 16 channels × 16 steps) and at the burgers field inverse
  model's in planning (50 tasks × 10 transitions × 16 channels × 128 cells); that inverse model's
  pass (forward under ``no_grad``, forward + backward to its input, as guidance takes it), the
  denoiser's forward and backward pass and a whole training step with each, `sedc.unet.mish`
  (which every Mish of the toolkit's networks calls) replaced for the timing;
* with ``--fold``: the DMD denoiser's O2 as the toolkit computes it (folded through UNet2's last
  1 × 1 convolution, `sedc.denoiser.DMDDenoiser.modes`) against the earlier form that forms
  UNet2's ``D c²`` output channels and contracts them with ``y_c`` twice (`UnfoldedDMD`, the same
  function to float rounding): the largest output difference, ms per forward and backward pass
  and per training step.

    python bench/train_step.py kuramoto
    python bench/train_step.py burgers --batches 64,256 --compile
    python bench/train_step.py kuramoto --batches 64 --mish
    python bench/train_step.py swing39 --batches 64 --fold
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

ROOT = Path(__file__).resolve().parents[1]
# This file sits beside a benchmark named like a package: import the project from its root.
sys.path[:] = [str(ROOT)] + [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import torch  # noqa: E402

import dynamics  # noqa: E402
import sedc  # noqa: E402
from sedc.training import optimise  # noqa: E402


def composed_mish(x: torch.Tensor, inplace: bool = False) -> torch.Tensor:
    """``mish(x) = x · tanh(softplus(x))`` as three library kernels (softplus with its default
    threshold 20, past which it returns x, as `torch.nn.functional.mish` does); autograd
    differentiates it. ``inplace`` (in torch's signature) is ignored: a new tensor."""
    import torch.nn.functional as F

    return x * torch.tanh(F.softplus(x))


@contextlib.contextmanager
def _mish_replaced(fn: Callable[[torch.Tensor], torch.Tensor]) -> Iterator[None]:
    """`sedc.unet.mish` (which the U-Net's blocks and every `sedc.unet.Mish` module call) is
    ``fn`` inside the block."""
    import sedc.unet as unet

    kept = unet.mish
    unet.mish = fn  # type: ignore[assignment]
    try:
        yield
    finally:
        unet.mish = kept


class UnfoldedDMD(torch.nn.Module):
    """A `sedc.denoiser.DMDDenoiser` (with O2) computed as its module docstring writes it: UNet2's
    full output ``C2 (B, L, D c²)``, then ``O2 = y_cᵀ · reshape(C2)[b, t, d] · y_c``, where the
    toolkit folds O2 through UNet2's last 1 × 1 convolution and never forms the ``D c²``
    channels. It shares the given denoiser's weights."""

    def __init__(self, dmd: torch.nn.Module) -> None:
        super().__init__()
        self.dmd = dmd

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``x̂0`` as `DMDDenoiser.forward`: ``(B, L, D), (B,), (B, 2N) -> (B, L, D)``."""
        dmd = self.dmd
        y = dmd.f_c(cond)
        B, L, D = x.shape
        C1 = dmd.unet1(x, k)
        O1 = torch.einsum("bldc,bc->bld", C1.reshape(B, L, D, dmd.c), y)
        C2 = dmd.unet2(torch.cat([x, C1], dim=-1), k).reshape(B, L, D, dmd.c, dmd.c)
        return O1 + torch.einsum("bi,bldij,bj->bld", y, C2, y)


def fold_report(model: Any, denoiser_pass: Callable[[torch.nn.Module], Callable[[], None]], training_step: Callable[[], float],
                x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor, repeat: int) -> None:
    """The ``--fold`` lines (see the module docstring)."""
    dmd = model.denoiser
    if getattr(dmd, "unet2", None) is None:
        print("  --fold: this denoiser has no O2 (no DMD, or linear_only)")
        return
    unfolded = UnfoldedDMD(dmd)
    with torch.no_grad():
        ref = unfolded(x, k, cond)
        diff = float((dmd(x, k, cond) - ref).abs().max())
    before, fold = _ms(denoiser_pass(unfolded), repeat), _ms(denoiser_pass(dmd), repeat)
    step_fold = training_step()
    model.denoiser = unfolded
    try:
        step_before = training_step()
    finally:
        model.denoiser = dmd
    print(f"  O2 folded through UNet2's last 1x1 convolution: largest difference {diff:.1e} (output up to "
          f"{float(ref.abs().max()):.1f}); forward + backward {before:.1f} / {fold:.1f} ms ({before / fold:.2f}x), "
          f"training step {step_before:.1f} / {step_fold:.1f} ms ({step_before / step_fold:.2f}x) (unfolded / the toolkit's folded form)")


def mish_report(repeat: int, denoiser_pass: Callable[[], None], training_step: Callable[[], float]) -> None:
    """The ``--mish`` lines (see the module docstring); ``denoiser_pass`` runs the denoiser's
    forward and backward pass, ``training_step`` times a whole training step (ms)."""
    import torch.nn.functional as F

    from sedc.inverse import FieldInverseDynamics
    from sedc.unet import mish

    forms = {"torch's kernel": F.mish, "closed form": mish, "composition": composed_mish}
    x = torch.linspace(-60, 60, 200_001, dtype=torch.float64)
    ref = x * torch.tanh(F.softplus(x))
    errs = ", ".join(f"{name} {float((fn(x.float()).double() - ref).abs().max()):.1e}" for name, fn in forms.items())
    print(f"  Mish: largest difference from float64 on [-60, 60]: {errs}")
    names = " / ".join(forms)

    def line(label: str, times: list[float], unit: str = "ms") -> str:
        ratios = " / ".join(f"{times[0] / t:.2f}x" for t in times[1:])
        return f"{label} {' / '.join(f'{t:.3g}' for t in times)} {unit} ({ratios} against torch's kernel)"

    for label, shape in (("U-Net activation", (64, 16, 16)), ("field inverse model activation", (500, 16, 128))):
        a = torch.randn(*shape)
        ag = a.clone().requires_grad_(True)
        g = torch.randn(*shape)
        fwd = [_ms(lambda fn=fn: fn(a), repeat) for fn in forms.values()]
        both = [_ms(lambda fn=fn: torch.autograd.grad(fn(ag), ag, g), repeat) for fn in forms.values()]
        print(f"    {label} {tuple(shape)} ({names}): {line('forward', fwd)}, {line('forward + backward', both)}")
    net = FieldInverseDynamics(16)
    feats = torch.randn(50, 10, 3, 128)
    fg = feats.clone().requires_grad_(True)
    fwd, both, passes, steps = [], [], [], []
    for fn in forms.values():
        with _mish_replaced(fn):
            with torch.no_grad():
                fwd.append(_ms(lambda: net(feats), max(repeat // 2, 2)))
            both.append(_ms(lambda: torch.autograd.grad(net(fg).square().sum(), fg), max(repeat // 2, 2)))
            passes.append(_ms(denoiser_pass, repeat))
            steps.append(training_step())
    print(f"    field inverse model (width 16), 500 transitions ({names}): {line('forward', fwd)}, "
          f"{line('forward + backward', both)}")
    print(f"    denoiser ({names}): {line('forward + backward', passes)}, {line('training step', steps)}")


def _ms(fn: Callable[[], object], repeat: int, warm: int = 3) -> float:
    for _ in range(warm):
        fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat * 1e3


#: Operator families of `op_shares`: a family takes every profiled aten operator whose name
#: holds one of its words (forward and backward alike).
FAMILIES = {"convolution": ("convolution",), "Mish": ("mish",), "GroupNorm": ("group_norm",), "copies": ("copy_",)}


def op_shares(fn: Callable[[], object], repeat: int) -> dict[str, float]:
    """Self CPU time of ``fn`` per operator family (`FAMILIES`, then "the rest") over
    ``repeat`` calls, as fractions of the total, from `torch.profiler`."""
    from torch.profiler import profile

    for _ in range(3):
        fn()
    with profile() as prof:
        for _ in range(repeat):
            fn()
    times = {name: 0.0 for name in (*FAMILIES, "the rest")}
    for ev in prof.key_averages():
        family = next((f for f, words in FAMILIES.items() if any(w in ev.key for w in words)), "the rest")
        times[family] += ev.self_cpu_time_total
    total = sum(times.values())
    return {name: t / total for name, t in times.items()}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("system", nargs="?", default="kuramoto")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeat", type=int, default=20, help="timed repetitions of each measurement (default 20)")
    p.add_argument("--batches", default="32,64,128,256,512", help="batch sizes of the whole-step timing")
    p.add_argument("--compile", action="store_true", help="also time torch.compile (minutes of compilation)")
    p.add_argument("--ops", action="store_true", help="also profile the pass by operator family")
    p.add_argument("--mish", action="store_true", help="also time Mish in closed form against torch's kernel")
    p.add_argument("--fold", action="store_true", help="also time the DMD denoiser's folded O2 against the unfolded form")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    system = dynamics.make(args.system)
    model = sedc.from_name("sedc", system, preset="cpu", seed=0, quiet=True)
    data = system.dataset(2000, seed=0)
    train, _ = model._split(data)
    model._fit_stats(train)
    params = model.parameters()
    print(f"{args.system}: sedc at preset cpu, {model.num_parameters()['total']:,} parameters in {len(params)} tensors, "
          f"{args.threads} thread(s)")

    grads = [torch.randn_like(q) for q in params]
    weights = {}
    for form, kw in (("per-tensor loop", {"foreach": False}), ("foreach", {"foreach": True}), ("fused", {"fused": True})):
        ws = [q.detach().clone().requires_grad_(True) for q in params]
        for w, g in zip(ws, grads):
            w.grad = g.clone()
        opt = torch.optim.Adam(ws, lr=1e-3, **kw)
        ms = _ms(opt.step, args.repeat)
        weights[form] = [w.detach() for w in ws]
        diff = max(float((a - b).abs().max()) for a, b in zip(weights["per-tensor loop"], weights[form]))
        print(f"  Adam {form:16s} {ms:7.2f} ms per step; largest weight difference from the loop {diff:.1e}")
    for q, g in zip(params, grads):
        q.grad = g.clone()
    for foreach in (False, True):
        ms = _ms(lambda: torch.nn.utils.clip_grad_norm_(params, 1.0, foreach=foreach), args.repeat)
        print(f"  gradient clip, foreach={foreach!s:5s} {ms:7.2f} ms per call")

    B = model.config.batch_size
    x = torch.randn(B, model.T + 1, model.channels)
    k = torch.randint(0, model.schedule.K, (B,))
    cond = torch.randn(B, 2 * model.N)

    def pass_of(net: Callable[..., torch.Tensor]) -> Callable[[], None]:
        return lambda: net(x, k, cond).square().mean().backward()

    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        pass_of(model.denoiser)()
    flops = counter.get_total_flops()
    a = torch.randn(1024, 1024)
    peak = 2 * 1024 ** 3 / _ms(lambda: a @ a, args.repeat) * 1e-6
    for flag in (True, False):
        torch.backends.mkldnn.enabled = flag
        ms = _ms(pass_of(model.denoiser), args.repeat)
        print(f"  denoiser forward + backward, batch {B}, mkldnn {'on ' if flag else 'off'}: {ms:7.1f} ms, "
              f"{flops / 1e9:.2f} GFLOP at {flops / ms * 1e-6:.0f} GFLOP/s (a 1024² matrix product: {peak:.0f} GFLOP/s)")
    torch.backends.mkldnn.enabled = True
    half = copy.deepcopy(model.denoiser).to(torch.bfloat16)
    xh, ch = x.to(torch.bfloat16), cond.to(torch.bfloat16)
    ms = _ms(lambda: half(xh, k, ch).float().square().mean().backward(), args.repeat)
    with torch.no_grad():
        full = model.denoiser(x, k, cond)
        rel = float((half(xh, k, ch).float() - full).norm() / full.norm())
    print(f"  denoiser forward + backward in bfloat16: {ms:7.1f} ms; output's relative difference from float32 {rel:.1e}")

    if args.ops:
        shares = op_shares(pass_of(model.denoiser), args.repeat)
        print("  the pass's self time by operator (torch.profiler): "
              + ", ".join(f"{name} {share:.0%}" for name, share in shares.items()))

    gen = torch.Generator().manual_seed(0)

    def step_ms(b: int) -> float:
        """ms per training step (`sedc.training.optimise`) at batch ``b``, after three warm-up steps:
        a call of ``1 + repeat`` steps less a call of one step, over ``repeat``, so what every call
        pays once (a fresh Adam, its state at the first step, the schedule) is left out."""
        def pick(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
            return model.batch(train, torch.randint(0, len(train), (b,), generator=g).numpy())

        def call_seconds(steps: int) -> float:
            t0 = time.perf_counter()
            optimise(model, pick, steps, 1e-3, gen, "timed")
            return time.perf_counter() - t0

        optimise(model, pick, 3, 1e-3, gen, "warm-up")
        one = call_seconds(1)
        return (call_seconds(1 + args.repeat) - one) / args.repeat * 1e3

    for b in (int(v) for v in args.batches.split(",") if v):
        ms = step_ms(b)
        print(f"  training step, batch {b:4d}: {ms:7.1f} ms ({ms / b:.2f} ms per trajectory)")

    if args.mish:
        mish_report(args.repeat, pass_of(model.denoiser), lambda: step_ms(B))
    if args.fold:
        fold_report(model, pass_of, lambda: step_ms(B), x, k, cond, args.repeat)

    if args.compile:
        eager = _ms(pass_of(model.denoiser), args.repeat)
        t0 = time.perf_counter()
        compiled = torch.compile(model.denoiser, dynamic=False)
        pass_of(compiled)()
        seconds = time.perf_counter() - t0
        ms = _ms(pass_of(compiled), args.repeat)
        print(f"  torch.compile: {seconds:.0f} s to compile; {ms:.1f} ms against eager {eager:.1f} ms "
              f"({eager / ms:.2f}x)")


if __name__ == "__main__":
    main()
