"""The former home of the array namespaces; they live in the public `dynamics.ops` now.

Kept so that code written against ``dynamics._backend`` keeps working.
"""

from .ops import CasadiOps, NumpyOps, TorchOps

__all__ = ["CasadiOps", "NumpyOps", "TorchOps"]
