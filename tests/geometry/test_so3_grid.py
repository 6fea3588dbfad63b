"""The HEALPix SO(3) grid: exact cell map, nesting, equal volumes."""

import numpy as np
import pytest

from bopdist_eval.geometry.rotations import random_rotations
from bopdist_eval.geometry.so3_grid import cell_count, cell_to_rotation, rotation_to_cell


# Every cell of levels 0-4 in `make test`; levels 5 and 6 (2.4 M and 18.9 M cells, ~50 s) are exhaustive
# checks behind the slow marker (random cells of every level are checked by test_cells_nest).
@pytest.mark.parametrize("k", [*range(5), pytest.param(5, marks=pytest.mark.slow), pytest.param(6, marks=pytest.mark.slow)])
def test_every_cell_centre_maps_to_its_own_index(k):
    assert cell_count(k) == 72 * 8 ** k
    for start in range(0, cell_count(k), 1_000_000):
        index = np.arange(start, min(start + 1_000_000, cell_count(k)))
        centres = cell_to_rotation(index, k)
        np.testing.assert_array_equal(rotation_to_cell(centres, k), index)


@pytest.mark.parametrize("k", range(1, 7))
def test_cells_nest(k):
    rng = np.random.default_rng(k)
    index = rng.integers(cell_count(k), size=20_000)
    assert np.array_equal(rotation_to_cell(cell_to_rotation(index, k), k - 1), index // 8)
    R = random_rotations(20_000, rng)
    assert np.array_equal(rotation_to_cell(R, k) // 8, rotation_to_cell(R, k - 1))


@pytest.mark.parametrize("k, per_cell", [(1, 200), (2, 40)])
def test_uniform_rotations_fill_cells_equally(k, per_cell):
    rng = np.random.default_rng(100 + k)
    cells = cell_count(k)
    counts = np.bincount(rotation_to_cell(random_rotations(cells * per_cell, rng), k), minlength=cells)
    # Pearson chi-square against equal expected counts (cells - 1 degrees of freedom): within 5 sigma.
    chi2 = np.sum((counts - per_cell) ** 2 / per_cell)
    assert abs(chi2 - (cells - 1)) < 5 * np.sqrt(2 * (cells - 1)), chi2


def test_a_rotation_is_near_its_cell_centre():
    # k = 4: ~4.5 deg worst case to a cell centre (METHOD.md; 4.94 deg measured over 200k rotations).
    R = random_rotations(5_000, np.random.default_rng(7))
    centres = cell_to_rotation(rotation_to_cell(R, 4), 4)
    cos = (np.einsum("nij,nij->n", R, centres) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 5.5


def test_bad_levels_and_indices():
    with pytest.raises(ValueError, match="level"):
        rotation_to_cell(np.eye(3), -1)
    with pytest.raises(ValueError, match="out of range"):
        cell_to_rotation([72], 0)
