"""The report's readings: one prose file per unit, every figure in it filled from the unit's results.

A reading is what a unit's figures mean and why, written by a person after looking at one run.
It lives in ``comparisons/readings/<unit>.md`` and never types a number of its own: every
figure is a *template field* ``{{ expression }}`` (or ``{{ expression | format }}``), evaluated
on the unit's record and saved per-task scores when the page is assembled, so a rerun updates
every figure. A number from elsewhere (a bench script, another command) may appear only in a
sentence that names the command in a code span starting with ``python``.

The file's first line is ``<!-- written for code version V -->``: the version of the run the
prose was written against. Its figures always fit the page; where V is not the unit's code
version, the page says the prose's words (which method is ahead, what a change does) were
written for another run and may no longer fit.

What a field can use (`namespace`):

* ``d``: the unit's record data (`Facts`: keys as attributes or items, ``d.summary.n_tasks``,
  ``d.rows['10%'].methods.sedc.energy``);
* ``m``: ``d.summary.methods`` where the unit has a summary, else ``d.methods`` or empty;
* ``scores(name, row=None, key="target_loss")``: the per-task array (B,) saved in
  ``<unit>/[row/]controls/<name>.npz``;
* ``mean``, ``med``: its mean and median; ``verdict(a, b, row=None)``: the page's paired test
  of a against b on the per-task target loss (`comparisons.report.paired_verdict`): "beats",
  "ties" or "loses to"; ``below(a, b, row=None)``: the same as "below", "level with", "above";
* ``wilcoxon(a, b, row=None, key="target_loss")``: the two-sided Wilcoxon signed-rank p of the
  per-task pairs (the additions tables' test); 1.0 where every pair is equal (two methods that
  plan the same controls: the test has no statistic there);
* ``zero(row=None)``: zero control's mean target loss on the unit's tasks;
* ``r``: ``d.rows`` (empty where the unit has no rows); ``paper``: `comparisons.paper`, the
  paper's figures;
* ``min``, ``max``, ``abs``, ``len``, ``round``, ``sorted``, ``next``, ``enumerate``, ``any``, ``all``, ``zip``,
  ``float``, ``int``, ``str``, ``np``, ``number`` (a field's own formatting, below) and
  ``change(a, b)`` (`comparisons.tables.change`: "47.0 % lower", "6.0e4× lower").

A float prints with two significant digits (``1.2e-5``, ``0.34``), an int as it is; ``|``
gives a Python format spec instead (``{{ x | .3g }}``, ``{{ 100 * r | .0f }}``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

#: Where the readings live, one ``<unit>.md`` per unit that has one.
FOLDER = Path(__file__).resolve().parent / "readings"

_FIELD = re.compile(r"\{\{(.*?)\}\}", re.S)
_HEADER = re.compile(r"\A<!--\s*written for code version\s+([0-9a-f]+)\s*-->\s*\n")
_CODE = re.compile(r"`[^`]*`")
#: A standalone number: digits not glued to a name (``swing39``, ``O1``, ``u1`` are names).
_NUMBER = re.compile(r"(?<![\w.^_{])[-+−]?\d+(?:[.,]\d+)*(?:[eE][-+−]?\d+)?(?![\w])")


class Facts:
    """Read-only attribute and item access to nested dicts and lists of a record:
    ``Facts(d).summary.methods['sedc'].target_loss``; leaves come back as they are."""

    __slots__ = ("_v",)

    def __init__(self, value: Any) -> None:
        self._v = value

    @staticmethod
    def wrap(value: Any) -> Any:
        """``value`` as a `Facts` when it is a dict or list, else as it is (a leaf)."""
        return Facts(value) if isinstance(value, (dict, list)) else value

    def __getattr__(self, name: str) -> Any:
        if isinstance(self._v, dict) and name in self._v:
            return Facts.wrap(self._v[name])
        raise AttributeError(name)

    def __getitem__(self, key: Any) -> Any:
        return Facts.wrap(self._v[key])

    def __contains__(self, key: Any) -> bool:
        return key in self._v

    def __iter__(self) -> Any:
        return iter(self._v) if isinstance(self._v, dict) else (Facts.wrap(x) for x in self._v)

    def __len__(self) -> int:
        return len(self._v)


def load(unit: str, folder: Path = FOLDER) -> tuple[str, str] | None:
    """``(version, template)`` of ``unit``'s reading, or None where it has none. Raises
    `ValueError` when the file lacks its ``<!-- written for code version V -->`` first line."""
    path = folder / f"{unit}.md"
    if not path.exists():
        return None
    text = path.read_text()
    head = _HEADER.match(text)
    if head is None:
        raise ValueError(f"{path}: expected a first line '<!-- written for code version V -->'")
    return head.group(1), text[head.end():].strip()


def units(folder: Path = FOLDER) -> list[str]:
    """The units that have a reading file."""
    return sorted(p.stem for p in folder.glob("*.md"))


def rank_direction(a: Any, b: Any) -> int:
    """The side the two-sided Wilcoxon signed-rank test of the pairs (a_i, b_i) measures: with
    d = a − b, the equal pairs dropped (as `scipy.stats.wilcoxon` drops them) and the ranks
    R_i of |d_i| (ties averaged), −1 where W₋ = Σ_{d<0} R_i exceeds W₊ = Σ_{d>0} R_i (a lower
    than b), +1 where W₊ exceeds W₋, 0 where they are equal or no pair differs. ``a``, ``b``:
    per-task scores (B,). A median of d would read 0 where most pairs are equal, and a mean
    can be carried by one task, against the rank sums the test's p value comes from."""
    import scipy.stats

    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d = d[d != 0]
    if d.size == 0:
        return 0
    r = scipy.stats.rankdata(np.abs(d))
    w = float(r[d > 0].sum() - r[d < 0].sum())
    return int(np.sign(w))


def number(x: Any, spec: str | None = None) -> str:
    """A field's text: ``spec`` applied where given; else a float with two significant digits
    (``0.34``, ``1.2e-5``; 115 for a value from 100 to 10 000, ``2.2e5`` above), a bool or int
    as it is, anything else by `str`. Exponents lose their ``+`` and leading zeros."""
    if spec:
        return _exponent(format(x, spec))
    if not isinstance(x, (float, np.floating)):
        return str(x)
    if not np.isfinite(x) or x == 0:
        return str(x)
    if 100 <= abs(x) < 1e4:
        return f"{x:.0f}"
    return _exponent(f"{x:.1e}" if abs(x) < 1e-3 or abs(x) >= 1e4 else f"{x:.2g}")


def _exponent(text: str) -> str:
    return re.sub(r"e([+-])0*(\d)", lambda g: "e" + ("-" if g.group(1) == "-" else "") + g.group(2), text)


def namespace(data: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The names a template field may use, for a unit whose record data is ``data`` and whose
    run left its files in ``folder`` (see the module docstring)."""
    from . import paper, report, tables

    d = Facts(data)
    methods = (data.get("summary") or {}).get("methods") or (data.get("methods") if isinstance(data.get("methods"), dict) else {})

    def scores(name: str, row: str | None = None, key: str = "target_loss") -> np.ndarray:
        saved = report._scores(folder / row if row is not None else folder, [name], (key,))
        if name not in saved:
            raise KeyError(f"no saved controls of {name}" + (f" in row {row}" if row is not None else ""))
        return np.asarray(saved[name][key], dtype=np.float64)

    def mean(name: str, row: str | None = None, key: str = "target_loss") -> float:
        return float(scores(name, row, key).mean())

    def med(name: str, row: str | None = None, key: str = "target_loss") -> float:
        return float(np.median(scores(name, row, key)))

    def verdict(a: str, b: str, row: str | None = None) -> str:
        return report.paired_verdict(scores(a, row), scores(b, row))[0]

    def below(a: str, b: str, row: str | None = None) -> str:
        return {"beats": "below", "ties": "level with", "loses to": "above", "not tested": "not paired with"}[verdict(a, b, row)]

    def zero(row: str | None = None) -> float:
        base = data.get("summary") or data
        if row is not None:
            base = {**data, **data["rows"][row]}
        seeds = base.get("seeds") or data.get("seeds")
        seed = base.get("seed", seeds[0] if seeds else 0)
        return report._zero_control({"system": base["system"], "params": base.get("params", {}),
                                     "n_tasks": base.get("n_tasks", data.get("n_tasks")), "seed": seed},
                                    folder / row if row is not None else folder)

    def wilcoxon(a: str, b: str, row: str | None = None, key: str = "target_loss") -> float:
        import scipy.stats

        x, y = scores(a, row, key), scores(b, row, key)
        if np.array_equal(x, y):  # no pair differs: no evidence of a difference (scipy gives nan)
            return 1.0
        return float(scipy.stats.wilcoxon(x, y).pvalue)

    def lower(a: str, b: str, row: str | None = None, key: str = "target_loss") -> bool:
        return rank_direction(scores(a, row, key), scores(b, row, key)) < 0

    return {"d": d, "m": Facts(methods), "r": Facts(data.get("rows") or {}), "scores": scores, "mean": mean, "med": med,
            "verdict": verdict, "below": below, "wilcoxon": wilcoxon, "lower": lower, "zero": zero, "paper": paper,
            "min": min, "max": max, "abs": abs, "len": len, "round": round, "sorted": sorted, "next": next, "enumerate": enumerate, "any": any,
            "all": all, "zip": zip, "float": float, "int": int, "str": str, "number": number, "np": np,
            "change": tables.change}


def fill(template: str, names: dict[str, Any]) -> tuple[str, list[str]]:
    """``template`` with every ``{{ expression [| spec] }}`` replaced by its value on
    ``names``; returns the text and the fields that could not be filled (each printed in the
    text as ``[not in this run: expression]``)."""
    missing: list[str] = []

    def one(match: re.Match[str]) -> str:
        body = match.group(1).strip()
        expr, spec = body, None
        if " | " in body:
            expr, spec = (s.strip() for s in body.rsplit(" | ", 1))
        try:
            # the project's own template files; imports stay possible for what numpy loads lazily
            value = eval(expr, {"__builtins__": {"__import__": __import__}, **names})  # noqa: S307
            return number(value, spec)
        except Exception as exc:  # a field this run's results cannot fill
            missing.append(f"{expr}: {type(exc).__name__}: {exc}")
            return f"[not in this run: {expr}]"

    return _FIELD.sub(one, template), missing


def untemplated_numbers(template: str) -> list[str]:
    """The sentences of ``template`` that hold a number typed in: outside every template field
    and code span, in a sentence that names no ``python`` command in a code span. Empty for a
    reading whose figures all come from its unit's results or sit beside their command."""
    text = _FIELD.sub("FIELD", _HEADER.sub("", template))
    out = []
    for sentence in re.split(r"(?<=[.;:!?])\s+", text):
        spans = _CODE.findall(sentence)
        if any(s.strip("`").startswith("python ") for s in spans):
            continue
        if _NUMBER.search(_CODE.sub("", sentence)):
            out.append(sentence.strip())
    return out
