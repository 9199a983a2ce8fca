"""`Trajectories`: a batch of state and control trajectories, saved atomically as .npz."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np


def file_mode() -> int:
    """The permission bits a plain ``open(path, "w")`` gives a new file: ``0o666`` less the
    process's umask (0644 under the usual umask 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _floats(a: Any) -> np.ndarray:
    """``a`` as an array: float32 and float64 (memory maps too) as they are, else float64."""
    arr = np.asanyarray(a)
    return arr if arr.dtype in (np.float32, np.float64) else np.asarray(a, dtype=np.float64)


def atomic_write(path: str | os.PathLike, write: Callable[[str], Any]) -> Path:
    """Write a file atomically: ``write(tmp)`` fills a temporary file in the same folder (the
    folder is created), which then replaces ``path`` by rename; on any error the temporary
    file is removed and ``path`` is untouched. The file gets the mode of a plainly written
    one (`file_mode`, not the temporary file's 0600), so every output of the toolkit has the
    same permissions. Returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


@dataclass(frozen=True)
class Trajectories:
    """A dataset of ``n`` trajectories.

    Attributes
    ----------
    y : (n, T+1, N) float64 (or float32)
        States, ``y[:, 0]`` the initial states; for a system that observes less than its
        solver state (`ControlSystem.observe`, the jellyfish) the observations.
    u : (n, T, M) float64 (or float32)
        Zero-order-hold controls that produced ``y``.
    x0 : (n, N_state) array or None
        The full solver states the trajectories start from, where ``y`` holds observations
        (None otherwise: then ``y[:, 0]`` is the start).

    float64 and float32 arrays are kept as they are (a large dataset stays float32 and may be
    memory-mapped); anything else is converted to float64.
    """

    y: np.ndarray
    u: np.ndarray
    x0: np.ndarray | None = None

    def __post_init__(self) -> None:
        y, u = _floats(self.y), _floats(self.u)
        if y.ndim != 3 or u.ndim != 3:
            raise ValueError(
                f"Trajectories needs y of shape (n, T+1, N) and u of shape (n, T, M); "
                f"got y {y.shape} and u {u.shape}"
            )
        if y.shape[0] != u.shape[0] or y.shape[1] != u.shape[1] + 1:
            raise ValueError(
                f"Trajectories needs y (n, T+1, N) to match u (n, T, M); got y {y.shape} and u {u.shape}"
            )
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "u", u)
        if self.x0 is not None:
            x0 = _floats(self.x0)
            if x0.ndim != 2 or x0.shape[0] != y.shape[0]:
                raise ValueError(f"Trajectories needs x0 of shape (n, N_state) with n = {y.shape[0]}; got {x0.shape}")
            object.__setattr__(self, "x0", x0)

    @property
    def starts(self) -> np.ndarray:
        """The full start states, ``(n, N_state)``: ``x0`` where held, else ``y[:, 0]``."""
        return self.y[:, 0] if self.x0 is None else self.x0

    def __len__(self) -> int:
        return self.y.shape[0]

    def __getitem__(self, index: object) -> "Trajectories":
        """Rows ``index`` (slice, integer array or boolean mask) as a new `Trajectories`; a
        slice gives views of the arrays (a memory map stays one), the others copies."""
        if isinstance(index, slice):
            return Trajectories(self.y[index], self.u[index], None if self.x0 is None else self.x0[index])
        idx = np.arange(len(self))[index]  # type: ignore[index]
        idx = np.atleast_1d(idx)
        return Trajectories(self.y[idx], self.u[idx], None if self.x0 is None else self.x0[idx])

    def subset(self, fraction: float, seed: int = 0) -> "Trajectories":
        """A random subset of ``max(1, round(fraction * n))`` trajectories, without replacement.

        ``fraction`` lies in ``(0, 1]``; the rows keep their original order.
        """
        if not 0.0 < float(fraction) <= 1.0:
            raise ValueError(f"fraction must lie in (0, 1]; got {fraction!r}")
        k = max(1, int(round(float(fraction) * len(self))))
        idx = np.sort(np.random.default_rng(seed).choice(len(self), size=k, replace=False))
        return self[idx]

    def concat(self, other: "Trajectories") -> "Trajectories":
        """These trajectories followed by ``other`` (same T, N, M)."""
        if (self.x0 is None) != (other.x0 is None):
            raise ValueError("concat needs both datasets with full start states x0, or neither")
        x0 = None if self.x0 is None else np.concatenate([self.x0, other.x0])
        return Trajectories(np.concatenate([self.y, other.y]), np.concatenate([self.u, other.u]), x0)

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``y``, ``u`` (and ``x0``) to an .npz file atomically (temporary file, then rename)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        extra = {} if self.x0 is None else {"x0": self.x0}
        atomic_write(path, lambda tmp: np.savez(tmp, y=self.y, u=self.u, **extra))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Trajectories":
        """Read a file written by `save` (never unpickles)."""
        with np.load(path, allow_pickle=False) as f:
            if "y" not in f or "u" not in f:
                raise ValueError(f"{path} holds {sorted(f.files)}; expected arrays 'y' and 'u'")
            return cls(f["y"], f["u"], f["x0"] if "x0" in f else None)
