"""The per-instance records of a ``bopdist eval`` run folder: written once by the harness
(:mod:`bopdist_eval.evaluate.records` builds them from the scores), read by the report.

``OUT/instances.csv``, one row per target instance (the valid GTs of the BOP'19 targets, in the
order they were scored):

- ``scene_id, im_id, gt_id, obj_id, visib_fract``: the GT instance;
- ``predictions, gt_poses``: |P_k|, the hypotheses made for it, and |G_k|, its GT poses;
- ``P_MPD@θ ... R_MPD@θ ... P_MSD@θ ... R_MSD@θ ...``: precision and recall at each threshold θ
  (SPEC §6; θ written as ``f"{θ:g}"``: MPD in px × 640 / image width, MSD in diameters);
- ``P_MPD, R_MPD, P_MSD, R_MSD``: their means over the thresholds (the instance's contribution to
  the pooled numbers of distrib.json);
- ``best_MSPD, best_MSSD``: the errors of the best-scored hypothesis against G_k as the scoring of
  single.json saw them (normalised as the thresholds; ``inf``: not below the largest threshold;
  empty: no hypothesis).

``OUT/instances.npz``, what the SO(3) plots draw, aligned with the rows of instances.csv: arrays
``scene_id, im_id, gt_id`` (n,) (the rows' ids), ``gt_offsets`` (n + 1,) and ``gt_R``
(Σ|G_k|, 3, 3): row i's GT set is ``gt_R[gt_offsets[i]:gt_offsets[i + 1]]``;
``prediction_offsets`` (n + 1,), ``prediction_R`` (Σ|P_k|, 3, 3) and ``prediction_score``
(Σ|P_k|,): its hypotheses in file order; and the strings ``dataset``, ``split``, ``gt`` (the GT
source's name).

Both files are written atomically and byte for byte the same for the same records (the zip
entries carry a fixed date).
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bopdist_eval.io import DataFileError, atomic_write_bytes, atomic_write_text

RECORDS_CSV = "instances.csv"
RECORDS_NPZ = "instances.npz"
#: The files of the records, as named in a run folder.
RECORDS_FILES = (RECORDS_CSV, RECORDS_NPZ)

ID_COLUMNS = ("scene_id", "im_id", "gt_id", "obj_id")
COUNT_COLUMNS = ("predictions", "gt_poses")
MEAN_COLUMNS = ("P_MPD", "R_MPD", "P_MSD", "R_MSD")
BEST_POSE_COLUMNS = ("best_MSPD", "best_MSSD")
_ARRAYS = ("scene_id", "im_id", "gt_id", "gt_offsets", "gt_R", "prediction_offsets", "prediction_R",
           "prediction_score", "dataset", "split", "gt")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # a fixed date: the same records give the same bytes
# Floats read back exactly as written (repr): pandas 3 parses them so by default, pandas 2 on request.
_EXACT_FLOATS = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}


def threshold_column(kind: str, metric: str, threshold: float) -> str:
    """The column of precision (kind "P") or recall ("R") under "mpd"/"msd" at one threshold: ``P_MPD@5``."""
    return f"{kind}_{metric.upper()}@{float(threshold):g}"


def threshold_columns(mpd_thresholds, msd_thresholds) -> list[str]:
    """``P_MPD@θ`` for each MPD threshold, then ``R_MPD@θ``, ``P_MSD@θ``, ``R_MSD@θ``."""
    return [threshold_column(kind, metric, threshold)
            for metric, thresholds in (("mpd", mpd_thresholds), ("msd", msd_thresholds))
            for kind in ("P", "R") for threshold in thresholds]


def record_columns(mpd_thresholds, msd_thresholds) -> list[str]:
    """The columns of instances.csv, in order, for these thresholds."""
    return [*ID_COLUMNS, "visib_fract", *COUNT_COLUMNS, *threshold_columns(mpd_thresholds, msd_thresholds),
            *MEAN_COLUMNS, *BEST_POSE_COLUMNS]


def most_ambiguous(instances: pd.DataFrame, count: int) -> pd.DataFrame:
    """The ``count`` target instances with the largest GT sets (most ambiguous): the largest one of
    each object first (by |G_k| ``gt_poses``, objects in that order), then the next largest of any
    object; ties by scene, image, gt_id. Deterministic, and the first k of ``count`` are the
    instances of ``count = k``: the one rule by which the harness picks the instances it keeps image
    crops of and the report the instances it draws as SO(3) plots.

    instances: rows of instances.csv (at least scene_id, im_id, gt_id, obj_id, gt_poses)."""
    if instances.empty or count <= 0:
        return instances.iloc[:0]
    ordered = instances.sort_values(["gt_poses", "scene_id", "im_id", "gt_id"],
                                    ascending=[False, True, True, True], kind="stable")
    first = ordered.drop_duplicates("obj_id")
    rest = ordered.drop(first.index)
    return pd.concat([first, rest]).head(count)


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in _ARRAYS:
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, member.getvalue())
    return buffer.getvalue()


def write_records(out_dir: str | Path, table: pd.DataFrame, arrays: dict[str, np.ndarray]) -> list[Path]:
    """Write ``table`` as OUT/instances.csv and ``arrays`` (the names of the module docstring) as
    OUT/instances.npz, each atomically; returns both paths."""
    out_dir = Path(out_dir)
    missing = [name for name in _ARRAYS if name not in arrays]
    if missing:
        raise ValueError(f"instance records need the arrays {', '.join(missing)}")
    npz = atomic_write_bytes(out_dir / RECORDS_NPZ, _npz_bytes(arrays))
    return [atomic_write_text(out_dir / RECORDS_CSV, table.to_csv(index=False)), npz]


@dataclass(frozen=True, eq=False)
class InstanceRecords:
    """The records of one run folder: ``table`` (instances.csv, one row per target instance),
    ``arrays`` (instances.npz: the rotations, :meth:`rotations`) and its dataset, split and GT
    source names."""

    path: Path  # the run folder
    table: pd.DataFrame
    arrays: dict[str, np.ndarray]

    @property
    def dataset(self) -> str:
        return str(self.arrays["dataset"])

    @property
    def split(self) -> str:
        return str(self.arrays["split"])

    @property
    def gt(self) -> str:
        return str(self.arrays["gt"])

    def rotations(self, row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row ``row``'s GT set rotations (|G_k|, 3, 3), hypothesis rotations (|P_k|, 3, 3) and
        their scores (|P_k|,)."""
        arrays = self.arrays
        gt = slice(int(arrays["gt_offsets"][row]), int(arrays["gt_offsets"][row + 1]))
        predictions = slice(int(arrays["prediction_offsets"][row]), int(arrays["prediction_offsets"][row + 1]))
        return arrays["gt_R"][gt], arrays["prediction_R"][predictions], arrays["prediction_score"][predictions]

    def row(self, scene_id: int, im_id: int, gt_id: int) -> int | None:
        """The row of a GT instance, None when it is not a target of the run."""
        found = np.flatnonzero((self.table["scene_id"].to_numpy() == scene_id) & (self.table["im_id"].to_numpy() == im_id)
                               & (self.table["gt_id"].to_numpy() == gt_id))
        return int(found[0]) if len(found) else None

    @property
    def prediction_type(self) -> str:
        """"distrib" when some instance has more than one hypothesis, else "single"."""
        counts = self.table["predictions"]
        return "distrib" if len(counts) and int(counts.max()) > 1 else "single"


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as content:
            missing = [name for name in _ARRAYS if name not in content.files]
            if missing:
                raise DataFileError(f"{path}: no {', '.join(missing)} (not the records of a bopdist eval run)")
            arrays = {name: content[name] for name in _ARRAYS}
    except FileNotFoundError:
        raise DataFileError(f"{path}: file not found (the run's records are incomplete: rerun `bopdist eval` "
                            "with the same --out)") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise DataFileError(f"{path}: unreadable ({type(error).__name__}: {error})") from None
    n = len(arrays["scene_id"])
    for name, total in (("gt", "gt_R"), ("prediction", "prediction_R")):
        offsets = arrays[f"{name}_offsets"]
        if (offsets.shape != (n + 1,) or offsets[0] != 0 or np.any(np.diff(offsets) < 0)
                or offsets[-1] != len(arrays[total]) or arrays[total].shape[1:] != (3, 3)):
            raise DataFileError(f"{path}: {name}_offsets do not index {total} (a damaged records file)")
    if len(arrays["prediction_score"]) != len(arrays["prediction_R"]):
        raise DataFileError(f"{path}: {len(arrays['prediction_score'])} prediction scores for "
                            f"{len(arrays['prediction_R'])} rotations")
    return arrays


def read_instance_records(run_dir: str | Path) -> InstanceRecords:
    """The records of the run folder ``run_dir`` (instances.csv and instances.npz, checked against
    each other). DataFileError naming the file when they are
    missing (a run from before the records: rerun ``bopdist eval`` with the same --out) or damaged."""
    run_dir = Path(run_dir)
    path = run_dir / RECORDS_CSV
    if not path.is_file():
        raise DataFileError(f"{run_dir}: run folder without per-instance records (no {RECORDS_CSV}; made before "
                            "bopdist eval wrote them): rerun `bopdist eval` with the same --method, --dataset and "
                            "--out (it resumes from its cache and writes them; if it says the folder holds another configuration, "
                            "give a new --out)")
    try:
        table = pd.read_csv(path, **_EXACT_FLOATS)
        text_end = path.read_bytes()[-1:]
    except (ValueError, OSError, UnicodeDecodeError, pd.errors.ParserError) as error:  # EmptyDataError: ValueError
        raise DataFileError(f"{path}: unreadable ({type(error).__name__}: {error})") from None
    columns = list(table.columns)
    fixed = [*ID_COLUMNS, "visib_fract", *COUNT_COLUMNS]
    if columns[:len(fixed)] != fixed or columns[-len(MEAN_COLUMNS) - len(BEST_POSE_COLUMNS):] != [
            *MEAN_COLUMNS, *BEST_POSE_COLUMNS]:
        raise DataFileError(f"{path}: columns {', '.join(map(str, columns))}; expected "
                            f"{', '.join(fixed)}, the thresholds' P/R, {', '.join(MEAN_COLUMNS + BEST_POSE_COLUMNS)}")
    integers = [*ID_COLUMNS, *COUNT_COLUMNS]
    if len(table) and not all(pd.api.types.is_integer_dtype(table[c]) for c in integers):
        raise DataFileError(f"{path}: {', '.join(integers)} must be whole numbers in every row")
    if len(table) and not all(pd.api.types.is_numeric_dtype(table[c]) for c in columns):
        raise DataFileError(f"{path}: a value that is not a number")
    if text_end != b"\n":
        raise DataFileError(f"{path}: cut short (no final newline)")
    arrays = _load_npz(run_dir / RECORDS_NPZ)
    for name in ("scene_id", "im_id", "gt_id"):
        if not np.array_equal(arrays[name], table[name].to_numpy()):
            raise DataFileError(f"{run_dir / RECORDS_NPZ}: its instances are not those of {path} "
                                "(files of different runs?)")
    return InstanceRecords(run_dir, table, arrays)
