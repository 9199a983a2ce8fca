"""Linear time-invariant systems ``dy/dt = A y + B u`` and the `rank_deficient` card."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

from .base import ControlSystem


class LinearSystem(ControlSystem):
    """Continuous-time LTI system ``dy/dt = A y + B u`` with zero-order-hold controls.

    `simulate` integrates with the shared RK4 scheme (``substeps`` steps per interval) like
    every ODE card; `discretize` gives the exact ZOH matrices ``(A_d, B_d)`` with
    ``y_{t+1} = A_d y_t + B_d u_t``, ``A_d = e^{A dt}``, ``B_d = int_0^dt e^{A s} ds B``.
    The two agree to RK4's error, O(h^4) with ``h = dt / substeps``.

    Data distribution (for a hand-built system as for the linear cards):
    ``y0 ~ U(-1, 1)^N`` and ``u ~ N(0, I)`` per interval.

    Parameters
    ----------
    A : (N, N) array, B : (N, M) array
        Continuous-time matrices (units: 1/s and state-units per control-unit per s).
    dt : float
        Control interval in seconds.
    horizon : int
        Number of control intervals T.
    substeps : int
        RK4 steps per interval of `simulate` (10, as on every ODE card); ``params`` records it.
    """

    name = "linear"

    def __init__(self, A: Any, B: Any, dt: float = 0.1, horizon: int = 20, substeps: int = 10) -> None:
        A = np.array(A, dtype=np.float64)
        B = np.array(B, dtype=np.float64)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be a square (N, N) matrix; got shape {A.shape}")
        if B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise ValueError(f"B must have shape ({A.shape[0]}, M) to match A; got shape {B.shape}")
        if not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise ValueError("A and B must be finite")
        _check_timing(dt, horizon, substeps)
        A.setflags(write=False)
        B.setflags(write=False)
        self.A, self.B = A, B
        self.state_dim, self.control_dim = A.shape[0], B.shape[1]
        self.dt, self.horizon, self.substeps = float(dt), int(horizon), int(substeps)
        self.params = {"A": A.tolist(), "B": B.tolist(), "dt": self.dt, "horizon": self.horizon, "substeps": self.substeps}

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """``f(y, u) = A y + B u`` on rows: ``y A^T + u B^T``."""
        return ns.matmul(y, ns.const(self.A.T, y)) + ns.matmul(u, ns.const(self.B.T, y))

    def discretize(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretization ``(A_d, B_d)``.

        ``expm([[A, B], [0, 0]] * dt) = [[A_d, B_d], [0, I]]`` (Van Loan's block formula).
        """
        n, m = self.state_dim, self.control_dim
        blk = np.zeros((n + m, n + m))
        blk[:n, :n], blk[:n, n:] = self.A, self.B
        E = scipy.linalg.expm(blk * self.dt)
        return E[:n, :n].copy(), E[:n, n:].copy()

    def to_statespace(self) -> Any:
        """The continuous-time `control.StateSpace` ``(A, B, C=I, D=0)`` of python-control."""
        import control

        return control.ss(self.A, self.B, np.eye(self.state_dim), np.zeros((self.state_dim, self.control_dim)))

    @classmethod
    def from_statespace(cls, ss: Any, dt: float = 0.1, horizon: int = 20) -> "LinearSystem":
        """Build from a continuous-time python-control model: a `control.StateSpace` (its A and
        B) or a `control.TransferFunction` (realised with ``control.ss``, whose state
        coordinates it then uses).

        ``dt`` is the control interval and ``horizon`` the number T of intervals. C and D are
        not used: the toolkit's controllers act on the full state y. A discrete-time model
        (``ss.dt`` > 0 or ``True``) is refused with a ``ValueError``: its A is A_d, and
        reading it as the continuous A would simulate expm(A_d dt) instead. Convert it with
        `from_discrete` (the exact inverse of the zero-order hold), which round-trips:
        ``LinearSystem.from_discrete(ss.A, ss.B, dt=ss.dt).discretize()`` gives back
        ``(ss.A, ss.B)`` to rounding error.
        """
        import control

        if isinstance(ss, control.TransferFunction):
            ss = control.ss(ss)
        if not isinstance(ss, control.StateSpace):
            raise ValueError(f"from_statespace needs a control.StateSpace or control.TransferFunction; got {type(ss).__name__}")
        timebase = ss.dt
        if timebase is not None and not (timebase == 0 and not isinstance(timebase, bool)):
            sampling = "an unspecified sampling time (dt=True)" if timebase is True else f"dt = {timebase} s"
            raise ValueError(
                f"from_statespace needs a continuous-time model; got a discrete-time one with {sampling}. "
                "LinearSystem is continuous time with zero-order-hold controls; convert the discrete model with "
                "dynamics.LinearSystem.from_discrete(ss.A, ss.B, dt=ss.dt, horizon=...), the exact inverse of the "
                "zero-order hold, or pass the continuous model it was sampled from"
            )
        return cls(np.asarray(ss.A), np.asarray(ss.B), dt=dt, horizon=horizon)

    @classmethod
    def from_discrete(cls, Ad: Any, Bd: Any, dt: float, horizon: int = 20) -> "LinearSystem":
        """The continuous-time system whose zero-order-hold discretization over ``dt`` is
        ``y_{t+1} = A_d y_t + B_d u_t``.

        Inverse of Van Loan's block formula: ``[[A, B], [0, 0]] = logm([[A_d, B_d], [0, I]]) / dt``
        (principal matrix logarithm). It exists as a real matrix when A_d has no eigenvalue on
        the closed negative real axis (none ≤ 0); otherwise no continuous LTI system with
        zero-order hold over ``dt`` produces A_d, and ``ValueError`` says so. The result
        round-trips: ``discretize()`` returns ``(A_d, B_d)`` to rounding error (checked, to
        1e-8 relative).
        """
        Ad, Bd = np.array(Ad, dtype=np.float64), np.array(Bd, dtype=np.float64)
        if Ad.ndim != 2 or Ad.shape[0] != Ad.shape[1] or Bd.ndim != 2 or Bd.shape[0] != Ad.shape[0]:
            raise ValueError(f"from_discrete needs Ad (N, N) and Bd (N, M); got Ad {Ad.shape} and Bd {Bd.shape}")
        _check_timing(dt, horizon, 10)
        eig = np.linalg.eigvals(Ad)
        bad = eig[(np.abs(eig.imag) <= 1e-12 * max(1.0, np.abs(eig).max())) & (eig.real <= 0)]
        if bad.size:
            raise ValueError(
                f"from_discrete: A_d has eigenvalue(s) {', '.join(f'{v.real:.3g}' for v in bad)} on the closed negative "
                "real axis, so it has no real matrix logarithm: no continuous LTI system with zero-order hold gives "
                "it (a sampled system never has a zero or negative real eigenvalue)"
            )
        n, m = Bd.shape
        blk = np.eye(n + m)
        blk[:n, :n], blk[:n, n:] = Ad, Bd
        L = scipy.linalg.logm(blk) / float(dt)
        L = np.real_if_close(L, tol=1e6)
        if np.iscomplexobj(L):
            raise ValueError("from_discrete: the matrix logarithm of [[A_d, B_d], [0, I]] is not real")
        system = cls(L[:n, :n], L[:n, n:], dt=dt, horizon=horizon)
        Ad2, Bd2 = system.discretize()
        scale = max(1.0, np.abs(Ad).max(), np.abs(Bd).max())
        if not (np.abs(Ad2 - Ad).max() <= 1e-8 * scale and np.abs(Bd2 - Bd).max() <= 1e-8 * scale):
            raise ValueError("from_discrete: the continuous system found does not reproduce (A_d, B_d); "
                             "A_d is too ill-conditioned for the matrix logarithm")
        return system

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n, self.state_dim))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.standard_normal((n, self.horizon, self.control_dim))


def _check_timing(dt: float, horizon: int, substeps: int) -> None:
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds; got {dt!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a positive int; got {horizon!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps must be a positive int; got {substeps!r}")


class RankDeficient(LinearSystem):
    """`rank_deficient`: ``dy/dt = A y + B u`` with ``A = [[0, 1], [-1, -0.5]]`` and
    ``B = [[0, 0], [1, 1]]`` (rank 1: only ``u1 + u2`` acts, so the least-norm control
    splits ``u1 = u2``). T = 20, dt = 0.1 s; data ``y0 ~ U(-1, 1)^2``, ``u ~ N(0, I)``."""

    name = "rank_deficient"

    def __init__(self, dt: float = 0.1, horizon: int = 20) -> None:
        super().__init__([[0.0, 1.0], [-1.0, -0.5]], [[0.0, 0.0], [1.0, 1.0]], dt=dt, horizon=horizon)
        self.params = {"dt": self.dt, "horizon": self.horizon}
