"""The reproduction page's figures equal a re-simulation of its saved controls.

Every comparison folder under ``docs/results`` (a ``results.json`` naming its system, beside
``controls/<method>.npz``) is checked: the first tasks' saved controls are re-simulated in the
true system (`dynamics.evaluate`), and must give the saved per-task target loss and energy;
the table's mean must be the mean of the saved per-task scores. The jellyfish's folders (an
observed flow, seconds per task) are checked by the slow test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import dynamics
from comparisons.harness import load_controls
from dynamics.metrics import evaluate

PAGE = Path(__file__).resolve().parents[1] / "docs" / "results"


def _tables() -> list[tuple[Path, str, str, float]]:
    """(folder, system, controls file stem, the table's mean target loss) per saved method."""
    out = []
    for res in sorted(PAGE.rglob("results.json")):
        folder = res.parent
        data = json.loads(res.read_text())
        if not (folder / "controls").is_dir() or "system" not in data:
            continue
        if isinstance(data.get("methods"), dict):  # a comparison: one row per method
            rows = [(m, s.get("target_loss")) for m, s in data["methods"].items()]
        elif isinstance(data.get("rows"), dict) and all("method" in r for r in data["rows"].values()):  # the additions
            rows = [(r["method"], r.get("target_loss")) for r in data["rows"].values()]
        else:
            continue
        out += [(folder, data["system"], m, tl) for m, tl in rows if tl is not None and (folder / "controls" / f"{m}.npz").exists()]
    return out


TABLES = _tables()


def _check(folder: Path, system_name: str, method: str, table_mean: float, tasks: int) -> None:
    params = json.loads((folder / "results.json").read_text()).get("params", {})
    system = dynamics.make(system_name, **params)
    z = load_controls(folder / "controls" / f"{method}.npz")
    assert np.mean(z["target_loss"]) == pytest.approx(table_mean, rel=1e-9, abs=1e-300)
    k = slice(0, tasks)
    again = evaluate(system, z["y0"][k], z["yf"][k], z["u"][k])
    np.testing.assert_allclose(again["target_loss"], z["target_loss"][k], rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(again["energy"], z["energy"][k], rtol=1e-6, atol=1e-14)


@pytest.mark.parametrize("folder,system,method,mean", [t for t in TABLES if t[1] != "jellyfish"],
                         ids=lambda v: v.relative_to(PAGE).as_posix() if isinstance(v, Path) else str(v))
def test_page_figures_resimulate(folder: Path, system: str, method: str, mean: float) -> None:
    _check(folder, system, method, mean, tasks=2)


@pytest.mark.slow
@pytest.mark.parametrize("folder,system,method,mean", [t for t in TABLES if t[1] == "jellyfish"],
                         ids=lambda v: v.relative_to(PAGE).as_posix() if isinstance(v, Path) else str(v))
def test_jellyfish_page_figures_resimulate(folder: Path, system: str, method: str, mean: float) -> None:
    _check(folder, system, method, mean, tasks=1)


def test_the_page_has_tables_to_check() -> None:
    assert len(TABLES) > 100 and {t[1] for t in TABLES} >= {"kuramoto", "pendulum", "burgers", "swing39", "jellyfish"}


def _main_summaries() -> tuple[dict[str, dict], dict[str, Path]]:
    """Per system, the main comparison's stored summary and its folder on the page."""
    summaries, folders = {}, {}
    for path in sorted((PAGE / "units").glob("main-*.json")):
        data = json.loads(path.read_text())["data"]
        summaries[data["system"]], folders[data["system"]] = data["summary"], PAGE / path.stem
    return summaries, folders


def test_every_beats_in_the_pages_summary_passes_its_paired_test() -> None:
    """The summary as the page writes it from its own records: each "beats" re-tested on the
    saved per-task scores, and each execution of SEDC set only against methods of its own."""
    import re

    from comparisons import report as rep

    summaries, folders = _main_summaries()
    assert summaries
    text = rep.verdicts(summaries, folders)
    checked = 0
    for name, summary in summaries.items():
        line = next(x for x in text.splitlines() if x.startswith(f"- **{name}**"))
        body = line.split(" The true-model")[0]
        for part in re.split(r"(?:^|; )SEDC (?=as published|open loop|closed loop)", body.split("**: ", 1)[1]):
            if not part:
                continue
            ours = {"as published, open loop": "sedc-paper", "as published, closed loop": "sedc-paper-cl",
                    "open loop": "sedc", "closed loop": "sedc-cl"}[next(k for k in ("as published, open loop",
                                                                                    "as published, closed loop", "open loop",
                                                                                    "closed loop") if part.startswith(k))]
            for beaten in re.findall(r"beats ([^;]+)", part):
                for rival in re.findall(r"([a-z][a-z0-9-]+) \(", beaten):
                    assert rep.execution_of(rival) == rep.execution_of(ours), (name, ours, rival)
                    a = load_controls(folders[name] / "controls" / f"{ours}.npz")["target_loss"]
                    b = load_controls(folders[name] / "controls" / f"{rival}.npz")["target_loss"]
                    assert rep.paired_verdict(a, b)[0] == "beats", (name, ours, rival)
                    checked += 1
    assert checked > 0


def test_the_summarys_energy_ratios_are_the_records_to_three_figures() -> None:
    """Each "SEDC's energy against the oracle's" ratio in the summary equals the record's energy
    over the oracle's to three significant figures, however small (a ratio of 0.0038 once read
    "0.00×")."""
    import re

    from comparisons import report as rep

    summaries, _ = _main_summaries()
    text = rep.verdicts(summaries)
    labels = {v: k for k, v in rep.EXECUTIONS.items()}
    checked = 0
    for name, summary in summaries.items():
        ms = summary["methods"]
        if ms.get("oracle", {}).get("status") != "ok":
            continue
        line = next(x for x in text.splitlines() if x.startswith(f"- **{name}**"))
        tail = line.split("SEDC's energy against the oracle's ", 1)[1].split("): ", 1)[1].rstrip(".")
        for label, ratio in re.findall(r"((?:as published, )?(?:open|closed) loop) ([0-9.e+-]+)×", tail):
            m = labels[label]
            want = ms[m]["energy"] / ms["oracle"]["energy"]
            assert float(ratio) == pytest.approx(want, rel=5e-3), (name, m, ratio, want)
            checked += 1
    assert checked >= 8


def test_same_tasks_tolerates_another_cpus_round_off_only() -> None:
    """`report.same_tasks`: states equal up to 1e-14 of their scale (the jellyfish's tasks
    simulated on another CPU model) are the same tasks; another seed's, a shifted task or
    another count are not."""
    from comparisons import report

    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 300)) * 4.0
    assert report.same_tasks(a, a) and report.same_tasks(a, a + 4e-14 * rng.normal(size=a.shape))
    assert not report.same_tasks(a, rng.normal(size=a.shape) * 4.0)
    b = a.copy()
    b[3, 7] += 1e-6
    assert not report.same_tasks(a, b) and not report.same_tasks(a, a[:10])


def test_the_published_jellyfish_forms_are_paired_with_sedc_on_the_page() -> None:
    """The page's ``jellyfish-published`` unit ran on the ``jellyfish`` unit's tasks, so its
    findings set SEDC (that unit's) against each published form per task, and each verdict is
    the paired test's on the saved per-task scores."""
    from comparisons import report

    rec = json.loads((PAGE / "units" / "jellyfish-published.json").read_text())
    text = report._jellyfish_findings(rec["data"], PAGE / "jellyfish-published")
    ours = load_controls(PAGE / "jellyfish" / "100%" / "controls" / "sedc.npz")["target_loss"]
    for m in rec["data"]["rows"]["100%"]["methods"]:
        if m.startswith("sedc"):
            continue
        word, mean, se = report.paired_verdict(ours, load_controls(PAGE / "jellyfish-published" / "100%" / "controls" / f"{m}.npz")["target_loss"])
        assert f"| 100% | sedc | {m} | {word} | {mean:.3g} ± {se:.2g} |" in text, m


def test_the_reports_expected_minutes_are_the_pages_unit_times() -> None:
    """`report.EXPECTED_MINUTES` (the longest-first order of ``units_at_once`` and executors)
    is a copy of the page's ``timings.json``: every unit, to the tenth of a minute."""
    from comparisons import report

    units = json.loads((PAGE / "timings.json").read_text())["units"]
    assert set(report.EXPECTED_MINUTES) == set(units)
    for unit, seconds in units.items():
        assert report.EXPECTED_MINUTES[unit] == pytest.approx(seconds / 60, abs=0.051), unit
