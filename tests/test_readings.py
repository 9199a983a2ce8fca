"""The report's readings: prose files whose every figure is filled from a unit's results."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

import dynamics
from comparisons import readings
from comparisons import report as rep
from dynamics.metrics import evaluate

PAGE = Path(__file__).resolve().parents[1] / "docs" / "results"


@pytest.mark.parametrize("unit", readings.units())
def test_every_reading_types_no_number_and_fills_from_its_unit(unit: str) -> None:
    """Each reading belongs to a report unit, holds no number outside its template fields (or
    beside a ``python`` command), and every field fills from the unit's record on the page."""
    assert unit in {u.name for u in rep.UNITS}
    version, template = readings.load(unit)
    assert len(version) == 12 and "{{" in template
    assert readings.untemplated_numbers(template) == []
    record_path = PAGE / "units" / f"{unit}.json"
    if record_path.exists():
        record = json.loads(record_path.read_text())
        text, missing = readings.fill(template, readings.namespace(record["data"], PAGE / unit))
        assert missing == [] and "{{" not in text and "[not in this run" not in text


def test_fields_fill_from_records_and_scores(tmp_path) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(4, seed=3)
    data = {"system": "oscillator", "summary": {"system": "oscillator", "params": system.params, "n_tasks": 4, "seed": 3,
                                                  "methods": {"sedc": {"target_loss": 1.234e-5, "energy": 2.0},
                                                              "pid": {"target_loss": 0.5, "energy": 0.0}}}}
    (tmp_path / "controls").mkdir()
    np.savez(tmp_path / "controls" / "sedc.npz", target_loss=np.array([1e-6, 2e-6, 3e-6, 4e-5]), energy=np.ones(4))
    np.savez(tmp_path / "controls" / "pid.npz", target_loss=np.array([0.4, 0.5, 0.6, 0.5]), energy=np.zeros(4))
    names = readings.namespace(data, tmp_path)
    text, missing = readings.fill("SEDC {{ m.sedc.target_loss }} (median {{ med('sedc') | .3g }}) {{ verdict('sedc', 'pid') }} "
                                  "PID, {{ below('sedc', 'pid') }} it; {{ m.pid.energy }}; zero {{ zero() | .4g }}; "
                                  "{{ m.nobody.energy }}.", names)
    zero = evaluate(system, y0, yf, np.zeros((4, system.horizon, 1)))["target_loss"].mean()
    assert text.startswith("SEDC 1.2e-5 (median 2.5e-6) beats PID, below it; 0.0; zero ")
    assert f"zero {readings.number(zero, '.4g')};" in text
    assert "[not in this run: m.nobody.energy]" in text and len(missing) == 1 and "nobody" in missing[0]
    assert [readings.number(x) for x in (115.3, 2.2e5, 1.2e-5, 0.34, 3)] == ["115", "2.2e5", "1.2e-5", "0.34", "3"]
    np.savez(tmp_path / "controls" / "copy.npz", target_loss=np.array([1e-6, 2e-6, 3e-6, 4e-5]), energy=np.ones(4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy warns and gives nan where no pair differs
        assert names["wilcoxon"]("sedc", "copy") == 1.0
    assert names["wilcoxon"]("sedc", "pid") == pytest.approx(scipy.stats.wilcoxon([1e-6, 2e-6, 3e-6, 4e-5], [0.4, 0.5, 0.6, 0.5]).pvalue)


def test_typed_numbers_are_found_unless_beside_their_command() -> None:
    found = readings.untemplated_numbers("it falls 190× here. It falls {{ x }}× there; the `10%` row is a label. "
                                         "A bench gives 3.0e-9 (`python bench/x.py`). swing39, O1 and u1 are names.")
    assert found == ["it falls 190× here."]
    assert readings.untemplated_numbers("σ = 0.1 on y_t") == ["σ = 0.1 on y_t"]


def test_reading_files_need_their_version_line(tmp_path) -> None:
    (tmp_path / "a.md").write_text("no header {{ 1 }}")
    with pytest.raises(ValueError, match="written for code version"):
        readings.load("a", tmp_path)
    assert readings.load("b", tmp_path) is None


def test_a_reading_of_another_code_version_says_so() -> None:
    record = json.loads((PAGE / "units" / "nonaffine.json").read_text())
    version, _ = readings.load("nonaffine")
    same = rep._reading("nonaffine", {**record, "code_version": version}, PAGE / "nonaffine")
    other = rep._reading("nonaffine", {**record, "code_version": "bbbbbbbbbbbb"}, PAGE / "nonaffine")
    assert "may no longer fit" in other and "may no longer fit" not in same
    assert f"{record['data']['summary']['methods']['sedc']['target_loss']:.2g}".replace("e-0", "e-") in same
    assert rep._reading("main-nowhere", record, PAGE) == ""


def test_readings_stay_outside_the_code_version() -> None:
    """Prose never changes a number: a reading file added (or edited) leaves `code_version` as it is."""
    import os

    before = rep.code_version()
    path = readings.FOLDER / f"zz-test-{os.getpid()}.md"  # no unit's name: nothing else reads it
    try:
        path.write_text("<!-- written for code version aaaaaaaaaaaa -->\nwords {{ 1 }}\n")
        assert rep.code_version() == before
    finally:
        path.unlink()


def test_main_table_lists_published_forms_first_and_the_papers_figures_beside_like_rows() -> None:
    from comparisons import methods as registry
    from comparisons import paper

    order = list(rep.FORMS)
    forms = [rep.form_of(m) for m in rep.MAIN_METHODS]
    assert rep.MAIN_METHODS[0] == "sedc-paper" and forms == sorted(forms, key=order.index)
    assert all(registry.lookup(m) is not None for m in rep.MAIN_METHODS)
    assert [rep.form_of(m) for m in ("sedc-paper-cl", "rdm", "sedc-cl", "rdm-toolkit", "bc", "learned-mpc", "nmpc")] == [
        "published", "published", "toolkit", "toolkit", "baseline", "learned-model", "true-model"]
    assert rep.paper_main("kuramoto", "sedc-paper") == rep.paper_main("kuramoto", "sedc") == paper.MAIN["kuramoto"]["sedc"]
    assert rep.paper_main("kuramoto", "decision-diffuser-toolkit") == paper.MAIN["kuramoto"]["decision-diffuser"]
    assert rep.paper_main("kuramoto", "decision-diffuser-cl") is None and rep.paper_main("swing39", "sedc") is None
    # RDM re-plans on the measured state in both forms: closed loop, beside the paper's RDM
    assert rep.execution_of("rdm-toolkit") == rep.execution_of("rdm") == "closed loop"
    assert rep.paper_main("kuramoto", "rdm-toolkit") == paper.MAIN["kuramoto"]["rdm"]
    unit = rep.select_units(("main-kuramoto",))[0]
    row = {"target_loss": 1e-5, "target_loss_se": 1e-6, "energy": 1.7, "energy_se": 0.1, "train_seconds": 1.0,
           "plan_seconds": 1.0, "status": "ok"}
    text = unit.render({"system": "kuramoto", "command": "c", "summary": {"n_tasks": 2, "train_size": 9, "methods": {
        "sedc-paper": row, "decision-diffuser-cl": row, "sedc": row}}})
    assert "| sedc-paper | as published | open loop | " in text and "| 8.9e-06 | 14.9 |" in text.split("| sedc-paper |")[1].split("\n")[0]
    assert "| decision-diffuser-cl | as published | closed loop | " in text
    assert "| — | — | — |" in text.split("| decision-diffuser-cl |")[1].split("\n")[0]
    assert "| sedc | toolkit planner | open loop | " in text


def test_sedc_as_published_meets_the_published_peers_and_the_toolkits_sedc_every_peer(tmp_path) -> None:
    rng = np.random.default_rng(1)
    per_task = {m: 1e-5 * (1 + rng.random(6)) for m in ("sedc-paper", "decision-diffuser", "decision-diffuser-toolkit", "sedc")}
    folder = tmp_path / "main-kuramoto"
    (folder / "controls").mkdir(parents=True)
    ms = {}
    for m, tl in per_task.items():
        np.savez(folder / "controls" / f"{m}.npz", target_loss=tl, energy=np.ones(6))
        ms[m] = {"status": "ok", "target_loss": float(tl.mean()), "energy": 1.0}
    line = next(x for x in rep.verdicts({"kuramoto": {"methods": ms}}, {"kuramoto": folder}).splitlines()
                if x.startswith("- **kuramoto**"))
    published, toolkit = line.split("; SEDC open loop")
    assert "SEDC as published, open loop" in published and "decision-diffuser (" in published
    assert "decision-diffuser-toolkit" not in published and "decision-diffuser-toolkit (" in toolkit


def test_code_version_reads_code_not_docstrings_or_comments() -> None:
    """`report.code_text`: what a docstring or comment says never enters the code version; a
    change to a statement, a string that is not a docstring, or a default does."""
    base = 'def f(a: int = 1) -> int:\n    """Doc: f(a) = a + 1."""\n    return a + 1  # add one\n\nX = "text"\n'
    same = ('"""Module doc, ü."""\n\n# a comment\ndef f(a: int = 1) -> int:\n    """Another doc\n    over two lines (ü)."""\n\n'
            '    return a + 1\nX = "text"   \n')
    assert rep.code_text(base) == rep.code_text(same) == 'def f(a: int = 1) -> int:\n    return a + 1\nX = "text"\n'
    for changed in (base.replace("a + 1", "a + 2"), base.replace('"text"', '"other"'), base.replace("= 1)", "= 2)")):
        assert rep.code_text(changed) != rep.code_text(base)


def test_zero_control_is_kept_beside_the_unit(tmp_path, monkeypatch) -> None:
    system = dynamics.make("oscillator")
    y0, yf = system.tasks(3, seed=2)
    first = rep.zero_control(system, y0, yf, tmp_path)
    expected = evaluate(system, y0, yf, np.zeros((3, system.horizon, 1)))["target_loss"]
    np.testing.assert_allclose(first, expected, rtol=1e-12)
    assert (tmp_path / "zero_control.json").exists()
    monkeypatch.setattr(rep, "evaluate", lambda *a, **k: pytest.fail("simulated again"))
    np.testing.assert_array_equal(rep.zero_control(system, y0, yf, tmp_path), first)
    with pytest.raises(pytest.fail.Exception, match="simulated again"):  # other tasks are not in the file: simulated
        rep.zero_control(system, y0, yf + 1.0, tmp_path)


def test_the_gsf_line_names_kept_and_discarded_rounds_per_model() -> None:
    """One label per model (``sedc`` and ``sedc-cl`` planned one model: identical rounds), a
    round kept when a fine-tuning step beat its starting weights or no check ran, discarded
    when ``best_step`` is 0; main tables, row experiments and the additions' rows alike."""
    kept = [{"round": 1, "best_step": 100, "finetune_steps": 200}]
    dropped = [{"round": 1, "best_step": 0, "finetune_steps": 200}]
    main = {"summary": {"methods": {"sedc": {"gsf": dropped}, "sedc-cl": {"gsf": dropped},
                                    "adaptdiffuser": {"gsf": kept}, "pid": {"target_loss": 1.0}}}}
    line = rep.gsf_line(main)
    assert "kept by adaptdiffuser (best at step 100 of 200)" in line
    assert "every round discarded by sedc/sedc-cl." in line
    rows = {"rows": {"10%": {"methods": {"sedc": {"gsf": kept + dropped}}},
                     "+ gsf": {"gsf": [{"round": 1, "best_step": None, "finetune_steps": 50}]}}}
    assert [label for label, _ in rep.gsf_models(rows)] == ["sedc at 10%", "+ gsf"]
    line = rep.gsf_line(rows)
    assert "sedc at 10% (1 of 2 rounds kept)" in line and "+ gsf (no validation check)" in line
    assert "discarded by" not in line
    assert rep.gsf_line({"summary": {"methods": {"pid": {"target_loss": 1.0}}}}) == ""


def test_the_pages_gsf_lines_are_its_records() -> None:
    """Every unit whose models ran GSF has the line `gsf_line` makes of its record on the page."""
    page = (PAGE / "README.md").read_text()
    checked = 0
    for path in sorted((PAGE / "units").glob("*.json")):
        line = rep.gsf_line(json.loads(path.read_text())["data"])
        if line:
            assert line.strip() in page, path.stem
            checked += 1
    assert checked >= 10


def test_change_words_a_ratio_as_percent_or_factor() -> None:
    from comparisons.tables import change

    assert change(0.133, 0.251) == "47.0 % lower"
    assert change(0.019, 0.0186) == "2.2 % higher"
    assert change(1.54e-7, 0.251) == "1.6e6× lower"  # not "100.0 % lower"
    assert change(0.5, 0.01) == "50× higher"
    assert change(2.5, 0.01) == "250× higher"
    assert change(3.0, 3.0) == "equal"
    for a, b in ((0.0, 1.0), (1.0, -1.0), (float("nan"), 1.0)):
        with pytest.raises(ValueError, match="positive finite"):
            change(a, b)


def test_rank_direction_is_the_side_of_the_signed_rank_test() -> None:
    """`readings.rank_direction` reads the side from the signed-rank sums, as the test's p
    does: nine equal pairs and eight lower give "lower" (the median of d would read 0), one
    large rise against fifteen small falls gives "lower" (the mean would read "higher"); no
    differing pair gives 0. W₊ − W₋ equals scipy's two-sided statistic's sign."""
    a, b = np.r_[np.ones(9), np.zeros(8)], np.ones(17)
    assert np.median(a - b) == 0 and readings.rank_direction(a, b) == -1
    a, b = np.r_[np.full(15, -0.01), 5.0], np.zeros(16)
    assert a.mean() > b.mean() and readings.rank_direction(a, b) == -1 and readings.rank_direction(b, a) == 1
    assert readings.rank_direction(np.ones(4), np.ones(4)) == 0
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.normal(size=12), rng.normal(size=12)
        d = x - y
        r = scipy.stats.rankdata(np.abs(d))
        assert readings.rank_direction(x, y) == np.sign(r[d > 0].sum() - r[d < 0].sum())
        assert readings.rank_direction(x, y) == -readings.rank_direction(y, x)


def test_score_helpers_leave_out_a_failed_methods_file(tmp_path) -> None:
    """A method that failed saves its controls without per-task scores: the page's medians and
    paired lines leave it out instead of failing on the missing scores."""
    (tmp_path / "controls").mkdir()
    np.savez(tmp_path / "controls" / "ok.npz", y0=np.zeros((3, 2)), yf=np.ones((3, 2)), u=np.zeros((3, 4, 1)),
             y=np.zeros((3, 5, 2)), target_loss=np.array([1.0, 2.0, 3.0]), energy=np.ones(3))
    np.savez(tmp_path / "controls" / "failed.npz", y0=np.zeros((3, 2)), yf=np.ones((3, 2)), u=np.zeros((3, 4, 1)))
    assert set(rep._scores(tmp_path, ["ok", "failed"])) == {"ok"}
    assert rep._medians(tmp_path, ["ok", "failed"]) == "Median target loss over the tasks (a mean can be carried by a few tasks): ok 2.\n"
    assert set(rep._scores(tmp_path, ["ok", "failed"], ("u",))) == {"ok", "failed"}
