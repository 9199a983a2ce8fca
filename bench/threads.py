"""Torch threads per process: the command line's default against fixed counts, idle and loaded.

For each system, one short SEDC training and planning run through the command line (the
issue's probe: ``compare --methods sedc --preset cpu --budget train_steps=S --budget
inverse_steps=S --budget gsf_rounds=0 --tasks 2 --train-size 200``, default S = 40) is timed
in a fresh process with ``--threads 1``, ``--threads 2``, ``--threads 2`` with passive OpenMP
waiting (``OMP_WAIT_POLICY=PASSIVE``) and with no ``--threads`` at all (the default policy,
`comparisons.executors.default_threads`), first on the machine as it is and then beside
``--busy`` spinning processes (default: one per two CPUs, the "loaded machine" of the thread
issue). Prints wall seconds per row and the default's ratio to the best fixed choice in each
load; ``--repeat`` runs each command that many times and keeps the fastest; ``--choices``
runs only some of the four (``1``, ``2``, ``passive``, ``default``). Before the timing, each
system's training data (``dynamics.make(system).dataset(200, seed=0)``, what the probe trains
on) is drawn once untimed, so every timed command reads it from the on-disk dataset cache.

Run it on an otherwise idle machine: the "idle" rows mean idle only then.

    python bench/threads.py                       # kuramoto, pendulum and burgers
    python bench/threads.py kuramoto --steps 80 --repeat 2
    python bench/threads.py burgers --loads loaded --repeat 3
    python bench/threads.py pendulum --loads loaded --choices 1,default --repeat 3
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dynamics  # noqa: E402
from comparisons.executors import default_threads  # noqa: E402

SYSTEMS = ("kuramoto", "pendulum", "burgers")
TRAIN_SIZE = 200  # the probe's --train-size; its data seed is the command line's default, 0
#: key (``--choices``) -> (label, extra command-line arguments, extra environment)
CHOICES = {
    "1": ("--threads 1", ["--threads", "1"], {}),
    "2": ("--threads 2", ["--threads", "2"], {}),
    "passive": ("--threads 2, passive OpenMP", ["--threads", "2"], {"OMP_WAIT_POLICY": "PASSIVE"}),
    "default": ("default", [], {}),
}


def _command(system: str, steps: int, out: str) -> list[str]:
    return [sys.executable, "-m", "comparisons", "compare", "--system", system, "--methods", "sedc", "--preset", "cpu",
            "--budget", f"train_steps={steps}", "--budget", f"inverse_steps={steps}", "--budget", "gsf_rounds=0",
            "--tasks", "2", "--train-size", str(TRAIN_SIZE), "--quiet", "--out", out]


def _time(cmd: list[str], env: dict[str, str], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, env={**os.environ, **env}, check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - t0)
    return best


def _spinners(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("systems", nargs="*", help=f"any of {', '.join(SYSTEMS)} (default: all)")
    p.add_argument("--steps", type=int, default=40, help="training and inverse-model steps (default 40)")
    p.add_argument("--repeat", type=int, default=1, help="runs per command, the fastest kept (default 1)")
    p.add_argument("--busy", type=int, default=max(1, (os.cpu_count() or 2) // 2),
                   help="spinning processes of the loaded case (default: one per two CPUs)")
    p.add_argument("--loads", default="idle,loaded", help="which cases, comma-separated (default idle,loaded)")
    p.add_argument("--choices", default=",".join(CHOICES),
                   help=f"which thread choices, comma-separated, of {', '.join(CHOICES)} (default all)")
    args = p.parse_args(argv)
    args.systems = args.systems or list(SYSTEMS)  # argparse checks a list default against choices as one value
    if not set(args.systems) <= set(SYSTEMS):
        p.error(f"systems: any of {', '.join(SYSTEMS)}; got {' '.join(args.systems)}")
    loads = [w for w in args.loads.split(",") if w]
    if not set(loads) <= {"idle", "loaded"}:
        p.error(f"--loads takes idle and/or loaded; got {args.loads!r}")
    choices = [c for c in args.choices.split(",") if c]
    if not choices or not set(choices) <= set(CHOICES):
        p.error(f"--choices takes some of {', '.join(CHOICES)}; got {args.choices!r}")
    print(f"{os.cpu_count()} CPUs; loaded = beside {args.busy} spinning process(es); {args.steps} steps; "
          f"fastest of {args.repeat}")
    for system in args.systems:
        dynamics.make(system).dataset(TRAIN_SIZE, seed=0)  # untimed: fills the dataset cache the timed commands read
        for load in loads:
            spin = _spinners(args.busy) if load == "loaded" else []
            try:
                times = {}
                with tempfile.TemporaryDirectory() as tmp:
                    for label, extra, env in (CHOICES[c] for c in choices):
                        cmd = _command(system, args.steps, os.path.join(tmp, "out")) + extra
                        times[label] = _time(cmd, env, args.repeat)
                    picked = default_threads()  # what the default saw under this load, probed again here
            finally:
                for s in spin:
                    s.kill()
                    s.wait()
            for label, seconds in times.items():
                print(f"  {system:9s} {load:6s} {label:28s} {seconds:7.1f} s")
            fixed = [v for k, v in times.items() if k != "default"]
            if "default" in times and fixed:
                print(f"  {system:9s} {load:6s} default ({picked} thread(s)) / best fixed choice = "
                      f"{times['default'] / min(fixed):.2f}")


if __name__ == "__main__":
    main()
