"""row_norms against np.linalg.norm, bit for bit: the jump rule, the safety saturation and the cbf
filter use it in place of norm and must give the same floats."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_mav.control.norms import row_norms


@pytest.mark.parametrize("m", [1, 3, 6, 1000])
@pytest.mark.parametrize("n", [2, 3])
def test_row_norms_are_linalg_norms_bit_for_bit(m: int, n: int) -> None:
    rng = np.random.default_rng(m * 10 + n)
    x = rng.normal(size=(m, n)) * rng.choice([1e-300, 1.0, 1e150], size=(m, 1))
    x[0, 0] = np.nan if m > 3 else x[0, 0]
    assert np.array_equal(row_norms(x), np.linalg.norm(x, axis=1), equal_nan=True)
    assert np.array_equal(row_norms(x, keepdims=True), np.linalg.norm(x, axis=1, keepdims=True), equal_nan=True)
    assert row_norms(x).shape == (m,) and row_norms(x, keepdims=True).shape == (m, 1)
