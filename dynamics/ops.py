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

from typing import Any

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
    """NumPy namespace (float64 arrays of shape (B, ...)).

    The elementwise functions that are one library call are attached from `_LIBRARY`
    below the classes; the class body holds the rest."""

    name = "numpy"
    clip = staticmethod(lambda x, lo, hi: np.clip(x, lo, hi))
    cat = staticmethod(lambda xs: np.concatenate(xs, axis=-1))
    sum = staticmethod(lambda x: np.sum(x, axis=-1, keepdims=True))
    matmul = staticmethod(lambda a, b: a @ b)
    const = staticmethod(lambda value, like: value)


def _tensor_pair(a: Any, b: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Both arguments as tensors, a number taking the dtype and device of the tensor."""
    like = a if isinstance(a, torch.Tensor) else b
    cast = lambda x: x if isinstance(x, torch.Tensor) else torch.as_tensor(x, dtype=like.dtype, device=like.device)  # noqa: E731
    return cast(a), cast(b)


class TorchOps:
    """torch namespace; constants follow the dtype and device of ``like``; differentiable.

    The elementwise functions that are one library call are attached from `_LIBRARY`
    below the classes; the class body holds the rest."""

    name = "torch"
    arctan2 = staticmethod(lambda a, b: torch.atan2(*_tensor_pair(a, b)))
    minimum = staticmethod(lambda a, b: torch.minimum(*_tensor_pair(a, b)))
    maximum = staticmethod(lambda a, b: torch.maximum(*_tensor_pair(a, b)))
    clip = staticmethod(lambda x, lo, hi: torch.clamp(x, lo, hi))
    cat = staticmethod(lambda xs: torch.cat(list(xs), dim=-1))
    sum = staticmethod(lambda x: torch.sum(x, dim=-1, keepdim=True))
    matmul = staticmethod(lambda a, b: a @ b)

    @staticmethod
    def const(value: np.ndarray, like: Any) -> Any:
        """``value`` (an array) as a tensor of ``like``'s dtype and device (a read-only array is copied
        first, as torch cannot wrap one)."""
        value = np.asarray(value)
        if not value.flags.writeable:
            value = value.copy()
        return torch.as_tensor(value, dtype=like.dtype, device=like.device)


class CasadiOps:
    """CasADi namespace on symbolic rows of shape (1, N) (SX or MX).

    The elementwise functions that are one library call are attached from `_LIBRARY`
    below the classes; the class body holds the rest."""

    name = "casadi"
    square = staticmethod(lambda x: x * x)
    clip = staticmethod(lambda x, lo, hi: ca.fmin(ca.fmax(x, lo), hi))
    cat = staticmethod(lambda xs: ca.horzcat(*xs))
    sum = staticmethod(lambda x: ca.sum2(x))
    matmul = staticmethod(lambda a, b: ca.mtimes(a, b))
    const = staticmethod(lambda value, like: ca.DM(np.atleast_2d(value)))


#: The functions that are one library call in a namespace: name -> (NumPy, torch, CasADi)
#: function names (None where the class above defines its own).
_LIBRARY: dict[str, tuple[str | None, str | None, str | None]] = {
    "sin": ("sin", "sin", "sin"), "cos": ("cos", "cos", "cos"), "tan": ("tan", "tan", "tan"),
    "arcsin": ("arcsin", "asin", "asin"), "arccos": ("arccos", "acos", "acos"), "arctan": ("arctan", "atan", "atan"),
    "sinh": ("sinh", "sinh", "sinh"), "cosh": ("cosh", "cosh", "cosh"), "tanh": ("tanh", "tanh", "tanh"),
    "exp": ("exp", "exp", "exp"), "log": ("log", "log", "log"), "log1p": ("log1p", "log1p", "log1p"),
    "sqrt": ("sqrt", "sqrt", "sqrt"), "abs": ("abs", "abs", "fabs"), "sign": ("sign", "sign", "sign"),
    "square": ("square", "square", None), "arctan2": ("arctan2", None, "atan2"),
    "minimum": ("minimum", None, "fmin"), "maximum": ("maximum", None, "fmax"),
}
for _name, _names in _LIBRARY.items():
    for _ns, _lib, _fn in zip((NumpyOps, TorchOps, CasadiOps), (np, torch, ca), _names):
        if _fn is not None:
            setattr(_ns, _name, staticmethod(getattr(_lib, _fn)))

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
