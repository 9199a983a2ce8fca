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
    y : (n, T+1, N) float64
        States, ``y[:, 0]`` the initial states.
    u : (n, T, M) float64
        Zero-order-hold controls that produced ``y``.
    """

    y: np.ndarray
    u: np.ndarray

    def __post_init__(self) -> None:
        y = np.asarray(self.y, dtype=np.float64)
        u = np.asarray(self.u, dtype=np.float64)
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

    def __len__(self) -> int:
        return self.y.shape[0]

    def __getitem__(self, index: object) -> "Trajectories":
        """Rows ``index`` (slice, integer array or boolean mask) as a new `Trajectories`."""
        idx = np.arange(len(self))[index]  # type: ignore[index]
        idx = np.atleast_1d(idx)
        return Trajectories(self.y[idx], self.u[idx])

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
        return Trajectories(np.concatenate([self.y, other.y]), np.concatenate([self.u, other.u]))

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``y`` and ``u`` to an .npz file atomically (temporary file, then rename)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        atomic_write(path, lambda tmp: np.savez(tmp, y=self.y, u=self.u))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Trajectories":
        """Read a file written by `save` (never unpickles)."""
        with np.load(path, allow_pickle=False) as f:
            if "y" not in f or "u" not in f:
                raise ValueError(f"{path} holds {sorted(f.files)}; expected arrays 'y' and 'u'")
            return cls(f["y"], f["u"])
