"""The array namespace a system's right-hand side is written in: one ``rhs`` for NumPy, torch
and CasADi.

Every system writes its vector field once, as ``rhs(y, u, ns)`` on 2-D arrays ``y`` of
shape ``(B, N)`` and ``u`` of shape ``(B, M)``, and must return ``dy/dt`` of shape
``(B, N)``. It uses Python arithmetic (``+ - * / **``), slicing of columns (``y[:, 0:1]``,
which keeps the 2-D shape) and the operations of ``ns`` below. The simulator calls it with
`NumpyOps` or `TorchOps` (batched, float64; torch keeps autograd), ``casadi_step`` with
`CasadiOps` on a ``(1, N)`` symbolic row, so an MPC optimises exactly the model the
simulator integrates. Writing ``np.sin`` instead of ``ns.sin`` breaks the torch and CasADi
paths: always go through ``ns``.

Operations (each namespace has all of them, with the same meaning):

* elementwise, one argument: ``sin cos tan arcsin arccos arctan sinh cosh tanh exp log
  log1p sqrt abs sign square`` (radians; ``log`` natural; ``sign(0) = 0``);
* elementwise, two or three arguments: ``arctan2(a, b)`` (the angle of the point (b, a), in
  (−π, π]), ``minimum(a, b)``, ``maximum(a, b)``, ``clip(x, lo, hi)`` (``lo``, ``hi``
  numbers);
* structure: ``cat([a, b, ...])`` (join columns, ``(B, n1) + (B, n2) -> (B, n1 + n2)``),
  ``sum(x)`` (row sums, ``(B, n) -> (B, 1)``), ``matmul(a, b)`` (matrix product,
  ``(B, n) @ (n, k) -> (B, k)``), ``const(array, like)`` (a NumPy constant in the namespace
  and on the device/dtype of ``like``, for ``matmul`` with a fixed matrix).

Example, a pendulum with a saturating actuator ``u_max tanh(u / u_max)``::

    def rhs(self, y, u, ns):
        th, om = y[:, 0:1], y[:, 1:2]
        torque = self.u_max * ns.tanh(u[:, 0:1] / self.u_max)
        return ns.cat([om, -self.g * ns.sin(th) + torque])

`namespace_of(x)` gives the namespace of an array, to call an ``rhs`` by hand.
"""

from __future__ import annotations

from typing import Any, Sequence

import casadi as ca
import numpy as np
import torch

#: Elementwise functions of one argument that every namespace provides.
UNARY: tuple[str, ...] = ("sin", "cos", "tan", "arcsin", "arccos", "arctan", "sinh", "cosh", "tanh", "exp", "log",
                          "log1p", "sqrt", "abs", "sign", "square")
#: Elementwise functions of several arguments: ``arctan2(a, b)``, ``minimum(a, b)``,
#: ``maximum(a, b)``, ``clip(x, lo, hi)``.
BINARY: tuple[str, ...] = ("arctan2", "minimum", "maximum", "clip")
#: Structural operations: ``cat``, ``sum``, ``matmul``, ``const``.
STRUCTURE: tuple[str, ...] = ("cat", "sum", "matmul", "const")


class NumpyOps:
    """NumPy namespace (float64 arrays of shape (B, ...))."""

    name = "numpy"
    sin, cos, tan = staticmethod(np.sin), staticmethod(np.cos), staticmethod(np.tan)
    arcsin, arccos, arctan = staticmethod(np.arcsin), staticmethod(np.arccos), staticmethod(np.arctan)
    sinh, cosh, tanh = staticmethod(np.sinh), staticmethod(np.cosh), staticmethod(np.tanh)
    exp, log, log1p, sqrt = staticmethod(np.exp), staticmethod(np.log), staticmethod(np.log1p), staticmethod(np.sqrt)
    abs, sign, square = staticmethod(np.abs), staticmethod(np.sign), staticmethod(np.square)
    arctan2, minimum, maximum = staticmethod(np.arctan2), staticmethod(np.minimum), staticmethod(np.maximum)

    @staticmethod
    def clip(x: Any, lo: float, hi: float) -> Any:
        return np.clip(x, lo, hi)

    @staticmethod
    def cat(xs: Sequence[Any]) -> Any:
        return np.concatenate(xs, axis=-1)

    @staticmethod
    def sum(x: Any) -> Any:
        return np.sum(x, axis=-1, keepdims=True)

    @staticmethod
    def matmul(a: Any, b: Any) -> Any:
        return a @ b

    @staticmethod
    def const(value: np.ndarray, like: Any) -> Any:
        return value


def _tensor_pair(a: Any, b: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Both arguments as tensors, a number taking the dtype and device of the tensor."""
    like = a if isinstance(a, torch.Tensor) else b
    cast = lambda x: x if isinstance(x, torch.Tensor) else torch.as_tensor(x, dtype=like.dtype, device=like.device)  # noqa: E731
    return cast(a), cast(b)


class TorchOps:
    """torch namespace; constants follow the dtype and device of ``like``; differentiable."""

    name = "torch"
    sin, cos, tan = staticmethod(torch.sin), staticmethod(torch.cos), staticmethod(torch.tan)
    arcsin, arccos, arctan = staticmethod(torch.asin), staticmethod(torch.acos), staticmethod(torch.atan)
    sinh, cosh, tanh = staticmethod(torch.sinh), staticmethod(torch.cosh), staticmethod(torch.tanh)
    exp, log, log1p, sqrt = staticmethod(torch.exp), staticmethod(torch.log), staticmethod(torch.log1p), staticmethod(torch.sqrt)
    abs, sign, square = staticmethod(torch.abs), staticmethod(torch.sign), staticmethod(torch.square)

    @staticmethod
    def arctan2(a: Any, b: Any) -> Any:
        return torch.atan2(*_tensor_pair(a, b))

    @staticmethod
    def minimum(a: Any, b: Any) -> Any:
        return torch.minimum(*_tensor_pair(a, b))

    @staticmethod
    def maximum(a: Any, b: Any) -> Any:
        return torch.maximum(*_tensor_pair(a, b))

    @staticmethod
    def clip(x: Any, lo: float, hi: float) -> Any:
        return torch.clamp(x, lo, hi)

    @staticmethod
    def cat(xs: Sequence[Any]) -> Any:
        return torch.cat(list(xs), dim=-1)

    @staticmethod
    def sum(x: Any) -> Any:
        return torch.sum(x, dim=-1, keepdim=True)

    @staticmethod
    def matmul(a: Any, b: Any) -> Any:
        return a @ b

    @staticmethod
    def const(value: np.ndarray, like: Any) -> Any:
        value = np.asarray(value)
        if not value.flags.writeable:
            value = value.copy()
        return torch.as_tensor(value, dtype=like.dtype, device=like.device)


class CasadiOps:
    """CasADi namespace on symbolic rows of shape (1, N) (SX or MX)."""

    name = "casadi"
    sin, cos, tan = staticmethod(ca.sin), staticmethod(ca.cos), staticmethod(ca.tan)
    arcsin, arccos, arctan = staticmethod(ca.asin), staticmethod(ca.acos), staticmethod(ca.atan)
    sinh, cosh, tanh = staticmethod(ca.sinh), staticmethod(ca.cosh), staticmethod(ca.tanh)
    exp, log, log1p, sqrt = staticmethod(ca.exp), staticmethod(ca.log), staticmethod(ca.log1p), staticmethod(ca.sqrt)
    abs, sign = staticmethod(ca.fabs), staticmethod(ca.sign)
    arctan2, minimum, maximum = staticmethod(ca.atan2), staticmethod(ca.fmin), staticmethod(ca.fmax)

    @staticmethod
    def square(x: Any) -> Any:
        return x * x

    @staticmethod
    def clip(x: Any, lo: float, hi: float) -> Any:
        return ca.fmin(ca.fmax(x, lo), hi)

    @staticmethod
    def cat(xs: Sequence[Any]) -> Any:
        return ca.horzcat(*xs)

    @staticmethod
    def sum(x: Any) -> Any:
        return ca.sum2(x)

    @staticmethod
    def matmul(a: Any, b: Any) -> Any:
        return ca.mtimes(a, b)

    @staticmethod
    def const(value: np.ndarray, like: Any) -> Any:
        return ca.DM(np.atleast_2d(value))


#: The three namespaces, by name.
NAMESPACES: dict[str, type] = {"numpy": NumpyOps, "torch": TorchOps, "casadi": CasadiOps}


def namespace_of(x: Any) -> type:
    """The namespace for array ``x``: `TorchOps` for a tensor, `CasadiOps` for a CasADi
    SX/MX/DM, else `NumpyOps` (NumPy arrays, lists, numbers)."""
    if isinstance(x, torch.Tensor):
        return TorchOps
    if isinstance(x, (ca.SX, ca.MX, ca.DM)):
        return CasadiOps
    return NumpyOps
