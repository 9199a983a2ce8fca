"""Transition constraints of an underactuated system, learned from data, and the projection of a
state plan onto them.

With M controls acting on an N-dimensional state through an input map of rank r < N, one
step can move the state freely only in r directions; in the other ``c = N − r`` the next state
is (nearly) a function of the current one. For a mechanical system whose controls act on the
accelerations these are kinematic rows: under zero-order hold a control that adds the
acceleration ``a`` moves ``θ̇`` by ``dt·a`` and ``θ`` by ``(dt²/2)·a`` (to leading order), so the
control-free combination is, to O(dt³), the trapezoidal rule
``θ_{t+1} − θ_t = (dt/2)(θ̇_t + θ̇_{t+1})``, not the Euler step ``θ_{t+1} = θ_t + dt·θ̇_t``
(whose error contains ``(dt²/2)·a``). No form is assumed: the rows are fitted from the data as
below, linear in the state. A diffused state plan need not satisfy them, and the inverse
model, trained on consistent transitions only, turns a violation into a control the plant
cannot follow (the plan ends at the target, the plant does not) or into a large one.

`sedc.actuation.ActuationStructure.estimate` learns the constraints from the training
transitions in standardized state coordinates ``x``: least squares ``x_{t+1} ≈ A x_t + b``
(controls left out), then the residual covariance ``R = Cov(x_{t+1} − A x_t − b)``; its ``c``
eigenvectors of smallest eigenvalue, ``V (N, c)``, are the directions the random controls of the
data did not move. The constraints on a plan ``x_0 … x_T`` are

    Vᵀ (x_{t+1} − A x_t − b) = 0,   t = 0 … T−1,

``T·c`` linear equations ``G z = h`` in the interior states ``z = (x_1, …, x_{T−1})`` (the
start and target stay inpainted). `TransitionConstraints.project` returns the nearest plan
(Euclidean, standardized units) that satisfies them::

    z ← z − Gᵀ (G Gᵀ)⁺ (G z − h).

For a linear system the constraints are exact, and energy descent on projected plans
converges to the minimum-energy trajectory among the dynamically feasible ones.
"""

from __future__ import annotations

import numpy as np
import torch


class TransitionConstraints:
    """``Vᵀ(x_{t+1} − A x_t − b) = 0`` (see the module docstring) with its projector for horizon T.

    Parameters
    ----------
    A : (N, N) tensor
        One-step linear map in standardized coordinates (row convention ``x_{t+1} = A x_t + b``).
    b : (N,) tensor
    V : (N, c) tensor
        Constrained directions, ``c ≥ 1``.
    horizon : int
        T, the number of transitions of a plan.
    """

    def __init__(self, A: torch.Tensor, b: torch.Tensor, V: torch.Tensor, horizon: int) -> None:
        N, c = V.shape
        if A.shape != (N, N) or b.shape != (N,) or c < 1:
            raise ValueError(f"TransitionConstraints needs A (N, N), b (N,), V (N, c >= 1); got {tuple(A.shape)}, "
                             f"{tuple(b.shape)}, {tuple(V.shape)}")
        self.A, self.b, self.V, self.T = A.double(), b.double(), V.double(), int(horizon)
        T = self.T
        # G: (T c) x ((T-1) N). Row block t holds  Vᵀ on x_{t+1}  and  −VᵀA on x_t.
        G = torch.zeros(T * c, (T - 1) * N, dtype=torch.float64)
        VA = self.V.T @ self.A
        for t in range(T):
            if t + 1 <= T - 1:
                G[t * c:(t + 1) * c, t * N:(t + 1) * N] = self.V.T
            if t >= 1:
                G[t * c:(t + 1) * c, (t - 1) * N:t * N] = -VA
        Gn = G.numpy()
        self.K = torch.from_numpy(Gn.T @ np.linalg.pinv(Gn @ Gn.T, rcond=1e-10)).float()  # ((T-1) N, T c)

    def residual(self, x: torch.Tensor) -> torch.Tensor:
        """``Vᵀ(x_{t+1} − A x_t − b)`` of plans ``x (B, T+1, N)``: ``(B, T, c)``."""
        A, b, V = (m.to(device=x.device, dtype=x.dtype) for m in (self.A, self.b, self.V))
        return (x[:, 1:] - x[:, :-1] @ A.T - b) @ V

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """The nearest plan satisfying the constraints, start ``x[:, 0]`` and end ``x[:, T]``
        unchanged: ``(B, T+1, D) -> (B, T+1, D)``; only the first N channels are states and
        move."""
        N = self.V.shape[0]
        y = x[..., :N]
        r = self.residual(y).reshape(x.shape[0], -1)  # G z − h, (B, T c)
        dz = (r @ self.K.to(device=x.device, dtype=x.dtype).T).reshape(x.shape[0], self.T - 1, N)
        out = x.clone()
        out[:, 1:-1, :N] = y[:, 1:-1] - dz
        return out
