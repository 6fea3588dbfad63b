"""What the report reads: run folders of ``bopdist eval``, score JSONs and sweep folders — files only.

A run folder (:mod:`bopdist_eval.evaluate.harness`) holds config.json, distrib.json, single.json,
timing.json and the per-instance records the harness wrote beside them (instances.csv and
instances.npz, :mod:`bopdist_eval.data.instance_records`): per-instance precision/recall (the
bootstrap intervals and visibility bins), the prediction type and the rotations of the SO(3)
plots all come from there. The report never opens a dataset, a GT source or predictions.csv. A
run folder from before the records is refused, with the command that writes them (rerun ``bopdist
eval`` with the same --out: it resumes from its cache). A score JSON of ``bopdist score`` /
``score-distrib`` can stand in for a run (entries of the same method merge: the distribution
numbers from one file, the single-pose ones from another, the BOP'24 ones from a third), without
per-instance numbers. A score of ``--compare`` carries its score under BOP's GT as "bop_gt"
(:meth:`Run.scores_by_gt`: the leaderboards under both GT sources and the rank changes). A run
folder's image crops (crops/, :mod:`bopdist_eval.data.instance_crops`) are read too, when it has them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bopdist_eval.data.instance_crops import InstanceCrops, read_crops
from bopdist_eval.data.instance_records import MEAN_COLUMNS, InstanceRecords, read_instance_records
from bopdist_eval.data.results import ResultName
from bopdist_eval.io import DataFileError, read_json

#: Instance columns of a per-instance table (means over the thresholds).
INSTANCE_METRICS = MEAN_COLUMNS  # P_MPD, R_MPD, P_MSD, R_MSD
#: The columns of the report's per-instance tables (OUT/tables/instances/<run>.csv).
INSTANCE_COLUMNS = ("scene_id", "im_id", "gt_id", "obj_id", "predictions", "gt_poses", *INSTANCE_METRICS, "visib_fract")


@dataclass
class Run:
    """One method's numbers. distrib / single / detection: the SPEC §6 / §4 / §4b (BOP'24) JSONs
    (None when absent); config: config.json of a run folder (None for score JSONs); records: its
    per-instance records (None for score JSONs); crops: its image crops (None: a score JSON, or a run
    folder from before them; crops_problem: why a crops index could not be read); path: the run
    folder or JSON file."""

    name: str
    path: Path
    distrib: dict | None = None
    single: dict | None = None
    config: dict | None = None
    timing: dict | None = None
    sources: list[Path] = field(default_factory=list)
    records: InstanceRecords | None = None
    detection: dict | None = None
    crops: InstanceCrops | None = None
    crops_problem: str | None = None

    @property
    def is_run_folder(self) -> bool:
        return self.records is not None

    @property
    def prediction_type(self) -> str | None:
        """"distrib" when some instance has more than one hypothesis, "single" otherwise, None
        without records (a score JSON)."""
        return None if self.records is None else self.records.prediction_type

    def instance_table(self) -> pd.DataFrame:
        """One row per target instance: scene_id, im_id, gt_id, obj_id, predictions, gt_poses,
        P_MPD, R_MPD, P_MSD, R_MSD (means over the thresholds), visib_fract (from the records)."""
        if self.records is None:
            raise ValueError(f"{self.path}: a score JSON has no per-instance records")
        return self.records.table[list(INSTANCE_COLUMNS)]

    @property
    def dataset_key(self) -> tuple | None:
        """What identifies the run's dataset (bop_path, dataset, split, model_type as config.json
        records them): runs with the same key are plotted side by side."""
        if self.config is None:
            return None
        return (self.config.get("bop_path"), self.config.get("dataset"), self.config.get("split"),
                self.config.get("model_type"))

    @property
    def dataset_name(self) -> str:
        if self.config is not None:
            return f"{self.config.get('dataset', '?')}/{self.config.get('split', '?')}"
        parsed = ResultName.parse(self.path)
        return f"{parsed.dataset}/{parsed.split}" if parsed.dataset else "?"

    @property
    def box_source(self) -> str:
        """The crop boxes: a ``box_source`` recorded by the method (e.g. a detector), else "GT" —
        ``bopdist eval`` crops every target at its GT box (harness ``box``: bbox_visib / bbox_obj)."""
        if self.config is None:
            return "-"
        recorded = (self.config.get("method_config") or {}).get("box_source") or self.config.get("box_source")
        return str(recorded) if recorded else "GT"

    @property
    def gt(self) -> str:
        for scores in (self.distrib, self.single, self.detection):
            if scores is not None and "gt" in scores:
                return str(scores["gt"])
        return "-"

    def scores_by_gt(self, kind: str) -> dict[str, dict]:
        """GT source name -> the run's "distrib" or "single" scores under it: its own, and the BOP GT
        score a ``--compare`` score carries ("bop_gt")."""
        scores = self.distrib if kind == "distrib" else self.single
        if scores is None:
            return {}
        out = {str(scores.get("gt", "-")): scores}
        other = scores.get("bop_gt")
        if isinstance(other, dict) and str(other.get("gt", "bop")) not in out:
            out[str(other.get("gt", "bop"))] = other
        return out


def _read_scores(path: Path) -> dict:
    scores = read_json(path)
    if not isinstance(scores, dict) or not ({"mpd", "msd"} <= set(scores) or {"mspd", "mssd"} <= set(scores)):
        raise DataFileError(f"{path}: not a score JSON (needs mpd/msd or mspd/mssd entries)")
    return scores


def load_run(path: str | Path, label: str | None = None) -> Run:
    """A run folder (config.json + distrib.json and/or single.json) or one score JSON file."""
    path = Path(path)
    if path.is_dir():
        config_path = path / "config.json"
        if not config_path.exists():
            raise DataFileError(f"{path}: not a run folder (no config.json; make one with `bopdist eval --out`)")
        config = read_json(config_path)
        distrib = _read_scores(path / "distrib.json") if (path / "distrib.json").exists() else None
        single = _read_scores(path / "single.json") if (path / "single.json").exists() else None
        if distrib is None and single is None:
            raise DataFileError(f"{path}: run folder has neither distrib.json nor single.json")
        timing = read_json(path / "timing.json") if (path / "timing.json").exists() else None
        records = read_instance_records(path)
        if distrib is not None:
            _check_records(path, records, distrib)
        try:
            crops, crops_problem = read_crops(path), None
        except DataFileError as error:  # crops are pictures: the report shows the problem beside the plots
            crops, crops_problem = None, str(error)
        return Run(label or str(config.get("method", path.name)), path, distrib, single, config, timing, [path],
                   records, crops=crops, crops_problem=crops_problem)
    if not path.exists():
        raise DataFileError(f"{path}: run folder or score JSON not found")
    scores = _read_scores(path)
    name = label or ResultName.parse(path).method
    if scores.get("protocol") == "bop24":
        return Run(name, path, detection=scores, sources=[path])
    if "mpd" in scores:
        return Run(name, path, distrib=scores, sources=[path])
    return Run(name, path, single=scores, sources=[path])


#: The kinds of scores a Run holds; score JSONs of one method merge when no kind is in both.
SCORE_KINDS = ("distrib", "single", "detection")


def _check_records(path: Path, records, distrib: dict) -> None:
    """The records must be those of the run's distrib.json: the same GT source, the same instances
    and the same precision/recall (files of two runs mixed, or a run stopped between the two, are
    refused rather than tabled)."""
    problems = []
    if records.gt != str(distrib.get("gt")):
        problems.append(f"GT {records.gt}, distrib.json's {distrib.get('gt')}")
    if "instances" in distrib and len(records.table) != distrib["instances"]:
        problems.append(f"{len(records.table)} instances, distrib.json's {distrib['instances']}")
    for metric in ("mpd", "msd"):
        for kind in ("P", "R"):
            column = records.table[f"{kind}_{metric.upper()}"]
            if len(column) and not np.isclose(float(column.mean()), float(distrib[metric][kind]), rtol=0, atol=1e-9):
                problems.append(f"mean {kind}_{metric.upper()} {float(column.mean()):.6f}, distrib.json's "
                                f"{float(distrib[metric][kind]):.6f}")
    if problems:
        raise DataFileError(f"{path}: instances.csv does not belong to distrib.json ({'; '.join(problems)}): "
                            "rerun `bopdist eval` with the same --out to write both again")


def load_runs(paths, labels: dict[str, str] | None = None) -> list[Run]:
    """Runs in the order given; score JSONs of the same name merge (distribution + single pose).

    labels: {path as given (or its resolved form): display name}.
    """
    labels = labels or {}
    resolved_labels = {str(Path(k).resolve()): v for k, v in labels.items()}
    runs: list[Run] = []
    for path in paths:
        label = labels.get(str(path)) or resolved_labels.get(str(Path(path).resolve()))
        run = load_run(path, label)
        same = next((r for r in runs if r.name == run.name and r.config is None and run.config is None
                     and not any(getattr(r, kind) is not None and getattr(run, kind) is not None
                                 for kind in SCORE_KINDS)), None)
        if same is not None:
            for kind in SCORE_KINDS:
                setattr(same, kind, getattr(same, kind) or getattr(run, kind))
            same.sources += run.sources
            continue
        if any(r.name == run.name for r in runs):
            raise DataFileError(f"{path}: a second run named {run.name!r}; give it another with --label {path}=NAME")
        runs.append(run)
    return runs


@dataclass
class Sweep:
    """A ``bopdist sweep`` folder: one row per configuration (sweep.json), the swept parameters
    (in order) with their values, and the defaults the one-at-a-time blocks vary around."""

    path: Path
    method: str
    values: dict
    configurations: list[dict]
    defaults: dict

    @property
    def parameters(self) -> list[str]:
        return list(self.values)


#: Keys of a sweep.json configuration row that are not swept parameters (sweeps from before
#: sweep.json listed its "parameters").
_ROW_KEYS = {"name", "P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSPD", "AR_MSSD", "rank_score", "hypotheses",
             "seconds_per_crop", "stages_per_crop", "gt"}


def load_sweep(path: str | Path) -> Sweep:
    """sweep.json of a ``bopdist sweep`` folder: its "parameters", "values" and "defaults"; for a
    sweep.json without them (an older sweep), the parameters are the keys of the "values" (else the
    configuration keys that are no metric), their values those present in the configurations, and
    the defaults the first configuration's (a sweep runs its defaults first)."""
    path = Path(path)
    sweep_path = path / "sweep.json" if path.is_dir() else path
    if not sweep_path.exists():
        raise DataFileError(f"{path}: no sweep.json (make one with `bopdist sweep --out`)")
    content = read_json(sweep_path)
    if not isinstance(content, dict) or not isinstance(content.get("configurations"), list):
        raise DataFileError(f"{sweep_path}: no 'configurations' list")
    configurations = list(content["configurations"])
    if not configurations or not all(isinstance(c, dict) for c in configurations):
        raise DataFileError(f"{sweep_path}: 'configurations' holds no configuration rows")
    recorded = content.get("values") if isinstance(content.get("values"), dict) else {}
    parameters = content.get("parameters") or list(recorded) or [k for k in configurations[0] if k not in _ROW_KEYS]
    values = {}
    for key in parameters:
        present = [c[key] for c in configurations if key in c]
        if key in recorded:
            values[key] = list(recorded[key])
        else:
            values[key] = sorted(set(present), key=_value_order) if present else []
    defaults = content.get("defaults")
    if not isinstance(defaults, dict):
        defaults = {key: configurations[0][key] for key in parameters if key in configurations[0]}
    return Sweep(sweep_path.parent, str(content.get("method", "?")), values, configurations, dict(defaults))


def _value_order(value):
    """Numbers first, in order, then the other values (e.g. "all") by their text."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (0, float(value), "")
    return (1, 0.0, str(value))
