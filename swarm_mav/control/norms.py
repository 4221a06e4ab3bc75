"""Row norms with np.linalg.norm(axis=1)'s own arithmetic (the square root of the sum of squares,
summed by add.reduce as it does), without its dispatch and checks: a hot-path cost at a few rows."""

from __future__ import annotations

import numpy as np

__all__ = ["row_norms"]


def row_norms(x: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """(M,) Euclidean norm of each row of x (M, n); (M, 1) with keepdims. Bit for bit
    np.linalg.norm(x, axis=1, keepdims=keepdims) for float64 x."""
    sq = x * x
    return np.sqrt(np.add.reduce(sq, axis=1, keepdims=True) if keepdims else np.add.reduce(sq, axis=1))
