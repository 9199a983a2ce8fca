"""Trainings kept on disk, so that runs on the same data share them (the report's units).

`harness.run_method` shares a training between methods of one run through a mapping ``key ->
(model, train_seconds, label, simulated_trajectories)`` keyed by the models' `training_key`
and `initial_training_key` (``sedc-cl`` takes the weights of ``sedc``). A `TrainingStore`
extends that mapping to a folder: what one run trains is saved there (`sedc.SEDC.save`), and
a later run that would train the same model on the same data loads it instead. Sharing
changes no number: a model is only found under the exact conditions that make a training
repeat itself bit for bit, so the loaded model is the one the run would train.

An entry's name is the SHA-256 of

* the training key (system, parameters, preset, seed and every training field),
* the training data (`data_digest`: the bytes, dtype and shape of ``y``, ``u`` and ``x0``),
* the ``version`` the store was opened with (the report's `code_version`),
* the machine (`executors.machine_name`: CPU model, vector instructions, PyTorch version),
  NumPy's version and the number of torch threads (the kernels a training ran on).

Each entry is a folder ``<name>/`` holding the saved model and ``entry.json`` (the key in
full, the class that loads it, the training's seconds and simulated trajectories, the method
that trained it and ``origin``, the run it came from). A folder is written under a temporary
name and renamed into place, so a reader never sees half an entry; when two processes train
the same model at once, the first rename wins and the other's copy is dropped. An entry that
does not load (removed files, another class, a key that does not match) is treated as missing
and trained again, and the new training replaces it. The folder may be deleted at any time;
entries of other versions are never read.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

import dynamics

#: What one entry of a training mapping holds: (model, train_seconds, label, simulated trajectories).
Entry = tuple[Any, float, str, int]


def data_digest(data: dynamics.Trajectories) -> str:
    """SHA-256 (hex) of a dataset: for ``y``, ``u`` and ``x0`` (if any) in turn, the array's
    dtype, shape and C-ordered bytes. Equal digests mean equal training data."""
    h = hashlib.sha256()
    for name in ("y", "u", "x0"):
        a = getattr(data, name, None)
        if a is None:
            h.update(f"{name}:none;".encode())
            continue
        a = np.ascontiguousarray(a)
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _conditions() -> dict[str, Any]:
    """The machine-side conditions of a training (see the module docstring)."""
    import torch

    from .executors import machine_name

    return {"machine": machine_name(), "numpy": np.__version__, "torch_threads": torch.get_num_threads()}


class TrainingStore:
    """A folder of trainings shared between runs (see the module docstring).

    ``folder``: where the entries live (created on the first save). ``version``: the code
    version the entries belong to (the report passes `report.code_version`); entries of
    another version are never found. A store pickles as its folder and version, so a spawned
    worker of the same machine reads and writes the same entries."""

    def __init__(self, folder: str | os.PathLike, version: str) -> None:
        if not isinstance(version, str) or not version:
            raise ValueError(f"TrainingStore needs a non-empty version string; got {version!r}")
        self.folder, self.version = Path(folder), version

    def __repr__(self) -> str:
        return f"TrainingStore({str(self.folder)!r}, version={self.version!r})"

    def name(self, key: str, digest: str) -> str:
        """The entry name of training ``key`` on data of digest ``digest`` in this process."""
        blob = json.dumps({"key": key, "data": digest, "version": self.version, **_conditions()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:32]

    def load(self, key: str, digest: str, system: dynamics.ControlSystem) -> Entry | None:
        """The entry of ``key`` on ``digest``'s data, its model loaded for ``system``; None if
        there is none, or it does not load or match."""
        folder = self.folder / self.name(key, digest)
        try:
            meta = json.loads((folder / "entry.json").read_text())
            module, _, qualname = meta["class"].partition(":")
            cls = getattr(importlib.import_module(module), qualname)
            model = cls.load(folder / "model", system)
            if meta["key"] != key or key not in (model.training_key(), model.initial_training_key()):
                return None
            return model, float(meta["train_seconds"]), f"{meta['label']} of {meta['origin']}", int(meta["simulated_trajectories"])
        except Exception:  # noqa: BLE001 - a missing or unreadable entry is trained again
            return None

    def save(self, key: str, digest: str, entry: Entry, origin: str, system: dynamics.ControlSystem | None = None) -> bool:
        """Keep ``entry`` (a fitted model with ``save`` and a class-level ``load``) as the
        training ``key`` on ``digest``'s data; ``origin`` names the run it came from. Returns
        whether it is on disk now (False: the model cannot be saved, or the folder cannot be
        written; the run goes on without it). An entry already there is kept if it loads for
        ``system`` (or when ``system`` is None), and replaced if it does not (a damaged
        entry: moved aside, the new one renamed into its place, the old one removed)."""
        model, seconds, label, sims = entry
        cls = type(model)
        if not (hasattr(model, "save") and hasattr(cls, "load")):
            return False
        target = self.folder / self.name(key, digest)
        damaged = False
        if target.exists():
            if system is None or self.load(key, digest, system) is not None:
                return (target / "entry.json").is_file()
            damaged = True
        tmp = aside = None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=self.folder, prefix=".tmp-"))
            model.save(tmp / "model")
            meta = {"key": key, "class": f"{cls.__module__}:{cls.__qualname__}", "train_seconds": float(seconds),
                    "label": label, "origin": origin, "simulated_trajectories": int(sims), "version": self.version,
                    **_conditions()}
            (tmp / "entry.json").write_text(json.dumps(meta, indent=1))
            if damaged:
                aside = Path(tempfile.mkdtemp(dir=self.folder, prefix=".damaged-")) / "entry"
                os.rename(target, aside)
            os.rename(tmp, target)  # a folder already there (another process was first) makes this fail
            tmp = None
            return True
        except Exception:  # noqa: BLE001 - the store is an optimisation; a run never fails for it
            return (target / "entry.json").is_file()
        finally:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            if aside is not None:
                shutil.rmtree(aside.parent, ignore_errors=True)

    def trainings(self, system: dynamics.ControlSystem, data: dynamics.Trajectories, origin: str) -> "Trainings":
        """The training mapping of one run on ``data`` (`harness.run_method`'s ``trained``),
        backed by this store; ``origin`` names the run in the entries it saves."""
        return Trainings(self, system, data, origin)


class Trainings(dict):
    """`harness.run_method`'s ``trained`` mapping for one run on one dataset, backed by a
    `TrainingStore`: a key missing here is looked up in the store (and kept here once
    loaded); every entry set here is saved to the store. A plain dict behaves the same
    without the store."""

    def __init__(self, store: TrainingStore, system: dynamics.ControlSystem, data: dynamics.Trajectories, origin: str) -> None:
        super().__init__()
        self.store, self.system, self.origin = store, system, origin
        self.digest = data_digest(data)

    def __contains__(self, key: object) -> bool:
        if dict.__contains__(self, key):
            return True
        if not isinstance(key, str):
            return False
        entry = self.store.load(key, self.digest, self.system)
        if entry is None:
            return False
        dict.__setitem__(self, key, entry)
        return True

    def __setitem__(self, key: str, entry: Entry) -> None:
        dict.__setitem__(self, key, entry)
        self.store.save(key, self.digest, entry, self.origin, self.system)


_ACTIVE: list[TrainingStore] = []


@contextlib.contextmanager
def sharing(store: TrainingStore | None) -> Iterator[TrainingStore | None]:
    """Within the block, every `harness.compare` (and `harness.CompareRun`) built without a
    ``trainings`` argument shares its trainings through ``store`` (None: no store). The
    report wraps each unit in it, so that every experiment inside shares without a keyword
    of its own."""
    _ACTIVE.append(store)
    try:
        yield store
    finally:
        _ACTIVE.pop()


def active() -> TrainingStore | None:
    """The store of the innermost `sharing` block, or None outside any."""
    return _ACTIVE[-1] if _ACTIVE else None


def origin_of(store: TrainingStore, out: str | os.PathLike | None, label: str) -> str:
    """How a run names itself in the entries it saves: its output folder relative to the
    folder that holds ``store`` (``main-kuramoto``, ``ablate-kuramoto/100%``), else ``label``."""
    if out is not None:
        try:
            return Path(os.path.abspath(out)).relative_to(Path(os.path.abspath(store.folder)).parent).as_posix()
        except ValueError:
            pass
    return label
