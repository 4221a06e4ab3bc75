"""`cbf_rows.dot_rows`: np.einsum("ij,ij->i")'s answer, every bit, called without its wrapper."""

from __future__ import annotations

import numpy as np

from swarm_mav.control.cbf_rows import dot_rows


def test_dot_rows_is_einsum_bit_for_bit_on_any_layout():
    """Contiguous rows, column slices of a wider array (the filter's [p, v, nominal] differences),
    signed zeros, NaN, Inf and huge values: the same bits as np.einsum, the same shape and dtype."""
    rng = np.random.default_rng(1)
    wide = rng.normal(size=(500, 9)) * np.logspace(-300, 300, 500)[:, None]
    wide[::7, 1] = -0.0
    wide[::11, 4] = np.nan
    wide[::13, 7] = np.inf
    for a, b in ((wide[:, :3], wide[:, 3:6]), (wide[:, 6:], wide[:, 6:]), (np.ascontiguousarray(wide[:, :3]),
                 -wide[:, 3:6].copy()), (wide[:0, :3], wide[:0, 3:6]), (wide[:, :2], wide[:, 7:])):
        got, want = dot_rows(a, b), np.einsum("ij,ij->i", a, b)
        assert got.shape == want.shape and got.dtype == want.dtype
        assert np.array_equal(got.view(np.int64), want.view(np.int64))
    assert np.isnan(dot_rows(wide[:, 3:6], wide[:, 3:6])).sum() > 10
