"""PNG figures: a comparison's target loss against energy, its states and controls over time,
state heatmaps; one plan of any controller (`plot_plan`); line and bar plots of experiments.

Conventions of every figure here:

* a title, labelled axes with units; matplotlib runs headless (Agg);
* one colour per method, the same in every figure of a run (`method_styles`), and line styles
  and widths that keep overlapping methods visible: the first method is drawn widest and
  lowest, each later one narrower, on top and in the next dash pattern, so a method that
  retraces another (an oracle over NMPC, say) shows as a thin line inside a wide one;
* controls ``u(t)`` beside the states, drawn as the zero-order hold they are (a step per
  interval), every state and control component in a panel of its own (small multiples); for
  more than `MAX_PANELS` components (a PDE field) the states are shown as profiles over the
  component index at ``t = 0`` and ``t = t_f`` and the controls as their norm over time;
* a floor on a log axis is stated on the axis label and drawn as a dotted line, with the
  floored points marked.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dynamics import ControlSystem, Plan  # noqa: E402
from dynamics.data import atomic_write  # noqa: E402

if TYPE_CHECKING:
    from .harness import Comparison

#: Most state (or control) components drawn one panel each; beyond it, profiles and norms.
MAX_PANELS = 24
#: Smallest value drawn on the log axes of `loss_vs_energy` (0 included): smaller ones are drawn on it.
FLOOR = 1e-16
_DASHES = ("-", "--", "-.", ":")


def save_figure(fig: Any, path: Path) -> Path:
    """Save as PNG (atomically, with the mode of every other output file) with the axes'
    titles and labels in its text chunk ``Axes`` (JSON), so that tests and users can check
    what a figure shows without looking at it."""
    labels = [
        {"title": ax.get_title(), "xlabel": ax.get_xlabel(), "ylabel": ax.get_ylabel()}
        for ax in fig.axes if ax.get_label() != "<colorbar>"
    ]
    suptitle = fig._suptitle.get_text() if fig._suptitle is not None else ""
    fig.tight_layout()
    path = Path(path)
    meta = {"Title": suptitle or labels[0]["title"], "Axes": json.dumps(labels)}
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, metadata=meta, bbox_inches="tight"))
    plt.close(fig)
    return path


def method_styles(names: list[str]) -> dict[str, dict[str, Any]]:
    """Matplotlib line keywords per method: a colour of its own (tab10 up to 10 methods, tab20
    up to 20, a sampled colour map beyond), the dash patterns ``- -- -. :`` in turn, widths
    from 3.0 down to 1.0 and rising ``zorder`` (see the module docstring)."""
    n = len(names)
    if n <= 10:
        colors = [f"C{i}" for i in range(n)]
    else:
        cmap = plt.get_cmap("tab20" if n <= 20 else "turbo")
        colors = [cmap(i if n <= 20 else i / max(n - 1, 1)) for i in range(n)]
    return {
        name: {"color": colors[i], "ls": _DASHES[i % len(_DASHES)], "lw": 3.0 - 2.0 * i / max(n - 1, 1), "zorder": 2 + i}
        for i, name in enumerate(names)
    }


def _grid(count: int, cols: int = 4) -> tuple[int, int]:
    cols = max(1, min(cols, count))
    return math.ceil(count / cols), cols


def draw_states_controls(system: ControlSystem, series: Mapping[str, tuple[np.ndarray, np.ndarray]],
                         yf: np.ndarray | None = None, title: str = "") -> Any:
    """A figure of states and controls over time, one series per method.

    ``series``: ``name -> (y (T+1, N), u (T, M))`` for one task; ``yf`` (N,) the target,
    marked at ``t_f``. Up to `MAX_PANELS` components: one panel per state ``y_i(t)``, then
    one per control ``u_j(t)`` (zero-order hold, a step per interval). Beyond: the state
    profiles ``y(t_f)`` (solid) and ``y(0)`` (thin grey) over the component index, and the
    control norm ``‖u_t‖ = (dx Σ_j u_t[j]²)^{1/2}`` over time. Returns the figure."""
    N, M = system.observation_dim, system.control_dim
    styles = method_styles(list(series))
    few_states, few_controls = N <= MAX_PANELS, M <= MAX_PANELS
    n_state_panels = N if few_states else 1
    n_control_panels = M if few_controls else 1
    cols = min(4, max(n_state_panels, n_control_panels))
    rs, _ = _grid(n_state_panels, cols)
    rc, _ = _grid(n_control_panels, cols)
    fig, axes = plt.subplots(rs + rc, cols, figsize=(3.4 * cols, 2.5 * (rs + rc)), squeeze=False)
    state_axes = [axes[i // cols, i % cols] for i in range(n_state_panels)]
    control_axes = [axes[rs + i // cols, i % cols] for i in range(n_control_panels)]
    used = {id(a) for a in state_axes + control_axes}
    for ax in axes.ravel():
        if id(ax) not in used:
            fig.delaxes(ax)
    t = np.arange(system.horizon + 1) * system.dt
    for name, (y, u) in series.items():
        st = styles[name]
        if few_states:
            for i, ax in enumerate(state_axes):
                ax.plot(t[: len(y)], y[:, i], label=name, **st)
        else:
            state_axes[0].plot(np.arange(N), y[-1], label=name, **st)
        if few_controls:
            for j, ax in enumerate(control_axes):
                ax.step(t[: len(u) + 1], np.append(u[:, j], u[-1, j]), where="post", label=name, **st)
        else:
            norm = np.sqrt(system.dx * (u**2).sum(axis=1))
            control_axes[0].step(t[: len(u) + 1], np.append(norm, norm[-1]), where="post", label=name, **st)
    if few_states:
        for i, ax in enumerate(state_axes):
            if yf is not None:
                ax.scatter([t[-1]], [yf[i]], marker="x", color="k", s=40, zorder=100, label="target y_f")
            ax.set_title(f"state y_{i}", fontsize=9)
            ax.set_xlabel("time t [s]")
            ax.set_ylabel(f"y_{i} [state units]")
    else:
        ax = state_axes[0]
        first = next(iter(series.values()))[0]
        ax.plot(np.arange(N), first[0], color="0.6", lw=0.8, zorder=1, label="y(0)")
        if yf is not None:
            ax.plot(np.arange(N), yf, "kx", ms=3, zorder=100, label="target y_f")
        ax.set_title(f"all {N} states at t_f = {t[-1]:g} s", fontsize=9)
        ax.set_xlabel("state component i" + (f" (grid point, x = i·dx, dx = {system.dx:.4g})" if system.field else ""))
        ax.set_ylabel("y_i(t_f) [state units]")
    if few_controls:
        for j, ax in enumerate(control_axes):
            ax.set_title(f"control u_{j}", fontsize=9)
            ax.set_xlabel("time t [s]")
            ax.set_ylabel(f"u_{j} [control units]")
    else:
        ax = control_axes[0]
        ax.set_title(f"norm of all {M} controls", fontsize=9)
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("‖u_t‖ = (dx Σ_j u_t,j²)^½ [control units]")
    handles, labels = state_axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=min(6, len(labels)), fontsize=8,
               frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_plan(system: ControlSystem, plan: Plan | Mapping[str, Plan], y0: Any = None, yf: Any = None, task: int = 0,
              path: str | Path | None = None, title: str | None = None) -> Any:
    """Plot the controls of a `dynamics.Plan` beside the states they produce, for one task.

    ``plan`` is one `Plan` or ``{name: Plan}`` for several controllers on the same tasks.
    With ``y0`` (B, N) the states are those of re-simulating each ``plan.u`` from ``y0`` in
    ``system`` (what the harness scores); without it, the controller's own prediction
    ``plan.y_pred``. ``yf`` (B, N), if given, is marked at the final time. Layout and styles as
    `draw_states_controls` (one panel per component; profiles for a field). Returns the saved
    ``path`` when one is given, else the matplotlib figure.

    >>> plot_plan(system, {"pid": pid.plan(y0, yf), "oracle": oracle.plan(y0, yf)}, y0, yf, path="plan.png")
    """
    if not isinstance(system, ControlSystem):
        raise ValueError(f"plot_plan needs a dynamics.ControlSystem; got {type(system).__name__}")
    plans = {"plan": plan} if isinstance(plan, Plan) else dict(plan)
    if not plans or not all(isinstance(p, Plan) for p in plans.values()):
        raise ValueError(f"plot_plan needs a dynamics.Plan or a dict of them; got {type(plan).__name__}")
    y0 = None if y0 is None else np.asarray(system.check_states(y0, "y0"), dtype=np.float64)
    yf = None if yf is None else np.asarray(system.check_observations(yf, "yf"), dtype=np.float64)
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, p in plans.items():
        u = np.asarray(system.check_controls(p.u, name=f"{name}: plan.u"), dtype=np.float64)
        if isinstance(task, bool) or not isinstance(task, (int, np.integer)) or not 0 <= task < u.shape[0]:
            raise ValueError(f"task must be an index in [0, {u.shape[0]}) of {name}'s {u.shape[0]} tasks; got {task!r}")
        if y0 is not None:
            if y0.shape[0] != u.shape[0]:
                raise ValueError(f"y0 holds {y0.shape[0]} tasks but {name}'s plan.u holds {u.shape[0]}")
            y = system.simulate(y0[task : task + 1], u[task : task + 1])[0]
        elif p.y_pred is not None:
            y = np.asarray(p.y_pred, dtype=np.float64)[task]
        else:
            raise ValueError(f"plot_plan needs y0 to re-simulate {name}'s controls: its plan has no y_pred")
        series[name] = (y, u[task])
    source = "re-simulated in the true system" if y0 is not None else "as the controllers predict them"
    fig = draw_states_controls(system, series, None if yf is None else yf[task],
                               title or f"{system.name}, task {task}: states ({source}) and controls")
    return save_figure(fig, Path(path)) if path is not None else fig


def loss_vs_energy(comp: "Comparison", path: Path) -> Path:
    """Per-task points and per-method means (large, edged), target loss against energy, on
    log-log axes. Values below `FLOOR` (exact zeros included: a true-model optimum reaches
    1e-31) are drawn at `FLOOR` as downward triangles, and the axis labels and a dotted line
    say so."""
    fig, ax = plt.subplots(figsize=(6.8, 5.0))
    styles = method_styles(list(comp.results))
    floored = {"x": False, "y": False}
    n = max(len(comp.results) - 1, 1)
    for i, (name, rs) in enumerate(comp.results.items()):
        r = rs[0]
        if not r.ok:
            continue
        color = styles[name]["color"]
        low_tl, low_en = r.target_loss < FLOOR, r.energy < FLOOR
        floored["y"] |= bool(low_tl.any()) or r.target_loss.mean() < FLOOR
        floored["x"] |= bool(low_en.any()) or r.energy.mean() < FLOOR
        tl, en = np.maximum(r.target_loss, FLOOR), np.maximum(r.energy, FLOOR)
        low = low_tl | low_en
        ax.scatter(en[~low], tl[~low], s=8, alpha=0.35, color=color)
        ax.scatter(en[low], tl[low], s=14, alpha=0.5, color=color, marker="v")
        size = 150 - 110 * i / n  # later means smaller: coinciding means stay visible as rings
        ax.scatter([max(r.energy.mean(), FLOOR)], [max(r.target_loss.mean(), FLOOR)], s=size, color=color, edgecolor="k",
                   marker="v" if r.target_loss.mean() < FLOOR else "o", label=name, zorder=styles[name]["zorder"] + 10)
    ax.set_xscale("log")
    ax.set_yscale("log")
    if floored["y"]:
        ax.axhline(FLOOR, color="0.4", ls=":", lw=1, label=f"floor {FLOOR:g} (▼: below, drawn on it)")
    if floored["x"]:
        ax.axvline(FLOOR, color="0.4", ls=":", lw=1)
    note = f"\n(log; below {FLOOR:g} drawn at {FLOOR:g})"
    ax.set_xlabel("energy J = Σ_t dt‖u_t‖² [control units² · s]" + (note if floored["x"] else " (log)"))
    ax.set_ylabel("target loss mean_i (y_T − y_f)² [state units²]" + (note if floored["y"] else " (log)"))
    ax.set_title(f"{comp.system.name}: target loss against energy (large: mean)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best", ncol=1 + len(comp.results) // 10)
    return save_figure(fig, path)


def trajectories(comp: "Comparison", path: Path, task: int = 0) -> Path:
    """States and controls of task ``task`` for every method that ran (`draw_states_controls`):
    the re-simulated states ``y`` and the applied controls ``u`` saved by the harness."""
    series = {n: (rs[0].y[task], rs[0].u[task]) for n, rs in comp.results.items()
              if rs[0].y is not None and rs[0].u is not None and np.isfinite(rs[0].y[task]).all()}
    if not series:
        fig, ax = plt.subplots(figsize=(6.4, 3.0))
        ax.text(0.5, 0.5, "no method produced a finite trajectory", ha="center", va="center")
        ax.set_title(f"{comp.system.name}, task {task}")
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("y [state units]")
        return save_figure(fig, path)
    fig = draw_states_controls(comp.system, series, comp.yf[task],
                               f"{comp.system.name}, task {task}: re-simulated states and applied controls")
    return save_figure(fig, path)


def _state_axis_label(system: ControlSystem) -> str:
    if system.field:
        return f"grid point i (x = i·dx, dx = {system.dx:.4g})"
    return "state component i"


def heatmaps(comp: "Comparison", path: Path) -> Path:
    """State fields y(t, i) of the first task for every method (fields and many-state systems)."""
    system = comp.system
    ok = [(n, rs[0]) for n, rs in comp.results.items() if rs[0].y is not None and np.isfinite(rs[0].y).all()]
    cols = max(1, len(ok))
    fig, axes = plt.subplots(1, cols, figsize=(3.2 * cols, 3.2), squeeze=False)
    extent = (-0.5, system.observation_dim - 0.5, system.horizon * system.dt, 0)
    for ax, (name, r) in zip(axes[0], ok):
        im = ax.imshow(r.y[0], aspect="auto", extent=extent, cmap="RdBu_r", interpolation="nearest")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(_state_axis_label(system))
        ax.set_ylabel("time t [s]")
        fig.colorbar(im, ax=ax, shrink=0.8, label="y [state units]")
    fig.suptitle(f"{system.name}: state of task 0 over time")
    return save_figure(fig, path)


def plot_comparison(comp: "Comparison", out: Path) -> list[Path]:
    """Write loss_vs_energy.png, trajectories.png (task 0: states and controls) and, for a field
    or a system of 8 or more states, heatmaps.png."""
    out = Path(out)
    paths = [loss_vs_energy(comp, out / "loss_vs_energy.png"), trajectories(comp, out / "trajectories.png")]
    if comp.system.field or comp.system.observation_dim >= 8:
        paths.append(heatmaps(comp, out / "heatmaps.png"))
    return paths


def line_plot(path: Path, x: Any, series: dict[str, Any], title: str, xlabel: str, ylabel: str, logx: bool = False, logy: bool = True) -> Path:
    """A labelled line plot of several series against ``x`` (sweeps, GSF rounds, noise); the
    styles of `method_styles`."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    styles = method_styles(list(series))
    for name, ys in series.items():
        ax.plot(x, ys, marker="o", label=name, **styles[name])
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def bar_plot(path: Path, groups: list[str], series: dict[str, list[float]], title: str, ylabel: str, logy: bool = True) -> Path:
    """Grouped bars: one group per row label, one bar per series (missing values left out)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    width = 0.8 / max(1, len(series))
    x = np.arange(len(groups))
    styles = method_styles(list(series))
    for i, (name, vals) in enumerate(series.items()):
        ax.bar(x + i * width, [v if v is not None else np.nan for v in vals], width, label=name, color=styles[name]["color"])
    ax.set_xticks(x + width * (len(series) - 1) / 2, groups)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("configuration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def flow_figure(system: ControlSystem, y0: np.ndarray, u: np.ndarray, yf: np.ndarray, path: Path, title: str = "") -> Path:
    """The jellyfish's flow under one plan: vorticity ω = ∂v/∂x − ∂u/∂y on the solver's grid
    at t = 0, T/2 and T (the controls ``u`` (T, 1) re-simulated from the full start ``y0``
    (N,)), the wings' outline (χ = 1/2) drawn over it; then the pooled observation's vorticity
    at T beside the target's (``yf``, (3073,): what the target loss compares; `flow2d.PeriodicGrid`'s
    spectral vorticity on the pooled grid). One colour scale
    (symmetric, the 99th percentile of |ω| over the panels) per row."""
    n, m = system.n, system.OBSERVED
    y = np.asarray(system.simulate(y0[None], u[None]))[0]
    T = y.shape[0] - 1
    times = [0, T // 2, T]
    omega = system.vorticity(y[times])
    chi = system.body(y[times, -1])
    reached = system.observe(y[-1])
    import torch

    from dynamics.flow2d import PeriodicGrid

    frames = torch.as_tensor(np.stack([reached, yf])[:, :-1].reshape(2, 3, m, m) * system.velocity_scale)
    pooled = PeriodicGrid(m, m).vorticity(frames[:, 0], frames[:, 1]).numpy()  # spectral, on the pooled grid
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.2))
    lim = float(np.quantile(np.abs(omega), 0.99)) or 1.0
    extent = (0, 1, 0, 1)
    for ax, k, w, c in zip(axes[:3], times, omega, chi):
        im = ax.imshow(w, origin="lower", extent=extent, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.contour(np.linspace(0.5 / n, 1 - 0.5 / n, n), np.linspace(0.5 / n, 1 - 0.5 / n, n), c, levels=[0.5], colors="k", linewidths=1)
        ax.set_title(f"ω at t = {k * system.dt:.2f} (θ = {y[k, -1]:.2f} rad)")
        ax.set_xlabel("x [box units]")
    axes[0].set_ylabel("y [box units]")
    fig.colorbar(im, ax=axes[2], label="vorticity [1/time]")
    plim = float(np.quantile(np.abs(np.stack(pooled)), 0.99)) or 1.0
    for ax, w, name in zip(axes[3:], pooled, (f"reached at T (θ = {reached[-1]:.2f})", f"target (θ = {yf[-1]:.2f})")):
        im = ax.imshow(w, origin="lower", extent=extent, cmap="RdBu_r", vmin=-plim, vmax=plim)
        ax.set_title(f"observed ω, {name}")
        ax.set_xlabel("x [box units]")
    fig.colorbar(im, ax=axes[4], label=f"pooled {m}×{m} vorticity [1/time]")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
