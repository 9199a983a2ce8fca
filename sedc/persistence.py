"""Saving and loading `sedc.SEDC` models: a folder with ``config.json`` and ``model.safetensors``.

``config.json`` holds the format tag, the system (name and parameters), shapes, preset, seed,
every config field, the training history, a subclass's own settings, and the SHA-256 of the
weights file. ``model.safetensors`` holds every weight (``denoiser.…``, ``inverse.…``, a
subclass's networks), the normalization statistics (``stats.…``) and the actuation structure
estimated from the data (``stats.act_…``, ``stats.trans_…``). Both are written atomically;
loading never unpickles, checks the weights file against its recorded hash, the system
against the saved one, and every tensor's name and shape against the configuration.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from safetensors.torch import load_file, save_file

import dynamics
from dynamics.data import atomic_write

from .actuation import TENSOR_KEYS, ActuationStructure
from .config import to_json_text

if TYPE_CHECKING:  # pragma: no cover
    from .model import SEDC

FORMAT = "sedc-2"
#: Normalization statistics stored with every model (beside the actuation structure's tensors).
STATS = ("y_mean", "y_std", "u_mean", "u_std", "f_mean", "f_std", "data_energy")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save(model: "SEDC", folder: str | os.PathLike) -> Path:
    """Write the model into ``folder`` (created if missing; a path that is a file raises
    ValueError)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"SEDC.save needs a folder; {folder} is a file")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"SEDC.save cannot create the folder {folder}: {exc}") from exc
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state().items()}
    tensors.update({f"stats.{k}": v.detach().cpu().contiguous() for k, v in model.stats.items()})
    tensors.update({f"stats.{k}": v.contiguous() for k, v in model.actuation.tensors().items()})
    atomic_write(folder / "model.safetensors", lambda p: save_file(tensors, p))
    meta = {**model._meta(), "weights_sha256": _sha256(folder / "model.safetensors")}
    text = to_json_text(meta)
    atomic_write(folder / "config.json", lambda p: Path(p).write_text(text))
    return folder


def read_meta(folder: str | os.PathLike) -> dict[str, Any]:
    """config.json of a saved model; ValueError when the folder is not one."""
    folder = Path(folder)
    cfg_path, w_path = folder / "config.json", folder / "model.safetensors"
    if not cfg_path.is_file() or not w_path.is_file():
        raise ValueError(f"{folder} must hold config.json and model.safetensors written by SEDC.save")
    try:
        meta = json.loads(cfg_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{cfg_path} is not a readable JSON file: {exc}") from exc
    if meta.get("format") != FORMAT:
        raise ValueError(f"{cfg_path} has format {meta.get('format')!r}; expected {FORMAT!r}")
    return meta


def _check_method(cls: type, meta: dict[str, Any], folder: Path) -> None:
    tag = getattr(cls, "METHOD_TAG", None)
    if meta.get("method") != tag:
        raise ValueError(f"{folder / 'config.json'} holds method {meta.get('method') or 'sedc'!r}; "
                         f"{cls.__name__}.load expects {tag or 'sedc'!r}")


def load(cls: type["SEDC"], folder: str | os.PathLike, system: dynamics.ControlSystem | None = None) -> "SEDC":
    """Rebuild a model of class ``cls`` written by `save` (see the module docstring)."""
    folder = Path(folder)
    meta = read_meta(folder)
    _check_method(cls, meta, folder)
    w_path = folder / "model.safetensors"
    if _sha256(w_path) != meta.get("weights_sha256"):
        raise ValueError(f"{w_path} does not match the SHA-256 recorded in config.json: the weights file was "
                         "changed or corrupted after SEDC.save")
    saved = meta["system"]
    if system is None:
        if saved["name"] not in dynamics.names():
            raise ValueError(f"the model was trained on a hand-built system {saved['name']!r}; pass it as system=")
        system = dynamics.make(saved["name"], **saved["params"])
    shape = (system.observation_dim, system.control_dim, system.horizon)
    want = (meta["state_dim"], meta["control_dim"], meta["horizon"])
    if system.name != saved["name"] or shape != want or json.loads(json.dumps(system.params)) != saved["params"]:
        raise ValueError(
            f"the weights in {folder} are for {saved['name']} {saved['params']} with (N, M, T) = {want}; "
            f"got {system.name} {system.params} with (N, M, T) = {shape}"
        )
    model = cls._from_meta(system, meta)
    try:
        tensors = load_file(str(w_path), device=str(model.device))
    except Exception as exc:  # safetensors raises its own error types for malformed files
        raise ValueError(f"{w_path} is not a readable safetensors file: {exc}") from exc
    stats = {k[6:]: v for k, v in tensors.items() if k.startswith("stats.")}
    weights = {k: v for k, v in tensors.items() if not k.startswith("stats.")}
    expected = model.state()
    bad = [k for k in expected if k not in weights or tuple(weights[k].shape) != tuple(expected[k].shape)]
    if bad or set(weights) != set(expected) or set(stats) != set(STATS) | set(TENSOR_KEYS):
        raise ValueError(f"{w_path} does not match the saved configuration (mismatched tensors: {', '.join(bad[:5]) or 'extra keys'})")
    model.restore(weights)
    model.stats = {k: stats[k].to(torch.float64) for k in STATS}
    model.actuation = ActuationStructure.from_tensors({k: stats[k] for k in TENSOR_KEYS})
    model._constraints_cache = None
    model.history = meta["history"]
    model.simulated_trajectories = int(meta["history"].get("simulated_trajectories", 0))
    model.fitted = True
    return model
