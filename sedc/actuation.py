"""How the controls move the state, estimated from the training data alone.

A learned controller may know its data and nothing else about the plant (no Jacobians or
``step`` probes of the true system), so SEDC reads the actuation structure that its additions
need from the training transitions ``(x_t, u_t, x_{t+1})``, states standardized per component:

* **Unactuated directions and the input rank r.** Least squares ``x_{t+1} ≈ A x_t + b``
  (controls left out), residual covariance ``R = Cov(x_{t+1} − A x_t − b)`` with eigenvalues
  ``λ_1 ≥ … ≥ λ_N``. The random controls of the data move the state in r directions; in the
  others the next state is (nearly) a function of the current one, and their residual
  variance is only what a linear fit leaves of the drift. ``r`` is the first index with a
  spectral gap ``λ_{r+1} < GAP λ_r`` and ``λ_{r+1} < FLOOR λ_1`` (`GAP` = 1e-3, `FLOOR` = 1e-4)
  below a resolved eigenvalue, ``λ_r > RESOLVED λ_1`` (1e-10: smaller ones are the rounding of
  the covariance), capped at M; no such gap means ``r = N`` (fully actuated). On the cards' data:
  pendulum 1 of 2, swing39 9 of 18, nonaffine_mimo, the oscillators and rank_deficient 1 of 2;
  kuramoto 8 of 8 and burgers 128 of 128 (its spectrum falls smoothly, without a gap). The
  eigenvectors of the N − r smallest eigenvalues are the transition constraints of
  `sedc.consistency`.
* **Input map.** Least squares of ``x_{t+1}`` on ``φ = [1, x_t, u_t, u_t ⊗ u_t, x_t ⊗ u_t]``
  (the quadratic terms for M ≤ `QUADRATIC_MAX`, the bilinear ones for N·M ≤ `BILINEAR_MAX`)
  gives a data model of the one-step input Jacobian ``Ĵ(x, u) = ∂x_{t+1}/∂u_t`` (N × M,
  standardized states per physical control unit), evaluated at `PROBES` training transitions.
* **Conditioning**: ``min σ_min(Ĵ)/σ_max(Ĵ)`` over the probes when r = N ≤ M, else 0: kuramoto
  well above 0.1, burgers far below (its random forcing is smooth, so the data barely excite,
  and cannot resolve, the strongly damped high wavenumbers).
* **Control null space**: with r < M, the M − r right singular vectors of Ĵ with the smallest
  singular values at the first probe, accepted only if at every probe ``‖Ĵ n‖ ≤ NULL_TOL ‖Ĵ‖``
  for each of them: then no transition of the data model depends on ``Nᵀ u``. rank_deficient:
  n = (1, −1)/√2; nonaffine_mimo's u1² − u2² moves its null direction with u, so none.

Everything is float64 NumPy; `ActuationStructure.tensors` stores it with a model's weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

#: Smallest ratio λ_{r+1}/λ_r of consecutive residual eigenvalues that still counts as no gap.
GAP = 1e-3
#: An unactuated direction's residual variance lies below this share of the largest.
FLOOR = 1e-4
#: Eigenvalues below this share of the largest are rounding, not a resolved direction.
RESOLVED = 1e-10
#: Training transitions at which the data model's input Jacobian is evaluated.
PROBES = 32
#: Largest M for quadratic control terms and N·M for bilinear state-control terms in the data model.
QUADRATIC_MAX, BILINEAR_MAX = 16, 256
#: Relative size below which the data model's response along a control direction counts as zero.
NULL_TOL = 1e-6


@dataclass(frozen=True)
class ActuationStructure:
    """The actuation structure of the data (see the module docstring).

    Attributes
    ----------
    rank : int
        r, the number of state directions the controls move in one step.
    conditioning : float
        σ_min/σ_max of the data model's input Jacobian (0 unless r = N ≤ M).
    null_space : (M, M − r) array or None
        Orthonormal control directions no transition depends on (physical units), or None.
    A : (N, N) array
        One-step linear drift in standardized coordinates, ``x_{t+1} ≈ A x_t + b``; (0, N)
        when not `dense`.
    b : (N,) array
    V : (N, N) array
        Residual eigenvectors, smallest variance first (the first N − r are the constraints);
        (N, 0) when not `dense`.
    spectrum : (N,) array
        Residual eigenvalues, largest first (the largest min(N, M + 1) when not `dense`).
    """

    rank: int
    conditioning: float
    null_space: np.ndarray | None
    A: np.ndarray
    b: np.ndarray
    V: np.ndarray
    spectrum: np.ndarray

    @property
    def state_dim(self) -> int:
        """N."""
        return int(self.b.shape[0])

    @property
    def fully_actuated(self) -> bool:
        """Whether the controls move every state direction in one step (r = N)."""
        return self.rank == self.state_dim

    @property
    def constraints_basis(self) -> np.ndarray:
        """``(N, N − r)``: the unactuated directions (the transition constraints' V)."""
        return self.V[:, : self.state_dim - self.rank]

    @property
    def dense(self) -> bool:
        """Whether ``A`` and ``V`` are held (see `estimate`'s ``dense``)."""
        return self.A.shape[0] == self.b.shape[0]

    @classmethod
    def estimate(cls, x: np.ndarray, u: np.ndarray, dense: bool = True) -> "ActuationStructure":
        """From standardized state trajectories ``x (n, T+1, N)`` and physical controls
        ``u (n, T, M)`` (float64).

        ``dense=False`` (for states too wide for the transition constraints, whose matrices
        would not be used) keeps only what r needs: the residual covariance's largest
        min(N, M + 1) eigenvalues (Lanczos, `scipy.sparse.linalg.eigsh`, instead of a full
        eigendecomposition), with ``A`` of shape (0, N) and ``V`` of shape (N, 0). r is the
        same either way: it is at most M, and the test of the module docstring reads only
        λ_1 … λ_{M+1} below that cap. The data model's input Jacobians are fitted only where
        the conditioning (r = N ≤ M) or the control null space (r < M) needs them."""
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        N, M = x.shape[-1], u.shape[-1]
        X0, X1, U = x[:, :-1].reshape(-1, N), x[:, 1:].reshape(-1, N), u.reshape(-1, M)
        A, b, vals, vecs = _drift(X0, X1, None if dense else min(N, M + 1))
        rank = min(_rank_from_spectrum(vals[::-1]), M)
        conditioning, null = 0.0, None
        if rank == N <= M or rank < M:
            jac = _input_jacobians(X0, U, X1, x[:, 0], u[:, 0])  # (P, N, M)
            if rank == N <= M:
                sv = np.linalg.svd(jac, compute_uv=False)
                conditioning = float((sv[:, -1] / np.maximum(sv[:, 0], 1e-300)).min())
            if rank < M:
                null = _null_space(jac, rank)
        if not dense:
            A, vecs = np.zeros((0, N)), np.zeros((N, 0))
        return cls(rank, conditioning, null, A, b, vecs, vals[::-1].copy())

    # ------------------------------------------------------------------ persistence
    def tensors(self) -> dict[str, torch.Tensor]:
        """Float64 tensors for a model's safetensors file (`from_tensors` reads them back)."""
        M = None if self.null_space is None else self.null_space.shape[0]
        null = np.zeros((0, 0)) if self.null_space is None else self.null_space
        return {
            "act_rank": torch.tensor([float(self.rank)], dtype=torch.float64),
            "act_conditioning": torch.tensor([self.conditioning], dtype=torch.float64),
            "act_null": torch.from_numpy(np.ascontiguousarray(null, dtype=np.float64)),
            "act_null_present": torch.tensor([0.0 if M is None else 1.0], dtype=torch.float64),
            "trans_A": torch.from_numpy(np.ascontiguousarray(self.A)),
            "trans_b": torch.from_numpy(np.ascontiguousarray(self.b)),
            "trans_V": torch.from_numpy(np.ascontiguousarray(self.V)),
            "trans_spectrum": torch.from_numpy(np.ascontiguousarray(self.spectrum)),
        }

    @classmethod
    def from_tensors(cls, t: dict[str, torch.Tensor]) -> "ActuationStructure":
        """Inverse of `tensors`."""
        n = lambda k: t[k].detach().cpu().double().numpy()  # noqa: E731
        null = n("act_null") if float(t["act_null_present"][0]) else None
        return cls(int(round(float(t["act_rank"][0]))), float(t["act_conditioning"][0]), null,
                   n("trans_A"), n("trans_b"), n("trans_V"), n("trans_spectrum"))


TENSOR_KEYS = ("act_rank", "act_conditioning", "act_null", "act_null_present", "trans_A", "trans_b", "trans_V", "trans_spectrum")


def _drift(X0: np.ndarray, X1: np.ndarray, top: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, b, eigenvalues ascending, eigenvectors)`` of the drift fit and its residual
    covariance: all of them, or (``top``) only the ``top`` largest."""
    N = X0.shape[1]
    D = np.concatenate([X0, np.ones_like(X0[:, :1])], axis=1)
    # normal equations through one LU solve: bit-for-bit reproducible, where a least-squares
    # driver need not be from call to call
    sol = np.linalg.solve(D.T @ D + 1e-12 * np.trace(D.T @ D) * np.eye(N + 1), D.T @ X1)  # (N+1, N)
    A, b = sol[:N].T, sol[N]
    res = X1 - X0 @ A.T - b
    cov = np.cov(res.T).reshape(N, N)
    if top is not None and top < N - 1:
        import scipy.sparse.linalg

        vals, vecs = scipy.sparse.linalg.eigsh(cov, k=top, which="LA", v0=np.ones(N))
        order = np.argsort(vals)
        vals, vecs = vals[order], vecs[:, order]
    else:
        vals, vecs = np.linalg.eigh(cov)
    return A, b, np.clip(vals, 0.0, None), vecs


def _rank_from_spectrum(vals: np.ndarray) -> int:
    """r of the module docstring from eigenvalues sorted largest first."""
    top = vals[0]
    if not top > 0:
        return 0
    for i in range(len(vals) - 1):
        if vals[i] <= RESOLVED * top:
            break
        if vals[i + 1] < GAP * vals[i] and vals[i + 1] < FLOOR * top:
            return i + 1
    return len(vals)


def _features(X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, list[tuple[str, int, int]]]:
    """``φ(x, u)`` of the data model and the role of every column."""
    N, M = X.shape[1], U.shape[1]
    cols, roles = [np.ones((len(X), 1)), X, U], [("1", -1, -1)] + [("x", i, -1) for i in range(N)] + [("u", j, -1) for j in range(M)]
    if M <= QUADRATIC_MAX:
        i, j = np.triu_indices(M)
        cols.append(U[:, i] * U[:, j])
        roles += [("uu", a, b) for a, b in zip(i, j)]
    if N * M <= BILINEAR_MAX:
        cols.append((X[:, :, None] * U[:, None, :]).reshape(len(X), N * M))
        roles += [("xu", a, b) for a in range(N) for b in range(M)]
    return np.concatenate(cols, axis=1), roles


def _input_jacobians(X0: np.ndarray, U: np.ndarray, X1: np.ndarray, xp: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``Ĵ (P, N, M)``: the data model's ∂x_{t+1}/∂u_t at the first transitions of `PROBES`
    trajectories (``xp (n, N)``, ``up (n, M)``)."""
    Phi, roles = _features(X0, U)
    G = Phi.T @ Phi
    W = np.linalg.solve(G + 1e-10 * np.trace(G) / len(G) * np.eye(len(G)), Phi.T @ X1)  # (F, N)
    P = min(PROBES, len(xp))
    xp, up = xp[:P], up[:P]
    N, M = X0.shape[1], U.shape[1]
    jac = np.zeros((P, N, M))
    for c, (kind, a, b) in enumerate(roles):
        w = W[c]  # (N,)
        if kind == "u":
            jac[:, :, a] += w
        elif kind == "uu":
            if a == b:
                jac[:, :, a] += 2 * up[:, a, None] * w
            else:
                jac[:, :, a] += up[:, b, None] * w
                jac[:, :, b] += up[:, a, None] * w
        elif kind == "xu":
            jac[:, :, b] += xp[:, a, None] * w
    return jac


def _null_space(jac: np.ndarray, rank: int) -> np.ndarray | None:
    """The control null space of the module docstring, or None."""
    _, _, vt = np.linalg.svd(jac[0])
    basis = vt[rank:].T  # (M, M - r)
    scale = np.linalg.norm(jac, axis=(1, 2))  # Frobenius norm per probe
    moved = np.linalg.norm(jac @ basis, axis=1)  # (P, M - r)
    if not (moved <= NULL_TOL * scale[:, None]).all():
        return None
    return basis
