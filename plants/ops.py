"""Math namespaces that let one dynamics definition evaluate on numpy arrays and CasADi symbols.

A plant's right-hand side is written against the small :class:`Ops` protocol below, on lists of
scalar components. :data:`NUMPY` evaluates it on arrays batched over a leading axis; :func:`casadi_ops`
evaluates it on CasADi ``SX``/``MX`` scalars, which is how linearisation and the MPC model are built
from the same code that simulates the plant.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Ops(Protocol):
    """The operations a plant definition may use beyond ``+ - * /`` and ``**``."""

    def sin(self, x: Any) -> Any:
        """Element-wise sine."""

    def cos(self, x: Any) -> Any:
        """Element-wise cosine."""

    def clip(self, x: Any, low: float, high: float) -> Any:
        """Element-wise ``min(max(x, low), high)``."""


class _NumpyOps:
    def sin(self, x: Any) -> Any:
        return np.sin(x)

    def cos(self, x: Any) -> Any:
        return np.cos(x)

    def clip(self, x: Any, low: float, high: float) -> Any:
        return np.clip(x, low, high)


class _CasadiOps:
    def __init__(self) -> None:
        import casadi

        self._ca = casadi

    def sin(self, x: Any) -> Any:
        return self._ca.sin(x)

    def cos(self, x: Any) -> Any:
        return self._ca.cos(x)

    def clip(self, x: Any, low: float, high: float) -> Any:
        return self._ca.fmin(self._ca.fmax(x, low), high)


NUMPY: Ops = _NumpyOps()
"""Evaluates plant definitions on numpy arrays (any batch shape)."""

_CASADI: _CasadiOps | None = None


def casadi_ops() -> Ops:
    """Return the CasADi namespace (CasADi is imported on first use only)."""
    global _CASADI
    if _CASADI is None:
        _CASADI = _CasadiOps()
    return _CASADI
