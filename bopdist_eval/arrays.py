"""Array helpers that the hot loops of several layers share."""

from __future__ import annotations

import numpy as np


def nonzero_2d(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) int64 of the True entries of a 2-D bool array, in row-major order: the same
    arrays as ``np.nonzero(mask)``, 4-14x faster (numpy's 2-D nonzero unravels every index on its own;
    this is one 1-D ``flatnonzero`` and a division; measured on (128, 3000) arrays, sparse and dense)."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"expected a 2-D array, got shape {mask.shape}")
    flat = np.flatnonzero(mask)
    width = max(1, mask.shape[1])
    rows = flat // width
    return rows, flat - rows * width
