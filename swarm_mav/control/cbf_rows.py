"""Row-wise dot products for the safety filter's hot paths. Pure numpy.

`dot_rows(a, b)` is np.einsum("ij,ij->i", a, b): the same function (np.einsum without its optimize
option hands its operands to numpy's C einsum as they are), called directly, without the Python
wrapper's argument handling, which costs about as much as the product itself on a few rows and the
filter calls it some sixty times a tick.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    from numpy._core.multiarray import c_einsum as _c_einsum
except ImportError:  # (another numpy's layout: its public einsum, the same arithmetic)
    _c_einsum = np.einsum

__all__ = ["dot_rows", "pair_columns"]


def dot_rows(a: Any, b: Any) -> np.ndarray:
    """(M,) each row of a (M, k) dotted with the same row of b (M, k): np.einsum("ij,ij->i", a, b)."""
    return _c_einsum("ij,ij->i", a, b)  # type: ignore[no-any-return]


def pair_columns(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(M, 2) of two (M,) columns: np.column_stack([first, second]), the same array (dtype, order), without
    its Python-level stacking, which costs several times the copy on the filter's few thousand pairs."""
    out = np.empty((len(first), 2), dtype=np.result_type(first, second))
    out[:, 0], out[:, 1] = first, second
    return out
