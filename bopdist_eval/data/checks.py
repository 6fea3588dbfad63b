"""Checks shared by the dataset readers: ids, numbers and rotations as BOP's JSON files hold them.

Every check runs once per file, where the file is read (vectorised over its entries); the slow,
per-entry path runs only to name the first bad entry in the error. Errors are
:class:`~bopdist_eval.io.DataFileError` with messages ``FILE: where: problem``.
"""

from __future__ import annotations

import itertools
from typing import Callable

import numpy as np

from bopdist_eval.io import DataFileError

#: Largest id a dataset file may hold: ids are stored as int64 arrays.
MAX_ID = 2**63 - 1

#: A stored rotation R counts as one when max |R R^T - I| <= this and det R > 0. BOP stores
#: rotations with 6 to 8 significant digits (T-LESS scene_gt: defects up to ~1.2e-6, symmetries of
#: other datasets ~1e-5); 1e-3 accepts every such file and rejects any scaled, sheared or
#: reflected matrix, which would otherwise be scored as if it were a pose.
ROTATION_TOLERANCE = 1e-3


def id_key(key: str, where: str, what: str = "id") -> int:
    """A JSON object key naming an id (``"12"``, ``"000012"``): decimal digits within int64."""
    if not (isinstance(key, str) and key.isascii() and key.isdigit()):
        raise DataFileError(f"{where}: key {key!r} is not {'an' if what[0] in 'aeiou' else 'a'} {what} "
                            "(expected decimal digits)")
    value = int(key)
    if value > MAX_ID:
        raise DataFileError(f"{where}: {what} {key} is out of range (ids must be below 2^63)")
    return value


def json_id(value, where: str, name: str) -> int:
    """A JSON number that is an id: a non-negative integer within int64 (``3`` or ``3.0``)."""
    integral = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, bool) or not integral:
        raise DataFileError(f"{where}: {name} must be a non-negative integer, not {value!r}")
    value = int(value)
    if not 0 <= value <= MAX_ID:
        raise DataFileError(f"{where}: {name} {value} is out of range (0 to 2^63 - 1)")
    return value


def has_bool(items) -> bool:
    """Whether JSON values hold a ``true``/``false``: numpy turns them into 1/0 inside a list of
    numbers (``np.array([True, 0, 800])`` is int64), so the fast paths ask before trusting a dtype."""
    return bool in set(map(type, items))


def stacked_ids(values: list, where: Callable[[int], str], name: str) -> np.ndarray:
    """N JSON ids (as :func:`json_id` takes them) -> (N,) int64 in one conversion; errors name entry i."""
    try:
        array = np.array(values)
        if array.ndim == 1 and array.dtype.kind == "i" and (array >= 0).all() and not has_bool(values):
            return array.astype(np.int64, copy=False)
    except (ValueError, TypeError, OverflowError):
        pass
    return np.array([json_id(value, where(index), name) for index, value in enumerate(values)], dtype=np.int64)


def json_dict(value, where: str, what: str) -> dict:
    if not isinstance(value, dict):
        raise DataFileError(f"{where}: expected {what} (a JSON object), found {_json_type(value)}")
    return value


def json_list(value, where: str, what: str) -> list:
    if not isinstance(value, list):
        raise DataFileError(f"{where}: expected {what} (a JSON list), found {_json_type(value)}")
    return value


def _json_type(value) -> str:
    names = {dict: "an object", list: "a list", str: "a string", bool: "true/false", type(None): "null",
             int: "a number", float: "a number"}
    return names.get(type(value), type(value).__name__)


def numbers(value, count: int, where: str) -> np.ndarray:
    """One JSON list of ``count`` finite numbers (not strings, not booleans) -> (count,) float64."""
    if not isinstance(value, list):
        raise DataFileError(f"{where}: expected a list of {count} numbers, found {_json_type(value)}")
    if len(value) != count:
        raise DataFileError(f"{where}: has {len(value)} values, expected {count}")
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise DataFileError(f"{where}: {item!r} is not a number")
    array = np.asarray(value, dtype=np.float64)
    if not np.isfinite(array).all():
        raise DataFileError(f"{where}: holds a non-finite value ({', '.join(map(str, value))})")
    return array


def stacked_numbers(values: list, count: int, where: Callable[[int], str]) -> np.ndarray:
    """N JSON lists of ``count`` finite numbers -> (N, count) float64 in one conversion.

    ``where(i)`` describes entry i for the error, found on the slow path only when the fast one
    fails (strings, wrong lengths, NaN/inf; integers beyond int64, which are fine numbers).
    """
    if not values:
        return np.empty((0, count))
    try:
        array = np.array(values)
        fine = (array.dtype.kind in "iuf" and array.shape == (len(values), count)
                and np.isfinite(array).all() and not has_bool(itertools.chain.from_iterable(values)))
    except (ValueError, TypeError, OverflowError):
        fine = False
    if fine:
        return array.astype(np.float64, copy=False)
    return np.stack([numbers(value, count, where(index)) for index, value in enumerate(values)])


def non_rotations(R: np.ndarray, tolerance: float = ROTATION_TOLERANCE):
    """Which matrices of R (N, 3, 3) are not rotations: (bad (B,) int indices, defect (N,), det (N,)).

    defect = max |R R^T - I|; a rotation has defect <= ``tolerance`` and det > 0 (det < 0: a
    reflection). NaN, inf or huge entries give a NaN/inf defect: not a rotation. The one rotation
    check of every reader (GT, symmetries, results, candidates, distributions), vectorised.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    with np.errstate(over="ignore", invalid="ignore"):
        defect = np.abs(np.matmul(R, np.swapaxes(R, -1, -2)) - np.eye(3)).max(axis=(-2, -1), initial=0.0)
        det = np.linalg.det(R) if len(R) else np.empty(0)
    bad = np.flatnonzero(~(defect <= tolerance) | ~(det > 0))
    return bad, defect, det


def rotation_problem(defect: float, det: float, tolerance: float = ROTATION_TOLERANCE) -> str:
    """What is wrong with one matrix that :func:`non_rotations` flagged, for a message."""
    if not defect <= tolerance:
        return f"is not a rotation (max |R R^T - I| = {defect:.3g}, tolerance {tolerance:g})"
    return f"is a reflection, not a rotation (det = {det:.3g})"


def first_non_rotation(R: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> tuple[int, str] | None:
    """(index, what is wrong) of the first matrix of R (N, 3, 3) that is not a rotation, else None."""
    bad, defect, det = non_rotations(R, tolerance)
    if not len(bad):
        return None
    index = int(bad[0])
    return index, rotation_problem(defect[index], det[index], tolerance)


def rigid_transforms(entries, where: str, item: str) -> tuple[np.ndarray, np.ndarray]:
    """A JSON list of ``{"R": [9 numbers], "t": [3 numbers]}`` -> (R (N, 3, 3), t (N, 3)) float64,
    every R a rotation (:func:`non_rotations`, :data:`ROTATION_TOLERANCE`).

    Numbers as :func:`numbers` takes them (no strings, no booleans, finite). Errors name ``where``
    and the entry: ``<where>: <item> 3: R: has 8 values, expected 9``.
    """
    if not isinstance(entries, list) or not entries:
        raise DataFileError(f"{where}: {item}s must be a non-empty list of {{R, t}}")
    for index, entry in enumerate(entries):
        if not isinstance(entry, dict) or "R" not in entry or "t" not in entry:
            raise DataFileError(f"{where}: {item} {index}: expected an object with R (9 numbers) and t (3 numbers)")
    R = stacked_numbers([entry["R"] for entry in entries], 9, lambda i: f"{where}: {item} {i}: R").reshape(-1, 3, 3)
    t = stacked_numbers([entry["t"] for entry in entries], 3, lambda i: f"{where}: {item} {i}: t")
    bad = first_non_rotation(R)
    if bad is not None:
        raise DataFileError(f"{where}: {item} {bad[0]}: R {bad[1]}")
    return R, t
