"""`report`: regenerate the reproduction page, every table beside the seed paper's numbers.

``python -m comparisons report --preset cpu`` runs each section below into
``docs/results/<section>/`` (results.json, results.md, plots) and writes
``docs/results/README.md``: per section the command, preset and seeds, our numbers, the
paper's, and their ratio; and a summary per system stating whether SEDC beats every
baseline that ran, by how much, and its energy against the true-model oracle.

Every number on the page comes from this run; nothing is typed in except the paper's values
(`comparisons.paper`). The systems follow this toolkit's cards, which fix details the paper
leaves open, so absolute numbers need not match the paper's.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any, Callable

import dynamics

from . import experiments, paper
from . import methods as registry
from .harness import compare, fmt, markdown_table, write_json, write_text

SECTIONS = ("main", "sweep", "ablate", "dmd-gamma", "dmd-order", "rank-deficient", "nonaffine", "noise", "linear-check")
MAIN_SYSTEMS = ("pendulum", "kuramoto", "burgers", "swing39")


def _ratio(ours: float | None, theirs: float | None) -> str:
    if ours is None or theirs is None or theirs == 0:
        return "—"
    return f"{ours / theirs:.2g}×"


def _main_section(out: Path, preset: str, seeds: list[int], n_tasks: int, progress: Any, jobs: int = 1,
                  threads: int = 1) -> tuple[str, dict[str, Any]]:
    lines = ["## Main comparison", ""]
    summaries: dict[str, Any] = {}
    for name in MAIN_SYSTEMS:
        system = dynamics.make(name)
        methods = registry.resolve("all", system)
        y0, yf = system.tasks(n_tasks, seed=seeds[0])
        size = experiments.default_train_size(system, preset)
        comp = compare(system, methods, size, y0, yf, seeds=seeds, preset=preset, out=out / name, progress=progress,
                       jobs=jobs, threads=threads)
        summaries[name] = comp.summary
        cmd = f"python -m comparisons compare --system {name} --methods all --preset {preset} --seeds {','.join(map(str, seeds))} --tasks {n_tasks} --train-size {size}"
        lines += [f"### {name}", "", f"Command: `{cmd}`", "",
                  "| method | target loss (ours) | energy (ours) | paper target loss | paper energy | ours/paper (loss) | train s | plan s | status |",
                  "|---|---|---|---|---|---|---|---|---|"]
        ref = paper.MAIN.get(name, {})
        for m, s in comp.summary["methods"].items():
            p = ref.get(m)
            lines.append(
                f"| {m} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | "
                f"{p[0]:.3g} | {p[1]:.3g} | {_ratio(s['target_loss'], p[0])} | " if p else
                f"| {m} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | — | — | — | "
            )
            lines[-1] += f"{s['train_seconds']:.1f} | {s['plan_seconds']:.2f} | {s['status']} |"
        lines.append("")
    return "\n".join(lines), summaries


def verdicts(summaries: dict[str, Any]) -> str:
    """Per system: does SEDC beat every baseline that ran, by how much; energy vs the oracle."""
    lines = ["## Summary", ""]
    for name, summary in summaries.items():
        ms = summary["methods"]
        ours = ms.get("sedc")
        if ours is None or ours["status"] != "ok":
            lines.append(f"- **{name}**: SEDC did not run ({ours['status'] if ours else 'absent'}).")
            continue
        sedc_family = {m for m in ms if m.startswith("sedc")}
        rivals = {m: s for m, s in ms.items() if m not in sedc_family and m != "oracle" and s["status"] == "ok"}
        if not rivals:
            lines.append(f"- **{name}**: no baseline ran beside SEDC.")
            continue
        best = min(rivals, key=lambda m: rivals[m]["target_loss"])
        tl, bl = ours["target_loss"], rivals[best]["target_loss"]
        beaten = [m for m, s in rivals.items() if s["target_loss"] < tl]
        if not beaten:
            text = f"SEDC beats every baseline that ran; the best baseline, {best}, has a {bl / tl:.3g}× higher target loss ({bl:.3g} against {tl:.3g})."
        else:
            text = f"SEDC ({tl:.3g}) does not beat {', '.join(sorted(beaten))}; the best, {best}, reaches {bl:.3g} ({tl / bl:.3g}× lower than SEDC)."
        oracle = ms.get("oracle")
        if oracle and oracle["status"] == "ok" and oracle["energy"]:
            text += f" SEDC's energy is {ours['energy'] / oracle['energy']:.3g}× the oracle's ({ours['energy']:.3g} against {oracle['energy']:.3g}; oracle target loss {oracle['target_loss']:.2g})."
        lines.append(f"- **{name}**: {text}")
    return "\n".join(lines) + "\n"


def _grid_with_paper(table: dict[str, Any], ref: Callable[[str, str], float | None]) -> str:
    lines = [experiments.grid_markdown(table), "Beside the paper (target loss, ours / paper):", "",
             "| row | method | ours | paper | ratio |", "|---|---|---|---|---|"]
    for label, row in table["rows"].items():
        for m, s in row["methods"].items():
            p = ref(label, m)
            lines.append(f"| {label} | {m} | {fmt(s['target_loss'], s['target_loss_se'])} | {'—' if p is None else f'{p:.3g}'} | {_ratio(s['target_loss'], p)} |")
    return "\n".join(lines) + "\n"


def report(out: str | Path = "docs/results", preset: str = "cpu", seeds: list[int] = [0], n_tasks: int | None = None,
           sections: tuple[str, ...] = SECTIONS, progress: Callable[[str], None] | None = print, jobs: int = 1,
           threads: int = 1) -> Path:
    """Regenerate ``out`` from scratch (the folder is emptied first) and return the page's path;
    ``jobs`` worker processes of ``threads`` torch threads run each comparison's methods."""
    out = Path(out)
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown report section(s) {', '.join(unknown)}; expected some of {', '.join(SECTIONS)}")
    if out.exists() and any(out.iterdir()):
        if not (out / "timings.json").exists():
            raise ValueError(f"refusing to clear {out}: it is not empty and holds no earlier report (timings.json)")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    n_tasks = n_tasks or experiments.TASKS[preset]
    seed_arg = ",".join(map(str, seeds))
    common = f"--preset {preset} --seeds {seed_arg} --tasks {n_tasks}"
    parts: list[str] = []
    timings: dict[str, float] = {}
    summaries: dict[str, Any] = {}
    start_all = time.perf_counter()
    kw = dict(preset=preset, seeds=seeds, n_tasks=n_tasks, progress=progress, jobs=jobs, threads=threads)
    for section in sections:
        start = time.perf_counter()
        if section == "main":
            text, summaries = _main_section(out / "main", preset, seeds, n_tasks, progress, jobs, threads)
            parts.append(text)
        elif section == "sweep":
            system = dynamics.make("kuramoto")
            t = experiments.sweep(system, ["sedc"], out / "sweep", f"python -m comparisons sweep --system kuramoto {common}", **kw)
            parts.append("## Sample efficiency (kuramoto)\n\n" + experiments.grid_markdown(t))
        elif section == "ablate":
            text = ["## Ablation", ""]
            for name in ("burgers", "kuramoto", "pendulum"):
                t = experiments.ablate(dynamics.make(name), out / "ablate" / name, f"python -m comparisons ablate --system {name} {common}", **kw)
                ref = paper.ABLATION[name]
                text.append(_grid_with_paper(t, lambda label, m, _r=ref: _r.get(m, (None, None))[0 if label == "10%" else 1]))
            parts.append("\n".join(text))
        elif section == "dmd-gamma":
            t = experiments.dmd_gamma(out / "dmd-gamma", f"python -m comparisons dmd-gamma {common}", **kw)
            index = {"gamma=1": 0, "gamma=2": 1, "gamma=4": 2}
            parts.append("## DMD and coupling γ (kuramoto)\n\n" + _grid_with_paper(t, lambda label, m: paper.DMD_GAMMA[m][index[label]] if m in paper.DMD_GAMMA else None))
        elif section == "dmd-order":
            t = experiments.dmd_order(out / "dmd-order", f"python -m comparisons dmd-order {common}", **kw)
            parts.append("## DMD and nonlinearity order (oscillators)\n\n" + _grid_with_paper(t, lambda label, m: paper.DMD_ORDER[label].get(m)))
        elif section in ("rank-deficient", "nonaffine"):
            name = "rank_deficient" if section == "rank-deficient" else "nonaffine_mimo"
            system = dynamics.make(name)
            methods = ["sedc", "sedc-no-dsd"] + (["min-energy"] if isinstance(system, dynamics.LinearSystem) else ["oracle"])
            size = experiments.default_train_size(system, preset)
            y0, yf = system.tasks(n_tasks, seed=seeds[0])
            comp = compare(system, methods, size, y0, yf, seeds=seeds, preset=preset, out=out / section, progress=progress,
                           jobs=jobs, threads=threads)
            ms = comp.summary["methods"]
            claim = paper.CLAIMS[name]
            cut = ""
            if ms["sedc"]["status"] == "ok" and ms["sedc-no-dsd"]["status"] == "ok" and ms["sedc-no-dsd"]["target_loss"]:
                cut = f"Measured: DSD changes the target loss by {100 * (ms['sedc']['target_loss'] / ms['sedc-no-dsd']['target_loss'] - 1):+.1f} % against joint diffusion."
            cmd = f"python -m comparisons compare --system {name} --methods {','.join(methods)} {common} --train-size {size}"
            parts.append(f"## {name}: DSD against joint diffusion\n\nCommand: `{cmd}`\n\n" + markdown_table(ms) + f"\nThe paper: {claim}. {cut}\n")
        elif section == "noise":
            text = ["## Observation noise on training states", ""]
            for name in ("kuramoto", "burgers"):
                t = experiments.noise(dynamics.make(name), out / "noise" / name, f"python -m comparisons noise --system {name} {common}", **kw)
                index = {"sigma=0": 0, "sigma=0.001": 1, "sigma=0.01": 2, "sigma=0.1": 3}
                text.append(_grid_with_paper(t, lambda label, m, _n=name: paper.NOISE[_n][index[label]] if m == "sedc" else None))
            parts.append("\n".join(text))
        elif section == "linear-check":
            t = experiments.linear_check(dynamics.make("oscillator"), out / "linear-check", f"python -m comparisons linear-check --system oscillator --preset {preset} --seed {seeds[0]} --tasks {n_tasks}",
                                         preset=preset, seed=seeds[0], n_tasks=n_tasks, progress=progress)
            parts.append("## DMD's linear mode against the analytic minimum-energy control\n\n" + experiments.linear_check_markdown(t)
                         + f"\nThe paper on GSF: {paper.CLAIMS['gsf']}.\n")
        timings[section] = time.perf_counter() - start
    total = time.perf_counter() - start_all
    header = [
        "# Reproduction report", "",
        f"Regenerated by `python -m comparisons report --preset {preset} --seeds {seed_arg} --tasks {n_tasks}` "
        f"in {total / 60:.1f} min on this machine ({', '.join(f'{k} {v / 60:.1f} min' for k, v in timings.items())}).",
        "Every number below comes from that run; the paper's numbers are quoted beside ours. The systems follow this "
        "toolkit's cards, which fix details the paper leaves open, so absolute numbers need not match.", "",
    ]
    body = header + ([verdicts(summaries)] if summaries else []) + parts
    if "main" in sections:
        body.append(_mpc_table(summaries))
    page = out / "README.md"
    write_text(page, "\n".join(body))
    write_json(out / "timings.json", {"total_seconds": total, "sections": timings, "preset": preset, "seeds": seeds, "n_tasks": n_tasks})
    return page


def _mpc_table(summaries: dict[str, Any]) -> str:
    """MPC against SEDC with timings, from the main comparison."""
    lines = ["## MPC against SEDC, with timings", "", "From the main comparison above. Seconds: train + plan for all tasks.", "",
             "| system | method | target loss | energy | seconds | paper (loss / energy / s) |", "|---|---|---|---|---|---|"]
    for name, summary in summaries.items():
        for m in ("nmpc", "oracle", "sedc"):
            s = summary["methods"].get(m)
            if s is None:
                continue
            p = paper.MPC.get(name, {}).get(m)
            ref = f"{p[0]:.3g} / {p[1]:.3g} / ~{p[2]:g}" if p else "—"
            lines.append(f"| {name} | {m} | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | {s['train_seconds'] + s['plan_seconds']:.1f} | {ref} |")
    return "\n".join(lines) + "\n"
