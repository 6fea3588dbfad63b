import numpy as np
import pytest

from bopdist_eval.arrays import nonzero_2d


@pytest.mark.parametrize("shape, density", [((128, 3000), 0.001), ((64, 3000), 0.9), ((7, 5), 0.5), ((0, 4), 0.5),
                                            ((3, 0), 0.5), ((1, 1), 1.0)])
def test_nonzero_2d_is_numpys_nonzero(shape, density):
    mask = np.random.default_rng(1).random(shape) < density
    rows, columns = nonzero_2d(mask)
    expected_rows, expected_columns = np.nonzero(mask)
    assert rows.dtype == columns.dtype == np.int64
    np.testing.assert_array_equal(rows, expected_rows)
    np.testing.assert_array_equal(columns, expected_columns)


def test_nonzero_2d_refuses_other_ranks():
    with pytest.raises(ValueError, match="2-D"):
        nonzero_2d(np.ones(4, dtype=bool))
