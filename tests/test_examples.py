"""The teaching examples: each script runs with ``--smoke``, saves a labelled PNG, and has a
docs page that names the command that made its figure."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))
DOCS = ROOT / "docs" / "examples"
#: Category axes, whose ticks are names rather than quantities.
CATEGORICAL = {"method"}


def _labels(path: Path) -> tuple[str, list[dict[str, str]]]:
    """The figure title and the axes' titles and labels stored by `comparisons.plots.save_figure`."""
    with Image.open(path) as im:
        assert im.size[0] > 100 and im.size[1] > 100
        assert len(set(np.asarray(im.convert("L")).ravel().tolist())) > 5, f"{path.name} looks blank"
        return im.text.get("Title", ""), json.loads(im.text["Axes"])


def _check_figure(path: Path) -> None:
    assert path.exists() and path.stat().st_size > 0, f"{path} missing or empty"
    title, axes = _labels(path)
    assert title, f"{path.name} has no title"
    assert axes, f"{path.name} has no axes"
    for a in axes:
        assert a["title"], f"{path.name}: an axes without a title ({a})"
        for key in ("xlabel", "ylabel"):
            label = a[key]
            assert label, f"{path.name}: axes {a['title']!r} has no {key}"
            assert "[" in label or label in CATEGORICAL, f"{path.name}: {key} {label!r} of {a['title']!r} has no unit"


def test_every_issue_example_is_present() -> None:
    assert [p.name[:2] for p in EXAMPLES] == [f"{i:02d}" for i in range(1, 9)]


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_smoke_run(script: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "SEDC_CACHE_DIR": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, str(script), "--smoke", "--out", str(out)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    seconds = time.perf_counter() - start
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert seconds < 120, f"{script.name} --smoke took {seconds:.0f} s"
    assert not re.search(r"\bnan\b", proc.stdout, re.IGNORECASE), f"{script.name} printed NaN:\n{proc.stdout}"
    _check_figure(out / f"{script.stem}.png")
    assert not list(tmp_path.glob("*.png")), "the figure must go to --out, not to the current folder"


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_docs_page(script: Path) -> None:
    page = DOCS / f"{script.stem}.md"
    assert page.exists(), f"missing docs page {page.relative_to(ROOT)}"
    text = page.read_text()
    command = f"python examples/{script.name} --out docs/examples"
    assert command in text, f"{page.name} does not name the command {command!r}"
    assert "$" in text, f"{page.name} has no equations"
    assert re.search(r"\d+(\.\d+)?\s*s\b", text), f"{page.name} does not quote the measured run time"
    figure = f"{script.stem}.png"
    assert f"]({figure})" in text, f"{page.name} does not link its figure {figure}"
    _check_figure(DOCS / figure)
