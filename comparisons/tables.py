"""The report's tables as markdown: an experiment grid (`grid_markdown`, `score_cell`), the
linear check (`linear_check_markdown`) and the additions (`additions_markdown`); and how one
figure compares with another in words (`change`).

Text only: nothing here changes a measured number, so `comparisons.report.code_version`
leaves this module out and a change to a table's wording keeps every unit fresh. The
experiments (`comparisons.experiments`) write these tables beside their results.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .harness import fmt
from .readings import number


def change(a: float, b: float) -> str:
    """How ``a`` compares with ``b``, in words: with r = a / b, ``"47.0 % lower"`` or
    ``"12.5 % higher"`` (100 |r - 1| to one decimal) for 1/10 < r < 10, else a factor,
    ``"6.0e4× lower"`` (1 / r) or ``"31× higher"`` (r), so that a change of orders of
    magnitude does not print as "100.0 % lower". ``"equal"`` where a = b. Both must be
    positive and finite (target losses, energies)."""
    if not (np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0):
        raise ValueError(f"change needs two positive finite numbers; got a={a!r}, b={b!r}")
    r = a / b
    if r == 1:
        return "equal"
    if 0.1 < r < 10:
        return f"{100 * abs(r - 1):.1f} % {'lower' if r < 1 else 'higher'}"
    factor = 1 / r if r < 1 else r
    text = number(factor, ".2g" if factor < 100 else ".0f" if factor < 1e3 else ".1e")
    return f"{text}× {'lower' if r < 1 else 'higher'}"


def se_text(seeds: Any) -> str:
    """What a table's ``± SE`` is the standard error of: with one seed, SE = std(x) / √n over
    the n tasks' scores x (``harness._se``, ddof 1); with several, over the seeds' per-seed
    means (the tasks' spread then does not enter). ``seeds`` is a seed or a list of seeds."""
    count = len(seeds) if isinstance(seeds, (list, tuple)) else 1
    if count > 1:
        return f"± SE over the {count} seeds' means"
    return "± SE over the tasks (one seed)"


def grid_markdown(table: dict[str, Any]) -> str:
    """A table with one line per row and one column per method (target loss / energy)."""
    methods: list[str] = []
    for row in table["rows"].values():
        methods += [m for m in row["methods"] if m not in methods]
    lines = [
        f"### {table['experiment']}",
        "",
        f"Command: `{table['command']}` — preset {table['preset']}, seeds {table['seeds']}, {table['n_tasks']} tasks per row.",
        f"Cells: mean target loss {se_text(table['seeds'])} / mean energy.",
        "",
        "| row | train size | " + " | ".join(methods) + " |",
        "|---|---|" + "---|" * len(methods),
    ]
    for label, row in table["rows"].items():
        cells = [score_cell(row["methods"].get(m)) for m in methods]
        lines.append(f"| {label} | {row['train_size']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def score_cell(s: dict[str, Any] | None) -> str:
    """A grid cell: ``target loss ± SE / energy``, the status sentence (60 characters) of a
    method that failed, or '' for a method that did not run."""
    if s is None:
        return ""
    if s["status"] != "ok":
        return s["status"][:60]
    return f"{fmt(s['target_loss'], s['target_loss_se'])} / {s['energy']:.3g}"


def linear_check_markdown(table: dict[str, Any]) -> str:
    """Per variant and GSF round: first what the model learned (sampled without guidance: J/J*,
    relative control error against the analytic minimum-energy control, target loss), then the
    same with the configured guidance, labelled as such."""
    lines = [
        f"### linear-check on {table['system']}",
        "",
        f"Command: `{table['command']}` — preset {table['preset']}, seed {table['seed']}, {table['n_tasks']} tasks, "
        f"{table['train_size']} training trajectories. Minimum-energy J* (mean): {table['min_energy']['energy']:.4g}.",
        "",
        "Learned (λ = 0: the model's own distribution, which GSF fine-tunes) and guided (the method's configured "
        "guidance; for `sedc` it includes the final descent steps on the constraint-projected plan, which reach J* "
        "by optimisation, not by learning):",
        "",
        "| variant | GSF round | learned J/J* | learned ‖u − u*‖/‖u*‖ | learned target loss | guided J/J* | guided ‖u − u*‖/‖u*‖ | guided target loss |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v, rec in table["variants"].items():
        for r in rec["rounds"]:
            lines.append(f"| {v} | {r['round']} | {r['J_over_Jstar_unguided']:.4f} | {r['relative_control_error_unguided']:.3g} | "
                         f"{r['target_loss_unguided']:.3g} | {r['J_over_Jstar']:.4f} | {r['relative_control_error']:.3g} | "
                         f"{r['target_loss']:.3g} |")
    return "\n".join(lines) + "\n"


def additions_markdown(table: dict[str, Any]) -> str:
    """Row per addition: method, target loss, energy, energy / J* (the oracle's), parameters,
    simulated trajectories, train and plan seconds, status."""
    oracle = table.get("oracle") or {}
    j_star = oracle.get("energy") if oracle.get("status") == "ok" else None
    lines = [
        f"### additions on {table['system']}",
        "",
        f"Command: `{table['command']}` — preset {table['preset']}, seeds {table['seeds']}, {table['n_tasks']} tasks, "
        f"{table['train_size']} training trajectories, open loop. Each row adds one of the toolkit's additions to the "
        "row above (`sedc.methods`); the last row is `sedc`.",
        "",
        "| row | method | target loss | energy | energy / J* | parameters | simulated | train s | plan s | status |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, s in table["rows"].items():
        ratio = f"{s['energy'] / j_star:.3g}" if j_star and s["status"] == "ok" else "—"
        params = f"{s['parameters']:,}" if s.get("parameters") is not None else "—"
        lines.append(f"| {label} | `{s['method']}` | {fmt(s['target_loss'], s['target_loss_se'])} | {fmt(s['energy'], s['energy_se'])} | "
                     f"{ratio} | {params} | {s.get('simulated_trajectories', '—')} | {s['train_seconds']:.1f}"
                     f"{'*' if s.get('shared_training') else ''} | {s['plan_seconds']:.2f} | {s['status']} |")
    if j_star:
        lines += ["", f"J*: the true-model optimum's mean energy on the same tasks (`oracle`, target loss "
                      f"{oracle['target_loss']:.3g}): {j_star:.4g}."]
    shared = {k: s["shared_training"] for k, s in table["rows"].items() if s.get("shared_training")}
    initial = {k: d for k, d in shared.items() if " before its GSF rounds" in d}
    whole = {k: d for k, d in shared.items() if k not in initial}
    if initial:
        lines += ["", "\\* initial training shared: " + "; ".join(f"{k} starts from the weights of {d}" for k, d in initial.items())
                  + " (same initial training, own GSF rounds)."]
    if whole:
        lines += ["", "\\* trained once and shared: " + "; ".join(f"{k} takes the weights of {d}" for k, d in whole.items())
                  + " (the same training on the same data; or, from a model without GSF rounds, its training as this "
                  "row's initial training, then its own GSF rounds)."]
    return "\n".join(lines) + "\n"
