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


def test_pair_columns_is_column_stack_every_element_and_dtype():
    """pair_columns(a, b) is np.column_stack([a, b]): the same values, shape, dtype (promoted where the
    columns differ) and C order, also for no rows."""
    from swarm_mav.control.cbf_rows import pair_columns

    rng = np.random.default_rng(2)
    a, b = rng.integers(-5, 10**12, size=300), rng.integers(0, 99, size=300).astype(np.int32)
    for u, w in ((a, a[::-1]), (a, b), (b, b), (a[:0], b[:0]), (a.astype(float), b)):
        got, want = pair_columns(u, w), np.column_stack([u, w])
        assert got.shape == want.shape and got.dtype == want.dtype and got.flags.c_contiguous
        assert np.array_equal(got, want)
    assert pair_columns(a, b).dtype == np.int64 and pair_columns(b, b).dtype == np.int32
