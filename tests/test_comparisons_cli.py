"""End-to-end runs of every subcommand on preset smoke, with the real methods."""

from __future__ import annotations

import datetime
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import dynamics
from comparisons import cli


def _run(args: list[str]) -> None:
    assert cli.main(args + ["--quiet"]) == 0


def _check_png(path) -> None:
    with Image.open(path) as im:
        axes = json.loads(im.text["Axes"])
        assert im.size[0] > 100 and len(set(np.asarray(im.convert("L")).ravel().tolist())) > 5
    assert axes and all(a["xlabel"] and a["ylabel"] for a in axes)


README = Path(__file__).resolve().parents[1] / "README.md"


def _score_rows(markdown: str) -> dict[str, tuple[str, ...]]:
    """method -> (target loss, energy, status) of the first results table (timings left out),
    the columns found by the table's header."""
    rows: dict[str, tuple[str, ...]] = {}
    header: list[str] | None = None
    for line in markdown.splitlines():
        if not line.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == "method":
            header = cells
        elif header and cells[0] != "---" and len(cells) == len(header):
            rows[cells[0]] = tuple(cells[header.index(k)] for k in ("target loss", "energy", "status"))
    return rows


def _same_figure(a: str, b: str) -> bool:
    """``a`` and ``b`` ("mean ± se" cells) are the same figure: equal text, or means within two
    standard errors of their difference, |ma − mb| ≤ 2 √(sa² + sb²), or both means at round-off
    (below 1e-20).

    The README's table was written on one CPU. PyTorch and MKL pick their kernels by CPU, so
    on another CPU model a training can end at other weights from the same seeds (on
    rank_deficient at preset smoke, `sedc-paper`: 0.066 ± 0.015 on an AVX2 CPU for the
    README's 0.0661 ± 0.015, written on an AVX-512 one; `sedc-mpc-learned`, an L-BFGS descent
    on a smoke-sized learned model, 2.63 ± 1.1 for 6.2 ± 2.3), and a solver at round-off
    (`sedc-mpc`'s 1e-32) differs in every digit."""
    if a == b:
        return True
    (ma, sa), (mb, sb) = ([float(x) for x in c.split(" ± ")] for c in (a, b))
    return abs(ma - mb) <= 2 * float(np.hypot(sa, sb)) or max(abs(ma), abs(mb)) < 1e-20


def test_same_figure_tolerates_two_standard_errors_and_round_off_only() -> None:
    assert _same_figure("0.066 ± 0.015", "0.066 ± 0.015") and _same_figure("0.066 ± 0.015", "0.0661 ± 0.015")
    assert _same_figure("2.63 ± 1.1", "6.2 ± 2.3")
    assert _same_figure("1.81e-32 ± 1.3e-32", "7.15e-32 ± 6.1e-32")
    assert not _same_figure("0.066 ± 0.015", "0.16 ± 0.015") and not _same_figure("2e-05 ± 1e-06", "2.5e-05 ± 2e-06")
    assert not _same_figure("2.63 ± 1.1", "8.0 ± 2.3")


def test_compare_all_methods_rank_deficient(tmp_path) -> None:
    """The README's compare command: within 3 minutes, scores equal to a recomputation from
    the saved controls, and the README's table is what the command writes (the same methods
    and statuses; each figure the same, or within its standard error where another CPU's
    kernels move a training: `_same_figure`)."""
    out = tmp_path / "rd"
    start = time.perf_counter()
    _run(["compare", "--system", "rank_deficient", "--methods", "all", "--preset", "smoke", "--out", str(out)])
    assert time.perf_counter() - start < 180
    readme = _score_rows(README.read_text().split("python -m comparisons compare --system rank_deficient", 1)[1])
    written = _score_rows((out / "results.md").read_text())
    assert readme and list(readme) == list(written)
    for name, (loss, energy, status) in readme.items():
        assert status == written[name][2], name
        assert _same_figure(loss, written[name][0]) and _same_figure(energy, written[name][1]), (name, readme[name], written[name])
    summary = json.loads((out / "results.json").read_text())
    system = dynamics.make("rank_deficient")
    assert {"sedc", "pid", "min-energy", "oracle", "linear-mpc"} <= set(summary["methods"])
    for name, entry in summary["methods"].items():
        assert entry["status"] == "ok", (name, entry["status"])
        with np.load(out / "controls" / f"{name}.npz") as f:
            y = system.simulate(f["y0"], f["u"])
            np.testing.assert_allclose(entry["target_loss"], np.mean((y[:, -1] - f["yf"]) ** 2, axis=1).mean(), rtol=1e-9, atol=1e-300)
            np.testing.assert_allclose(entry["energy"], (system.dt * f["u"] ** 2).sum((1, 2)).mean(), rtol=1e-12)
    for png in ("loss_vs_energy.png", "trajectories.png"):
        _check_png(out / png)
    assert "| min-energy |" in (out / "results.md").read_text()


def test_budget_shortens_diffusion_training_only(tmp_path) -> None:
    """``--budget`` replaces preset fields of the diffusion methods (not those a method fixes),
    is recorded in results.json, and an unknown field is a clear error."""
    import sedc

    system = dynamics.make("rank_deficient")
    m = sedc.from_name("sedc-no-gsf", system, preset="smoke", budget={"gsf_rounds": 2, "train_steps": 7})
    assert m.config.gsf_rounds == 0 and m.config.train_steps == 7
    assert sedc.from_name("sedc", system, preset="smoke", budget={"gsf_rounds": 2}).config.gsf_rounds == 2
    rdm = sedc.from_name("rdm", system, preset="smoke", budget={"gsf_rounds": 2, "train_steps": 7})
    assert rdm.config.gsf_rounds == 0 and rdm.config.train_steps == 7
    with pytest.raises(ValueError, match="unknown SEDCConfig field"):
        sedc.from_name("sedc", system, preset="smoke", budget={"train_stepz": 7})
    out = tmp_path / "b"
    _run(["compare", "--system", "rank_deficient", "--methods", "sedc,pid", "--preset", "smoke", "--tasks", "2",
          "--budget", "train_steps=7", "--budget", "consistency=false", "--out", str(out)])
    summary = json.loads((out / "results.json").read_text())
    assert summary["budget"] == {"train_steps": 7, "consistency": False}
    assert all(e["status"] == "ok" for e in summary["methods"].values())
    assert cli.main(["compare", "--system", "rank_deficient", "--methods", "sedc", "--preset", "smoke",
                     "--budget", "train_stepz=7", "--out", str(out), "--quiet"]) == 2


def test_sweep_and_ablate(tmp_path) -> None:
    _run(["sweep", "--system", "oscillator", "--preset", "smoke", "--tasks", "2", "--fractions", "0.2,1.0", "--out", str(tmp_path / "s")])
    table = json.loads((tmp_path / "s" / "results.json").read_text())
    assert [r["train_size"] for r in table["rows"].values()] == [20, 100]
    _check_png(tmp_path / "s" / "sweep.png")
    _run(["ablate", "--system", "oscillator", "--preset", "smoke", "--tasks", "2", "--out", str(tmp_path / "a")])
    table = json.loads((tmp_path / "a" / "results.json").read_text())
    assert set(table["rows"]["10%"]["methods"]) == {"sedc", "sedc-no-dsd", "sedc-no-dmd", "sedc-no-gsf"}
    _check_png(tmp_path / "a" / "ablate.png")


def test_dmd_gamma_and_order(tmp_path) -> None:
    _run(["dmd-gamma", "--preset", "smoke", "--tasks", "2", "--out", str(tmp_path / "g")])
    table = json.loads((tmp_path / "g" / "results.json").read_text())
    assert [r["params"]["gamma"] for r in table["rows"].values()] == [1.0, 2.0, 4.0]
    _check_png(tmp_path / "g" / "dmd_gamma.png")
    _run(["dmd-order", "--preset", "smoke", "--tasks", "2", "--out", str(tmp_path / "o")])
    table = json.loads((tmp_path / "o" / "results.json").read_text())
    assert [r["system"] for r in table["rows"].values()] == ["oscillator", "oscillator_quadratic", "oscillator_cubic"]
    _check_png(tmp_path / "o" / "dmd_order.png")


def test_noise_and_swing(tmp_path) -> None:
    _run(["noise", "--system", "oscillator", "--preset", "smoke", "--tasks", "2", "--out", str(tmp_path / "n")])
    table = json.loads((tmp_path / "n" / "results.json").read_text())
    assert [r["sigma"] for r in table["rows"].values()] == [0.0, 1e-3, 1e-2, 1e-1]
    _check_png(tmp_path / "n" / "noise.png")
    _run(["swing", "--preset", "smoke", "--tasks", "2", "--methods", "sedc,decision-diffuser,pid", "--out", str(tmp_path / "w")])
    table = json.loads((tmp_path / "w" / "results.json").read_text())
    assert set(table["rows"]["swing39"]["methods"]) == {"sedc", "decision-diffuser", "pid"}
    _check_png(tmp_path / "w" / "swing.png")


def test_linear_check(tmp_path) -> None:
    """linear-check scores SEDC per GSF round on the run's tasks, and its reference row is the
    analytic minimum energy of those tasks: the mean of `classical.MinimumEnergy`'s Gramian
    energy dᵀW⁺d·dt on the default system (oscillator) and seed's first 3 tasks. Its worker
    processes give the same table."""
    from classical import MinimumEnergy

    _run(["linear-check", "--preset", "smoke", "--tasks", "3", "--out", str(tmp_path / "l")])
    table = json.loads((tmp_path / "l" / "results.json").read_text())
    assert (table["system"], table["n_tasks"]) == ("oscillator", 3)
    system = dynamics.make(table["system"], **table["params"])
    y0, yf = system.tasks(3, seed=table["seed"])
    star = MinimumEnergy(system).plan(y0, yf)
    assert table["min_energy"]["energy"] == pytest.approx(float(star.info["energy_pred"].mean()), rel=1e-12)
    assert table["min_energy"]["energy"] == pytest.approx(float(system.energy(star.u).mean()), rel=1e-12)
    rounds = table["variants"]["sedc"]["rounds"]
    assert len(rounds) >= 2 and all(r["J_over_Jstar"] > 0 for r in rounds)
    for r in rounds:
        assert np.isfinite(r["relative_control_error"]) and np.isfinite(r["target_loss"])
    _check_png(tmp_path / "l" / "linear_check.png")
    # the two variants side by side in worker processes: the same table
    _run(["linear-check", "--preset", "smoke", "--tasks", "3", "--jobs", "2", "--out", str(tmp_path / "l2")])
    table2 = json.loads((tmp_path / "l2" / "results.json").read_text())
    assert table2["variants"] == table["variants"]


def test_linear_check_refuses_nonlinear_system(capsys) -> None:
    assert cli.main(["linear-check", "--system", "pendulum", "--preset", "smoke", "--quiet"]) == 2
    assert "LinearSystem" in capsys.readouterr().err


def test_report_sections_on_smoke(tmp_path) -> None:
    out = tmp_path / "results"
    # two units side by side, each in a process of its own
    _run(["report", "--preset", "smoke", "--tasks", "2", "--sections", "rank-deficient,linear-check", "--out", str(out),
          "--units-at-once", "2"])
    page = (out / "README.md").read_text()
    assert "DSD against joint diffusion" in page and "over 70 %" in page
    assert "linear-check on oscillator" in page
    assert "Reference: zero control (u = 0)" in page and "Median target loss over the tasks" in page
    timings = json.loads((out / "timings.json").read_text())
    assert timings["preset"] == "smoke" and set(timings["units"]) == {"rank-deficient", "linear-check"}
    assert abs(timings["total_seconds"] - sum(timings["units"].values())) < 1e-9
    assert max(timings["units"].values()) - 2 <= timings["wall_clock_seconds"] <= timings["total_seconds"] + 2
    # --resume keeps finished units of the same settings and code, reruns the others
    record = json.loads((out / "units" / "rank-deficient.json").read_text())
    from comparisons.executors import machine_name

    assert record["machine"] == machine_name() and f"| {record['machine']} |" in page
    assert (record["jobs"], record["threads"]) == (1, 1)  # one process of one thread per unit
    _run(["report", "--preset", "smoke", "--tasks", "2", "--sections", "rank-deficient,linear-check", "--out", str(out), "--resume"])
    assert json.loads((out / "units" / "rank-deficient.json").read_text()) == record
    assert (out / "README.md").read_text() == page
    # a unit that reruns starts from an empty folder: an older run's files (here an experiment
    # grid's results.json, which the comparison harness refuses to overwrite) do not stop it
    (out / "rank-deficient" / "results.json").write_text(json.dumps({"experiment": "additions", "rows": []}))
    (out / "rank-deficient" / "stray.txt").write_text("x")
    _run(["report", "--preset", "smoke", "--tasks", "3", "--sections", "rank-deficient", "--out", str(out), "--resume"])
    assert not (out / "rank-deficient" / "stray.txt").exists()
    rerun = json.loads((out / "units" / "rank-deficient.json").read_text())
    assert rerun["settings"]["n_tasks"] == 3 and rerun["data"]["summary"]["n_tasks"] == 3
    # a partial rerun keeps the other units on the page; units of another code version are marked stale
    assert "linear-check on oscillator" in (out / "README.md").read_text()
    from comparisons import report as rep

    version = rep.code_version()
    lc = json.loads((out / "units" / "linear-check.json").read_text())
    (out / "units" / "linear-check.json").write_text(json.dumps({**lc, "code_version": "000000000000"}))
    rep.report(out, preset="smoke", n_tasks=3, sections=("rank-deficient",), progress=None, resume=True)
    page2 = (out / "README.md").read_text()
    assert "**Stale units**: linear-check ran at an earlier code version" in page2 and f"not been rerun at {version}" in page2
    assert "| linear-check | 2 | preset |" in page2 and "| 000000000000 |" in page2
    assert "report --preset smoke --seeds 0 --tasks 3 --resume --units linear-check` reruns exactly them (" in page2
    # regenerates from scratch; refuses to clear a folder that holds no earlier report
    _run(["report", "--preset", "smoke", "--tasks", "2", "--sections", "rank-deficient", "--out", str(out)])
    assert not (out / "linear-check").exists() and not (out / "units" / "linear-check.json").exists()
    alone = json.loads((out / "units" / "rank-deficient.json").read_text())
    scores = lambda rec: {m: (v["target_loss"], v["energy"]) for m, v in rec["data"]["summary"]["methods"].items()}  # noqa: E731
    assert scores(alone) == scores(record)  # a unit run beside another has the numbers it has alone
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    assert cli.main(["report", "--preset", "smoke", "--sections", "rank-deficient", "--out", str(other), "--quiet"]) == 2
    assert (other / "keep.txt").exists()
    assert cli.main(["report", "--preset", "smoke", "--sections", "main-nowhere", "--out", str(tmp_path / "x"), "--quiet"]) == 2


def test_report_units_and_code_version() -> None:
    from comparisons import report as rep

    assert [u.name for u in rep.select_units(("main",))] == [f"main-{n}" for n in rep.MAIN_SYSTEMS]
    assert [u.name for u in rep.select_units(("noise", "main-kuramoto"))] == ["main-kuramoto", "noise-kuramoto", "noise-burgers"]
    assert {u.section for u in rep.UNITS} == set(rep.SECTIONS)
    v = rep.code_version()
    assert len(v) == 12 and v == rep.code_version()
    with pytest.raises(ValueError, match="unknown report section"):
        rep.select_units(("mian",))
    # a name that is both a section and a unit: --sections takes the section, --units the unit
    assert [u.name for u in rep.select_units(("jellyfish",))] == ["jellyfish", "jellyfish-published"]
    assert [u.name for u in rep.select_units((), ("jellyfish",))] == ["jellyfish"]
    assert [u.name for u in rep.select_units(("main-kuramoto",), ("jellyfish", "sweep"))] == ["main-kuramoto", "sweep", "jellyfish"]
    with pytest.raises(ValueError, match="unknown report unit.*main; expected"):
        rep.select_units((), ("main",))


def test_a_unit_that_fails_or_is_interrupted_leaves_the_earlier_runs_folder(tmp_path) -> None:
    """`report._run_unit` moves the earlier run's folder aside and puts it back when the run
    raises (here KeyboardInterrupt, as Ctrl-C), so the folder still matches the unit's record,
    and keeps the interrupted run as ``.<unit>.partial``; a try killed outright (the aside
    folder left over, the partial run marked by its `STARTED` file) is found by the next run,
    which continues the partial run when it is resumable and drops it when not."""
    from comparisons import report as rep

    out = tmp_path / "r"
    (out / "units").mkdir(parents=True)
    (out / "u").mkdir()
    (out / "u" / "old.txt").write_text("old")

    def run(ctx, fail):  # noqa: ANN001 - writes into the unit's folder, then fails or returns
        (ctx.out / "u").mkdir(exist_ok=True)
        (ctx.out / "u" / "new.txt").write_text("new")
        if fail:
            raise KeyboardInterrupt
        return {"x": 1, "resume": ctx.resume}

    ctx = rep.Context(out, "smoke", [0], 2, 1, 1, None, None)
    failing = rep.Unit("u", "main", lambda c: run(c, True), lambda d: "")
    with pytest.raises(KeyboardInterrupt):
        rep._run_unit(failing, ctx, {}, "v")
    assert sorted(p.name for p in (out / "u").iterdir()) == ["old.txt"] and not (out / ".u.previous").exists()
    assert not (out / "units" / "u.json").exists()
    assert sorted(p.name for p in (out / ".u.partial").iterdir()) == [rep.STARTED, "new.txt"]

    def killed(version):  # noqa: ANN001 - the folders a try of ``version`` leaves when killed outright
        (out / "u").rename(out / ".u.previous")
        (out / "u").mkdir()
        (out / "u" / "partial.txt").write_text("partial")
        (out / "u" / rep.STARTED).write_text(json.dumps({**rep._started(failing, {}, version), "since": time.time() - 60}))

    killed("v")
    rec = rep._run_unit(rep.Unit("u", "main", lambda c: run(c, False), lambda d: ""), ctx, {}, "v")
    assert rec["data"] == {"x": 1, "resume": True} and rec["earlier_seconds"] >= 59
    assert sorted(p.name for p in (out / "u").iterdir()) == ["new.txt", "partial.txt"]
    assert not (out / ".u.previous").exists() and not (out / ".u.partial").exists()
    killed("v")  # a unit that cannot continue a partial run starts afresh
    rec = rep._run_unit(rep.Unit("u", "main", lambda c: run(c, False), lambda d: "", resumable=False), ctx, {}, "v")
    assert rec["data"] == {"x": 1, "resume": False} and "earlier_seconds" not in rec
    assert sorted(p.name for p in (out / "u").iterdir()) == ["new.txt"]
    killed("an older code version")  # started by other code: dropped
    rec = rep._run_unit(rep.Unit("u", "main", lambda c: run(c, False), lambda d: ""), ctx, {}, "v")
    assert rec["data"] == {"x": 1, "resume": False}
    assert sorted(p.name for p in (out / "u").iterdir()) == ["new.txt"] and not (out / ".u.partial").exists()


def test_an_interrupted_unit_continues_from_its_finished_methods(tmp_path) -> None:
    """A unit's comparison interrupted as its second method starts: the next `_run_unit` of the
    same settings and code keeps the first method's result (not run again) and gives the
    record a fresh run gives; one of another code version runs both methods."""
    from comparisons import report as rep
    from comparisons.harness import compare

    system = dynamics.make("oscillator")
    y0, yf = system.tasks(3, seed=0)

    def unit(log, stop_at=None):  # noqa: ANN001 - a unit comparing pid and min-energy, logging progress
        def progress(msg):  # noqa: ANN001
            log.append(msg)
            if stop_at and msg.endswith(f"{stop_at} ..."):
                raise KeyboardInterrupt

        def run(ctx):  # noqa: ANN001
            comp = compare(system, ["pid", "min-energy"], 40, y0, yf, preset="smoke", out=ctx.out / "u", progress=progress,
                           plots=False, resume=ctx.resume)
            return {k: v for k, v in comp.summary["methods"].items()}
        return rep.Unit("u", "main", run, lambda d: "")

    ctx = rep.Context(tmp_path / "r", "smoke", [0], 3, 1, 1, None, None)
    (ctx.out / "units").mkdir(parents=True)
    first: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        rep._run_unit(unit(first, "min-energy"), ctx, {"s": 1}, "v")
    assert any(m.endswith("pid ...") for m in first) and not (ctx.out / "u").exists()
    second: list[str] = []
    rec = rep._run_unit(unit(second), ctx, {"s": 1}, "v")
    assert any("pid: kept from the earlier run" in m for m in second), second
    assert not any(m.endswith("pid ...") for m in second) and any(m.endswith("min-energy ...") for m in second)
    assert "earlier_seconds" in rec and not (ctx.out / "u" / rep.STARTED).exists()
    fresh_ctx = rep.Context(tmp_path / "f", "smoke", [0], 3, 1, 1, None, None)
    fresh = rep._run_unit(unit([]), fresh_ctx, {"s": 1}, "v")
    strip = lambda d: {m: {k: v for k, v in r.items() if "seconds" not in k} for m, r in d.items()}  # noqa: E731
    assert strip(rec["data"]) == strip(fresh["data"])
    with pytest.raises(KeyboardInterrupt):
        rep._run_unit(unit([], "min-energy"), ctx, {"s": 1}, "v")
    third: list[str] = []
    rep._run_unit(unit(third), ctx, {"s": 1}, "w")
    assert any(m.endswith("pid ...") for m in third), third


def test_report_units_flag_runs_one_unit_and_the_page_names_it(tmp_path, monkeypatch) -> None:
    """``--units`` runs exactly the named units; the page's command line names them with
    ``--units`` (a section's name there would stand for the whole section)."""
    from comparisons import report as rep

    ran: list[str] = []

    def fake_run(unit, ctx, settings, version):  # noqa: ANN001 - records what ran, in the record's layout
        ran.append(unit.name)
        return {"unit": unit.name, "settings": settings, "code_version": version, "seconds": 1.0,
                "finished": "2026-01-01T00:00:00", "data": {}}

    monkeypatch.setattr(rep, "_run_unit", fake_run)
    monkeypatch.setattr(rep, "write_page", lambda out, units, records, *a, **k: (out / "README.md", units)[0])
    assert cli.main(["report", "--preset", "smoke", "--units", "jellyfish", "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert ran == ["jellyfish"]
    assert cli.main(["report", "--preset", "smoke", "--units", "nowhere", "--out", str(tmp_path / "s"), "--quiet"]) == 2
    monkeypatch.undo()
    page = rep.write_page(tmp_path / "p", [], {}, "smoke", [0], 2, "v", {"jellyfish": "boom"}).read_text()
    assert "report --preset smoke --seeds 0 --tasks 2 --units jellyfish`" in page and "jellyfish: boom" in page


def test_report_settings_that_change_numbers_make_resume_rerun_a_unit(tmp_path, monkeypatch) -> None:
    """`report.unit_settings` holds what the report module sets for a unit (tasks, budget, a
    main unit's methods); a record of other settings is not kept by ``--resume``."""
    from comparisons import report as rep

    ctx = rep.Context(tmp_path, "cpu", [0], 50, 1, 1, None)
    main, sweep = rep.select_units(("main-kuramoto",))[0], rep.select_units(("sweep",))[0]
    before = rep.unit_settings(main, ctx)
    assert before["methods"] == list(rep.MAIN_METHODS) and "methods" not in rep.unit_settings(sweep, ctx)
    path = tmp_path / "units" / "main-kuramoto.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"settings": before, "code_version": "v"}))
    assert rep._load_record(path, before, "v") is not None and rep._load_record(path, before, "w") is None
    monkeypatch.setitem(rep.LEFT_OUT, "cpu", {"main-kuramoto": ("pid",)})
    left = rep.unit_settings(main, ctx)
    assert "pid" not in left["methods"] and rep._load_record(path, left, "v") is None
    monkeypatch.setitem(rep.BUDGETS, "cpu", {"main-kuramoto": {"train_steps": 5}})
    monkeypatch.setitem(rep.TASKS, "cpu", {"main-kuramoto": 7})
    changed = rep.unit_settings(main, ctx)
    assert changed["budget"] == {"train_steps": 5} and changed["n_tasks"] == 7


def test_report_findings_helpers(tmp_path, monkeypatch) -> None:
    from comparisons import report as rep
    from dynamics.metrics import evaluate

    # zero-control reference: the same tasks, u = 0, through the metrics
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(3, seed=5)
    ref = evaluate(system, y0, yf, np.zeros((3, system.horizon, 1)))["target_loss"].mean()
    assert rep._zero_control({"system": "oscillator", "params": system.params, "n_tasks": 3, "seed": 5}) == pytest.approx(ref)
    # several seeds (results.json's "seed" is then their list) plan the first seed's tasks
    assert rep._zero_control({"system": "oscillator", "params": system.params, "n_tasks": 3, "seed": [5, 6]}) == pytest.approx(ref)
    # medians come from the saved per-task scores
    (tmp_path / "a" / "controls").mkdir(parents=True)
    np.savez(tmp_path / "a" / "controls" / "sedc.npz", target_loss=np.array([1.0, 2.0, 100.0]), energy=np.ones(3),
             y0=np.zeros((3, 2)), yf=np.array([[2.0, 0], [0.5, 0], [0.1, 0]]))
    table = {"rows": {"a": {"methods": {"sedc": {}, "pid": {}}}}}
    assert "| a | 2 | — |" in rep._grid_medians(table, tmp_path)
    assert "| a | 1 of 3 | 1 | 51 | 51 |" in rep._order_findings(table, tmp_path)
    # the null-space share: u1 = u2 has none of B = [[0, 0], [1, 1]]'s null space, u1 = -u2 all of it
    B = np.array([[0.0, 0.0], [1.0, 1.0]])
    np.savez(tmp_path / "a" / "controls" / "even.npz", u=np.ones((2, 3, 2)))
    np.savez(tmp_path / "a" / "controls" / "odd.npz", u=np.stack([np.ones((2, 3)), -np.ones((2, 3))], axis=-1))
    line = rep._null_share(tmp_path / "a", ["even", "odd", "absent"], B)
    assert "even 0," in line and "odd 1." in line and "absent" not in line
    assert rep._null_share(tmp_path / "a", ["even"], np.eye(2)) == ""  # full column rank: nothing to say
    # row against row: a halved target loss on every task is "lower" (Wilcoxon, 12 pairs),
    # equal energies "identical", noise around the same values "same"
    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 2.0, 12)
    for name, loss, energy in (("r0", base, base), ("r1", base / 2, base), ("r2", base / 2 * (1 + 0.01 * rng.standard_normal(12)), base)):
        np.savez(tmp_path / "a" / "controls" / f"{name}.npz", target_loss=loss, energy=energy)
    steps = rep._stepwise(tmp_path / "a", {"first": "r0", "+ half": "r1", "+ noise": "r2", "+ absent": "absent"})
    assert "| + half |" in steps and "lower (p = " in steps.split("| + half |")[1].split("\n")[0]
    assert "| identical |" in steps.split("| + half |")[1].split("\n")[0]
    assert "same (p = " in steps.split("| + noise |")[1].split("\n")[0] and "+ absent" not in steps
    assert rep._stepwise(tmp_path / "a", {"only": "r0"}) == ""
    # wall clock: the union of the units' run intervals, pauses left out; the most at once
    recs = {"a": {"finished": "2026-01-01T00:10:00+00:00", "seconds": 600.0},
            "b": {"finished": "2026-01-01T00:15:00+00:00", "seconds": 600.0},
            "c": {"finished": "2026-01-01T02:00:00+00:00", "seconds": 60.0}}
    assert rep._wall_clock(recs) == (pytest.approx(960.0), 2)
    with pytest.raises(ValueError, match="units_at_once must be a positive int"):
        rep.report(tmp_path / "r", preset="smoke", sections=("rank-deficient",), units_at_once=0)


def test_report_verdicts_pair_like_with_like_and_test_each_beat(tmp_path) -> None:
    """The summary sets open loop against open loop and closed against closed, and says
    "beats" only where the paired per-task test does: the page's own saved scores re-tested."""
    from comparisons import report as rep

    rng = np.random.default_rng(0)
    per_task = {"pid": 0.1 + 0.01 * rng.random(8), "rdm": 1e-8 * (1 + rng.random(8)), "decision-diffuser": 1e-5 * (1 + rng.random(8)),
                "diffphycon": 1e-6 * (1 + rng.random(8)), "nmpc": np.full(8, 1e-20), "oracle": np.full(8, 1e-22)}
    per_task["sedc"] = per_task["diffphycon"] + 1e-9 * rng.standard_normal(8)  # ties diffphycon, beats decision-diffuser
    per_task["sedc-cl"] = 1e-9 * (1 + rng.random(8))  # beats pid and rdm (closed loop); never set against open loop
    folder = tmp_path / "main-kuramoto"
    (folder / "controls").mkdir(parents=True)
    ms = {}
    for m, tl in per_task.items():
        np.savez(folder / "controls" / f"{m}.npz", target_loss=tl, energy=np.ones(8))
        ms[m] = {"status": "ok", "target_loss": float(tl.mean()), "energy": 2.0 if m == "sedc" else 1.0}
    text = rep.verdicts({"kuramoto": {"methods": ms}}, {"kuramoto": folder})
    line = next(x for x in text.splitlines() if x.startswith("- **kuramoto**"))
    open_part, closed_part = line.split("SEDC closed loop")
    assert "beats decision-diffuser" in open_part and "ties diffphycon" in open_part
    assert "pid" not in open_part and "rdm" not in open_part
    assert "beats pid" in closed_part and "rdm" in closed_part.split("The true-model")[0]
    assert "decision-diffuser" not in closed_part and "diffphycon" not in closed_part
    assert "true-model nmpc (closed loop) reaches 1e-20 (below" in text
    # the count of tests made, each at its false-alarm rate over its task count: sedc meets
    # decision-diffuser and diffphycon, sedc-cl meets pid and rdm, all over 8 tasks
    assert "The summary makes 4 such tests" in text and "8.6 % over 8 tasks." in text
    assert rep._two_se_level(2) == pytest.approx(1 - 2 / np.pi * np.arctan(2.0))  # t with 1 dof: Cauchy
    assert rep._two_se_level(10**7) == pytest.approx(0.0455003, rel=1e-4)  # the normal limit, 2 Φ(−2)
    # every "beats" on the page passes the stated test on the saved scores
    import re

    for ours, rivals in (("sedc", open_part), ("sedc-cl", closed_part.split("The true-model")[0])):
        for beaten in re.findall(r"beats ([^;.]+)", rivals):
            for name in re.findall(r"([a-z][a-z0-9-]+) \(", beaten):
                assert rep.paired_verdict(per_task[ours], per_task[name])[0] == "beats", (ours, name)
    assert rep.paired_verdict(np.ones(3), np.ones(3) + np.array([0.1, -0.1, 0.0]))[0] == "ties"
    # a diverged task (not finite), a single task or unequal counts: not tested, not "ties"
    for a, b in ((np.array([1.0, np.nan, 1.0]), np.full(3, 2.0)), (np.ones(1), np.zeros(1)), (np.ones(3), np.ones(4)),
                 (np.array([0.0, np.inf]), np.ones(2))):
        word, mean, se = rep.paired_verdict(a, b)
        assert word == "not tested" and np.isnan(mean) and np.isnan(se)
    assert rep.execution_of("decision-diffuser-cl") == "closed loop" and rep.execution_of("adaptdiffuser") == "open loop"
    ms["sedc"] = ms["sedc-cl"] = {"status": "failed: x", "target_loss": None, "energy": None}
    assert "SEDC did not run (failed: x)" in rep.verdicts({"kuramoto": {"methods": ms}})


def test_report_units_share_their_common_trainings_with_the_same_numbers(tmp_path) -> None:
    """DMD γ's γ = 1 and the noise study's σ = 0 train the same ``sedc`` on the same data: the
    report trains it once (the later unit's row names the earlier unit's run and takes its
    seconds), with the numbers of a report that trains every model in its unit. Asked to run
    two units at once, it runs these two, one training group (`report.TRAINING_GROUPS`), one
    after the other, so that the later loads the model instead of training it beside the
    earlier."""
    from comparisons import report as rep

    units = ("noise-kuramoto", "dmd-gamma")
    assert rep.unit_group("noise-kuramoto") == rep.unit_group("dmd-gamma") == "kuramoto"
    shared = rep.report(tmp_path / "shared", preset="smoke", n_tasks=2, units=units, progress=None, units_at_once=2, threads=1)
    alone = rep.report(tmp_path / "alone", preset="smoke", n_tasks=2, units=units, progress=None, share_trainings=False)
    assert not (tmp_path / "alone" / ".trainings").exists()
    records = {u: json.loads((tmp_path / "shared" / "units" / f"{u}.json").read_text()) for u in units}
    span = {u: (datetime.datetime.fromisoformat(r["finished"]).timestamp() - r["seconds"],
                datetime.datetime.fromisoformat(r["finished"]).timestamp()) for u, r in records.items()}
    first, second = sorted(units, key=lambda u: span[u][0])
    # one after the other, not side by side (a record's finishing time is kept to the second)
    assert span[first][1] <= span[second][0] + 1.0 and span[second][1] - span[second][0] > 1.0
    where = {"noise-kuramoto": ("sigma=0", "noise-kuramoto/sigma=0"), "dmd-gamma": ("gamma=1", "dmd-gamma/gamma=1")}
    rows = {}
    for run in ("shared", "alone"):
        rows[run] = {u: json.loads((tmp_path / run / "units" / f"{u}.json").read_text())["data"]["rows"][where[u][0]]["methods"]["sedc"]
                     for u in units}
    assert rows["shared"][second]["shared_training"] == f"sedc of {where[first][1]}"
    assert "shared_training" not in rows["shared"][first]
    assert rows["shared"][first]["train_seconds"] == rows["shared"][second]["train_seconds"]
    assert all("shared_training" not in r for r in rows["alone"].values())
    for u in units:
        a, b = rows["shared"][u], rows["alone"][u]
        assert (a["target_loss"], a["energy"]) == (b["target_loss"], b["energy"])
    assert f"trained once and shared: sedc uses the weights of sedc of {where[first][1]}" in (
        tmp_path / "shared" / second / where[second][0] / "results.md").read_text()
    assert shared.is_file() and alone.is_file()


def test_training_groups_name_report_units_once_and_keep_the_memory_heavy_apart() -> None:
    """Every unit of `report.TRAINING_GROUPS` is a report unit, in one group only, and the
    `MEMORY_HEAVY` units share one group, so that grouping by training keeps them from running
    side by side as before; a unit of no group and no memory need runs beside any."""
    from comparisons import report as rep

    names = [u.name for u in rep.UNITS]
    members = [m for group in rep.TRAINING_GROUPS.values() for m in group]
    assert set(members) <= set(names) and len(members) == len(set(members))
    assert len({rep.unit_group(u) for u in rep.MEMORY_HEAVY}) == 1 and rep.unit_group(next(iter(rep.MEMORY_HEAVY))) is not None
    assert rep.unit_group("rank-deficient") is None and rep.unit_group("main-burgers") == rep.unit_group("noise-burgers")


def test_makespan_schedules_like_the_local_executor() -> None:
    """`report.makespan` on known answers: one slot sums; two slots take the jobs in order
    (3 | 2 + 2 gives 4); a shared group runs its jobs one after another while another fills
    the other slot; bad input raises ValueError naming what was expected."""
    from comparisons import report as rep

    assert rep.makespan([3.0, 2.0, 2.0], [None] * 3, 1) == 7.0
    assert rep.makespan([3.0, 2.0, 2.0], [None] * 3, 2) == 4.0
    assert rep.makespan([3.0, 2.0, 2.0], [None] * 3, 5) == 3.0
    assert rep.makespan([3.0, 2.0, 1.0], ["a", "a", None], 2) == 5.0  # 3 then 2 (group a) | 1
    assert rep.makespan([3.0, 2.0, 1.0], ["a", "a", "a"], 3) == 6.0
    assert rep.makespan([], [], 2) == 0.0
    with pytest.raises(ValueError, match="workers must be a positive int"):
        rep.makespan([1.0], [None], 0)
    with pytest.raises(ValueError, match="one entry per job"):
        rep.makespan([1.0, 2.0], [None], 1)


def test_report_dry_run_lists_what_would_run_and_writes_nothing(tmp_path, capsys) -> None:
    """``report --dry-run`` runs and writes nothing (its folder is not created, an earlier
    page is not cleared), lists each unit with its tasks, budget and expected minutes, and
    sums the minutes of the units to run: all of them from an empty folder, none that
    ``--resume`` would keep. Other settings than the page's get no figure."""
    from comparisons import report as rep

    empty = tmp_path / "none"
    assert cli.main(["report", "--dry-run", "--out", str(empty), "--units-at-once", "2"]) == 0
    text = capsys.readouterr().out
    assert not empty.exists()
    total = sum(rep.EXPECTED_MINUTES.values())
    assert f"0 kept, {len(rep.UNITS)} to run: {total:.1f} unit-minutes" in text
    wall = rep.makespan(sorted(rep.EXPECTED_MINUTES.values(), reverse=True),
                        [rep.unit_group(u) for u in sorted(rep.EXPECTED_MINUTES, key=lambda u: -rep.EXPECTED_MINUTES[u])], 2)
    assert total / 2 <= wall < total and f"--units-at-once 2: {wall:.1f} min" in text
    assert all(line.split()[1] == "runs" for line in text.splitlines()[1:len(rep.UNITS) + 1])
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text().split())
    assert f"From an empty folder at preset cpu: {total:.1f} unit-minutes, {wall:.1f} min of wall clock two at a time" in readme

    page = tmp_path / "page"
    settings = rep.unit_settings(rep.select_units(("main-kuramoto",))[0], rep.Context(page, "cpu", [0], 50, 1, 1, None))
    (page / "units").mkdir(parents=True)
    (page / "units" / "main-kuramoto.json").write_text(json.dumps({"settings": settings, "code_version": rep.code_version()}))
    planned = {p.name: p for p in rep.plan(page, units=("main-kuramoto", "sweep"), resume=True)}
    assert planned["main-kuramoto"].kept and not planned["sweep"].kept
    assert planned["sweep"].minutes == rep.EXPECTED_MINUTES["sweep"]
    assert cli.main(["report", "--dry-run", "--resume", "--units", "main-kuramoto,sweep", "--out", str(page)]) == 0
    assert f"1 kept, 1 to run: {rep.EXPECTED_MINUTES['sweep']:.1f} unit-minutes" in capsys.readouterr().out
    assert (page / "units" / "main-kuramoto.json").exists() and not (page / "README.md").exists()
    assert rep.plan(page, units=("sweep",), seeds=[0, 1])[0].minutes == 2 * rep.EXPECTED_MINUTES["sweep"]
    assert rep.plan(page, units=("sweep",), n_tasks=10)[0].minutes is None
    smoke = rep.plan(page, preset="smoke", units=("sweep",))
    assert smoke[0].minutes is None and "no measured minutes for 1 unit(s)" in rep.plan_text(smoke)


def test_additions_table_tells_a_whole_shared_training_from_an_initial_one() -> None:
    """The additions footnote: a row that starts from another's round-0 weights runs its own
    GSF rounds; a row that took a whole training (from another unit, `comparisons.trainings`)
    did not, and the footnote says which is which."""
    from comparisons import tables

    row = {"target_loss": 1e-3, "target_loss_se": 1e-4, "energy": 2.0, "energy_se": 0.1, "parameters": 10,
           "simulated_trajectories": 0, "train_seconds": 1.0, "plan_seconds": 0.1, "status": "ok"}
    table = {"system": "kuramoto", "command": "c", "preset": "cpu", "seeds": [0], "n_tasks": 2, "train_size": 20,
             "oracle": None, "rows": {"sedc-paper": {**row, "method": "sedc-paper", "shared_training": "sedc-paper of main-kuramoto"},
                                      "+ inverse": {**row, "method": "sedc-paper+inverse"},
                                      "+ guidance": {**row, "method": "sedc-paper+inverse+guidance",
                                                     "shared_training": "sedc-paper+inverse before its GSF rounds"}}}
    text = tables.additions_markdown(table)
    assert ("\\* initial training shared: + guidance starts from the weights of sedc-paper+inverse before its GSF rounds "
            "(same initial training, own GSF rounds).") in text
    assert "\\* trained once and shared: sedc-paper takes the weights of sedc-paper of main-kuramoto (the same training" in text
    assert "sedc-paper starts from" not in text
    plain = tables.additions_markdown({**table, "rows": {"+ inverse": table["rows"]["+ inverse"]}})
    assert "shared" not in plain

@pytest.mark.slow
def test_full_report_on_smoke(tmp_path) -> None:
    _run(["report", "--preset", "smoke", "--tasks", "2", "--out", str(tmp_path / "r")])
    page = (tmp_path / "r" / "README.md").read_text()
    for title in ("Main comparison", "Summary", "Ablation", "Sample efficiency", "coupling", "nonlinearity order", "noise", "MPC against SEDC"):
        assert title in page


# ----------------------------------------------------------------------------- bad input
def _usage_error(args: list[str], capsys) -> str:
    """Run the command line; it must stop with exit code 2 (argparse's own errors or ours) and
    an ``error:`` line. Returns standard error."""
    try:
        code = cli.main(args + ["--quiet"])
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, (code, err)
    assert "error:" in err
    return err


def _tasks_npz(tmp_path: Path) -> Path:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(2, seed=0)
    np.savez(tmp_path / "tasks.npz", y0=y0, yf=yf)
    return tmp_path / "tasks.npz"


BAD_INPUT = {
    # name: (extra arguments, what the message must say)
    "tasks-0": (["--tasks", "0"], r"--tasks: expected a positive integer; got '0'"),
    "tasks-beside-tasks-file": (["--tasks", "3", "--tasks-file", "{tasks}"], r"either --tasks N or --tasks-file FILE, not both"),
    "seeds-empty": (["--seeds", ""], r"--seeds expects comma-separated non-negative integers such as 0,1,2; got ''"),
    "param-nan": (["--param", "c=nan"], r"--param c: expected a finite number; got 'nan'"),
    "tasks-file-missing": (["--tasks-file", "{tmp}/nowhere.npz"], r"--tasks-file .*nowhere.npz: no such file; expected an .npz archive"),
    "tasks-file-text": (["--tasks-file", "{text}"], r"--tasks-file .*tasks.txt is not an .npz archive; expected one written by numpy.savez"),
    "budget-train-steps-abc": (["--budget", "train_steps=abc"], r"--budget: train_steps must be a non-negative int; got 'abc'"),
    "budget-train-steps-negative": (["--budget", "train_steps=-5"], r"--budget: train_steps must be a non-negative int; got -5"),
    "budget-train-steps-0": (["--budget", "train_steps=0"], r"--budget: train_steps must be at least 1 \(0 plans with an untrained model\); got 0"),
    "budget-learning-rate-nan": (["--budget", "learning_rate=nan"], r"--budget learning_rate: expected a finite number; got 'nan'"),
    "budget-device-cuda": (["--budget", "device=cuda"], r"--budget: device='cuda' asks for a GPU, but torch finds no CUDA device here"),
    "out-is-a-file": (["--out", "{text}"], r"output folder .*tasks.txt is a file; expected a folder"),
    "fraction-out-of-range": (["--fraction", "2"], r"--fraction must lie in \(0, 1\]; got 2.0"),  # was exit code 1
    "address-without-ray": (["--address", "auto"], r"--address applies only to --executor ray"),
    "jobs-beside-ray": (["--executor", "ray", "--jobs", "2"], r"--jobs 2 sizes the local process pool; with --executor ray"),
    "cpus-per-task-negative": (["--executor", "ray", "--cpus-per-task", "-1"], r"--cpus-per-task: expected a number >= 0"),
    "gpus-without-cuda": (["--executor", "ray", "--gpus-per-task", "1"], r"--gpus-per-task 1 without --device cuda"),
    "cuda-on-ray-without-gpus": (["--executor", "ray", "--device", "cuda"], r"--device cuda on Ray needs --gpus-per-task > 0"),
    "device-disagrees": (["--device", "cpu", "--budget", "device=cuda"], r"--device cpu and --budget device=cuda disagree"),
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_is_a_usage_error_before_any_work(case: str, tmp_path, capsys) -> None:
    """Each bad input of the list: exit code 2, a message naming what was expected and what
    came, and nothing run or written (the output folder is not even created)."""
    import torch

    if case == "budget-device-cuda" and torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    if case in ("gpus-without-cuda", "cuda-on-ray-without-gpus"):
        pytest.importorskip("ray")  # the test extra installs it; without it the message is about installing Ray
    (tmp_path / "tasks.txt").write_text("0.1 0.2\n0.3 0.4\n")
    fill = {"tasks": str(_tasks_npz(tmp_path)), "tmp": str(tmp_path), "text": str(tmp_path / "tasks.txt")}
    extra, message = BAD_INPUT[case]
    extra = [a.format(**fill) for a in extra]
    out = [] if "--out" in extra else ["--out", str(tmp_path / "run")]
    err = _usage_error(["compare", "--system", "oscillator", "--methods", "sedc,pid", "--preset", "smoke", *out, *extra], capsys)
    assert re.search(message, err), err
    assert not (tmp_path / "run").exists()


def test_every_subcommand_exits_2_on_a_usage_error(tmp_path, capsys) -> None:
    """The same code for argparse's errors and ours, in every subcommand that takes the option."""
    for sub in ("sweep", "ablate", "noise", "linear-check"):
        assert "--seeds" in _usage_error([sub, "--preset", "smoke", "--seeds", "1,,2", "--out", str(tmp_path / sub)], capsys)
        assert not (tmp_path / sub).exists()
    assert "--jobs: expected a positive integer" in _usage_error(["dmd-gamma", "--jobs", "0"], capsys)
    assert "unknown system 'nope'" in _usage_error(["sweep", "--system", "nope"], capsys)
    assert "either --seed or --seeds" in _usage_error(["swing", "--seed", "1", "--seeds", "1,2"], capsys)


# ----------------------------------------------------------------------------- own systems, interruption
OWN_SYSTEM = '''
import dynamics


class Damped(dynamics.ControlSystem):
    """x1' = x2, x2' = -x1 - mu tanh(x2) + u: an oscillator with smooth (tanh) friction."""

    name, state_dim, control_dim, horizon, dt = "damped", 2, 1, 15, 0.1

    def __init__(self, mu=0.5):
        self.mu, self.params = float(mu), {"mu": float(mu)}

    def rhs(self, y, u, ns):
        return ns.cat([y[:, 1:2], -y[:, 0:1] - self.mu * ns.tanh(y[:, 1:2]) + u[:, 0:1]])

    def _sample_initial(self, rng, n):
        return rng.uniform(-1, 1, (n, 2))

    def _sample_controls(self, rng, n):
        return rng.normal(0, 1, (n, self.horizon, 1))


def make(mu=0.5):
    return Damped(mu)
'''


def _env(**extra: str) -> dict[str, str]:
    import os

    return {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", **extra}


def test_compare_runs_a_system_defined_outside_the_package(tmp_path) -> None:
    """``--system mypkg.mod:make --param mu=0.2`` on a module the toolkit has never seen,
    importable only through PYTHONPATH, in a fresh process."""
    import subprocess
    import sys

    pkg = tmp_path / "lib" / "mypkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text(OWN_SYSTEM)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "comparisons", "compare", "--system", "mypkg.mod:make", "--param", "mu=0.2",
                           "--methods", "pid,oracle,sedc", "--preset", "smoke", "--tasks", "2", "--out", str(out), "--quiet"],
                          cwd=tmp_path, env=_env(PYTHONPATH=str(tmp_path / "lib")), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "results.json").read_text())
    assert summary["system"] == "damped" and summary["params"] == {"mu": 0.2}
    assert {n: e["status"] for n, e in summary["methods"].items()} == {"pid": "ok", "oracle": "ok", "sedc": "ok"}
    assert summary["methods"]["oracle"]["target_loss"] < 1e-12  # the true-model optimum reaches the target
    _check_png(out / "trajectories.png")


def test_interrupt_after_the_first_method_leaves_it_on_disk_and_resume_continues(tmp_path, capsys) -> None:
    """SIGINT to a real ``compare`` while its second method trains: exit 130, the first
    method's row and controls readable, a message naming ``--resume``; resuming runs only what
    is missing and keeps the first method's numbers."""
    import signal
    import subprocess
    import sys

    out = tmp_path / "run"
    args = ["compare", "--system", "oscillator", "--methods", "pid,sedc", "--preset", "cpu", "--tasks", "3",
            "--train-size", "100", "--threads", "1", "--out", str(out)]
    # SIGINT back to its default in the child: a runner started in the background of a shell
    # ignores SIGINT, the child would inherit that, and Python would not raise KeyboardInterrupt
    proc = subprocess.Popen([sys.executable, "-m", "comparisons", *args, "--quiet"], cwd=tmp_path, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 240
    try:
        while time.time() < deadline and proc.poll() is None:
            try:
                if "pid" in json.loads((out / "results.json").read_text())["methods"]:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.2)
        assert proc.poll() is None, f"compare ended before it could be interrupted:\n{proc.stderr.read()[-3000:]}"
        time.sleep(1.0)  # sedc is training now
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-3000:]
    assert "--resume" in err and "Traceback" not in err
    summary = json.loads((out / "results.json").read_text())
    assert list(summary["methods"]) == ["pid"] and summary["methods"]["pid"]["status"] == "ok"
    system = dynamics.make("oscillator")
    with np.load(out / "controls" / "pid.npz") as f:
        y = system.simulate(f["y0"], f["u"])
        np.testing.assert_allclose(summary["methods"]["pid"]["target_loss"], np.mean((y[:, -1] - f["yf"]) ** 2, axis=1).mean(), rtol=1e-12)
    assert not (out / "controls" / "sedc.npz").exists()
    # resume with another method in place of the interrupted one: pid is kept, min-energy runs
    assert cli.main([*args[:4], "pid,min-energy", *args[5:], "--resume"]) == 0
    progress = capsys.readouterr().err
    assert "pid: kept from the earlier run" in progress and "min-energy ..." in progress and "pid ..." not in progress
    again = json.loads((out / "results.json").read_text())
    assert list(again["methods"]) == ["pid", "min-energy"]
    assert again["methods"]["pid"] == summary["methods"]["pid"]


def _state_and_parent(pid: int) -> tuple[str, int] | None:
    """Process ``pid``'s state letter and parent pid from Linux ``/proc/<pid>/stat``; None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1])


def _alive(pid: int) -> bool:
    stat = _state_and_parent(pid)
    return stat is not None and stat[0] != "Z"


def _children(pid: int) -> dict[int, str]:
    """Live processes whose parent is ``pid``: pid -> command line (a process that ends while
    the table is read is left out)."""
    kids = {}
    for entry in Path("/proc").glob("[0-9]*"):
        child = int(entry.name)
        stat = _state_and_parent(child)
        if stat is not None and stat[0] != "Z" and stat[1] == pid:
            try:
                kids[child] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
    return kids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the process table from /proc")
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGKILL"])
def test_a_killed_report_stops_its_unit_workers(tmp_path, signame: str) -> None:
    """``kill PID`` (SIGTERM) of a ``report`` whose units run in worker processes: exit 143, a
    message naming ``--resume``, and the workers stopped with it, not left running their units.
    ``kill -9 PID`` (SIGKILL, no handler runs): the workers end all the same (the kernel's
    parent-death signal that each worker asks for at its start)."""
    import signal
    import subprocess

    out, log = tmp_path / "page", tmp_path / "report.err"
    with open(log, "w") as err_file:  # a file, not a pipe: workers left running would hold a pipe open
        proc = subprocess.Popen([sys.executable, "-m", "comparisons", "report", "--preset", "cpu", "--sections",
                                 "rank-deficient,nonaffine", "--units-at-once", "2", "--threads", "1", "--out", str(out), "--quiet"],
                                cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL, stderr=err_file,
                                preexec_fn=lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL))
    workers: dict[int, str] = {}
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and len(workers) < 2:
            workers = {p: c for p, c in _children(proc.pid).items() if "spawn_main" in c}
            time.sleep(0.2)
        assert len(workers) == 2, f"the report's two unit workers did not start:\n{log.read_text()[-3000:]}"
        time.sleep(3.0)  # the units are running (each takes minutes at preset cpu)
        assert proc.poll() is None
        proc.send_signal(getattr(signal, signame))
        proc.wait(timeout=60)
        deadline = time.time() + 30
        while time.time() < deadline and any(_alive(p) for p in workers):
            time.sleep(0.2)
        left = [p for p in workers if _alive(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in workers:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    err = log.read_text()
    if signame == "SIGTERM":
        assert proc.returncode == 143, err[-3000:]
        assert "--resume" in err and "Traceback" not in err
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not left, f"unit workers {left} still run after their report was killed by {signame}"


def test_additions_from_the_published_method_to_sedc(tmp_path) -> None:
    """``additions``: sedc-paper, then one addition more per row, the last row ``sedc``; rows that
    only sample differently start from the same initial training; every row's controls are
    re-simulated and its energy is read against the oracle's J*."""
    import sedc
    from comparisons import experiments

    out = tmp_path / "add"
    _run(["additions", "--system", "rank_deficient", "--preset", "smoke", "--tasks", "2", "--out", str(out),
          "--budget", "gsf_samples=6", "--budget", "gsf_max_steps=2"])
    table = json.loads((out / "results.json").read_text())
    steps = experiments.addition_steps()
    assert [label for label, _ in steps] == list(table["rows"]) == ["sedc-paper", *(f"+ {a}" for a in sedc.ADDITIONS)]
    assert table["rows"]["sedc-paper"]["method"] == "sedc-paper" and table["rows"]["+ sizes"]["method"] == "sedc"
    assert table["oracle"]["status"] == "ok" and table["oracle"]["target_loss"] < 1e-12
    rows = table["rows"]
    # + guidance … + gsf only change how plans are sampled: they start from + inverse's initial training
    for label in ("+ guidance", "+ projection", "+ least-norm", "+ gsf"):
        assert rows[label]["shared_training"].startswith("sedc-paper+inverse"), label
    assert "shared_training" not in rows["sedc-paper"] and "shared_training" not in rows["+ inverse"]
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(2, seed=0)
    for label, row in rows.items():
        with np.load(out / "controls" / f"{row['method']}.npz") as f:
            ev = dynamics.evaluate(system, y0, yf, f["u"])
            assert row["target_loss"] == pytest.approx(ev["target_loss"].mean(), rel=1e-12), label
    md = (out / "results.md").read_text()
    assert "| row | method | target loss | energy | energy / J* |" in md and "J*: the true-model optimum" in md
    _check_png(out / "additions.png")


def test_page_time_counts_the_earlier_tries_a_resumed_unit_continued(tmp_path) -> None:
    """A unit resumed from an interrupted try kept that try's finished methods, so its time on
    the page (units table, header, stale sum, ``timings.json``) is ``seconds + earlier_seconds``."""
    from comparisons import report as rep

    unit = rep.Unit("u", "extra", lambda c: {}, lambda d: "table of u")
    rec = {"unit": "u", "settings": {"n_tasks": 2}, "code_version": "old", "seconds": 120.0,
           "earlier_seconds": 60.0, "finished": "2026-01-01T00:10:00+00:00", "data": {}}
    assert rep.unit_seconds(rec) == 180.0 and rep.unit_seconds({"seconds": 5.0}) == 5.0
    page = rep.write_page(tmp_path / "p", [unit], {"u": rec}, "smoke", [0], 2, "v").read_text()
    assert "| u | 2 | preset | 3.0 (2.0 + 1.0 earlier) |" in page
    assert "The units took 3.0 min" in page and "(3.0 min of their own when they last ran)" in page
    assert "during 2.0 min of wall clock" in page  # the last try's interval: the earlier one's is not recorded
    timings = json.loads((tmp_path / "p" / "timings.json").read_text())
    assert timings["total_seconds"] == 180.0 and timings["units"] == {"u": 180.0}
    # a unit of two worker processes says so beside its minutes (they are wall clock)
    page = rep.write_page(tmp_path / "q", [unit], {"u": {**rec, "jobs": 2}}, "smoke", [0], 2, "v").read_text()
    assert "| u | 2 | preset | 3.0 (2.0 + 1.0 earlier), --jobs 2 |" in page
