"""What the report reads: run folders of ``bopdist eval``, score JSONs, sweep folders, and per-instance scores.

A run folder (harness.py) holds config.json, distrib.json, single.json, timing.json and
predictions.csv. A score JSON of ``bopdist score`` / ``score-distrib`` can stand in for a run
(entries of the same method merge: the distribution numbers from one file, the single-pose ones
from another). Per-instance precision/recall, needed for bootstrap intervals and visibility bins,
is not in the run's JSONs: :class:`InstanceScorer` re-scores predictions.csv against the run's own
dataset and GT source (rebuilt from config.json) and caches the table under the report's folder.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.data.results import PoseResults, read_results
from bopdist_eval.evaluate.distribution import DistributionParams, score_distribution
from bopdist_eval.evaluate.harness import default_gt_source
from bopdist_eval.evaluate.runner import ResultName
from bopdist_eval.evaluate.sweep import DEFAULTS as SWEEP_DEFAULTS
from bopdist_eval.io import DataFileError, atomic_write_text, read_json

#: Instance columns of a per-instance table (means over the thresholds).
INSTANCE_METRICS = ("P_MPD", "R_MPD", "P_MSD", "R_MSD")
INSTANCE_COLUMNS = ("scene_id", "im_id", "gt_id", "obj_id", "predictions", "gt_poses", *INSTANCE_METRICS, "visib_fract")


def _cached_instance_table(path: Path) -> pd.DataFrame | None:
    """A cached per-instance table (:meth:`RunScorer.instance_table`), or None with a DataFileWarning
    naming it when it cannot be used (cut short, garbled, other columns, non-numbers)."""
    from bopdist_eval.io import DataFileWarning

    try:
        table = pd.read_csv(path)
        ids = ["scene_id", "im_id", "gt_id", "obj_id", "predictions", "gt_poses"]
        if tuple(table.columns) != INSTANCE_COLUMNS:
            problem = f"columns {', '.join(map(str, table.columns))}"
        elif len(table) and not all(pd.api.types.is_numeric_dtype(table[c]) for c in INSTANCE_COLUMNS):
            problem = "a value that is not a number"
        elif table[ids].isna().to_numpy().any() or not path.read_bytes().endswith(b"\n"):
            problem = "cut short"  # written atomically: only damage from outside cuts it
        else:
            problem = None
    except (ValueError, OSError, UnicodeDecodeError, pd.errors.ParserError) as error:  # EmptyDataError: ValueError
        problem = f"{type(error).__name__}: {error}"
    if problem is None:
        return table
    warnings.warn(f"{path}: unusable cache entry ({problem}); the run is scored again", DataFileWarning)
    return None


@dataclass
class Run:
    """One method's numbers. distrib / single: the SPEC §6 / §4 JSONs (None when absent);
    config: config.json of a run folder (None for score JSONs); path: the run folder or JSON file."""

    name: str
    path: Path
    distrib: dict | None = None
    single: dict | None = None
    config: dict | None = None
    timing: dict | None = None
    sources: list[Path] = field(default_factory=list)

    @property
    def is_run_folder(self) -> bool:
        return self.config is not None and (self.path / "predictions.csv").exists()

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
        for scores in (self.distrib, self.single):
            if scores is not None and "gt" in scores:
                return str(scores["gt"])
        return "-"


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
        return Run(label or str(config.get("method", path.name)), path, distrib, single, config, timing, [path])
    if not path.exists():
        raise DataFileError(f"{path}: run folder or score JSON not found")
    scores = _read_scores(path)
    name = label or ResultName.parse(path).method
    if "mpd" in scores:
        return Run(name, path, distrib=scores, sources=[path])
    return Run(name, path, single=scores, sources=[path])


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
                     and (r.distrib is None) != (run.distrib is None)), None)
        if same is not None:
            same.distrib = same.distrib or run.distrib
            same.single = same.single or run.single
            same.sources += run.sources
            continue
        if any(r.name == run.name for r in runs):
            raise DataFileError(f"{path}: a second run named {run.name!r}; give it another with --label {path}=NAME")
        runs.append(run)
    return runs


@dataclass
class Sweep:
    """A ``bopdist sweep`` folder: one row per configuration (sweep.json) and the grid's values."""

    path: Path
    method: str
    values: dict
    configurations: list[dict]
    defaults: dict


def load_sweep(path: str | Path) -> Sweep:
    path = Path(path)
    sweep_path = path / "sweep.json" if path.is_dir() else path
    if not sweep_path.exists():
        raise DataFileError(f"{path}: no sweep.json (make one with `bopdist sweep --out`)")
    content = read_json(sweep_path)
    if "configurations" not in content:
        raise DataFileError(f"{sweep_path}: no 'configurations' list")
    values = content.get("values") or {key: sorted({c[key] for c in content["configurations"]})
                                       for key in SWEEP_DEFAULTS}
    return Sweep(sweep_path.parent, str(content.get("method", "?")), values, list(content["configurations"]),
                 dict(SWEEP_DEFAULTS))


class InstanceScorer:
    """Per-instance scores of run folders, re-scored from predictions.csv; datasets shared between runs.

    cache_dir: where the per-instance tables are kept (keyed by a hash of predictions.csv and
    config.json), None for no cache.
    """

    def __init__(self, cache_dir: str | Path | None = None):
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._datasets: dict[tuple, BopDataset] = {}
        self._gt_sources: dict[tuple, object] = {}
        self._results: dict[Path, PoseResults] = {}

    def dataset(self, run: Run) -> BopDataset:
        config = run.config
        key = (config["bop_path"], config["dataset"], config["split"], config.get("model_type"))
        if key not in self._datasets:
            bop_path = Path(config["bop_path"])
            if not bop_path.is_dir():
                raise DataFileError(f"{run.path / 'config.json'}: bop_path {bop_path} not found "
                                    "(relative paths are read from the current folder)")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # a models_cad fallback was already reported by the run
                self._datasets[key] = BopDataset(bop_path, config["dataset"], config["split"],
                                                 model_type=config.get("model_type"))
        return self._datasets[key]

    def gt_source(self, run: Run):
        """The GT the run was scored with: the harness's rule on its dataset and distrib_root."""
        distrib_root = (run.config.get("harness") or {}).get("distrib_root")
        key = (id(self.dataset(run)), distrib_root)
        if key not in self._gt_sources:
            self._gt_sources[key] = default_gt_source(self.dataset(run), distrib_root)
        return self._gt_sources[key]

    def results(self, run: Run) -> PoseResults:
        path = run.path / "predictions.csv"
        if path not in self._results:
            self._results[path] = read_results(path, strict=True)
        return self._results[path]

    def distribution_params(self, run: Run) -> DistributionParams:
        stored = dict((run.config.get("harness") or {}).get("distribution") or {})
        for key in ("msd_thresholds", "mpd_thresholds"):
            if key in stored:
                stored[key] = tuple(stored[key])
        return DistributionParams(**stored)

    def _cache_path(self, run: Run) -> Path | None:
        if self.cache_dir is None:
            return None
        digest = hashlib.sha256()
        with open(run.path / "predictions.csv", "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        digest.update(json.dumps(run.config, sort_keys=True).encode())
        return self.cache_dir / f"instances_{digest.hexdigest()[:16]}.csv"

    def instance_table(self, run: Run) -> pd.DataFrame:
        """One row per target instance: scene_id, im_id, gt_id, obj_id, predictions, gt_poses,
        P_MPD, R_MPD, P_MSD, R_MSD (means over the thresholds), visib_fract."""
        cache = self._cache_path(run)
        if cache is not None and cache.exists():
            cached = _cached_instance_table(cache)
            if cached is not None:
                return cached
        dataset = self.dataset(run)
        score = score_distribution(self.results(run), dataset, self.gt_source(run), self.distribution_params(run))
        table = score.per_instance()
        if table.empty:
            table = pd.DataFrame(columns=["scene_id", "im_id", "gt_id", "obj_id", "predictions", "gt_poses",
                                          *INSTANCE_METRICS])
        visib = [dataset.scene_gt(int(s))[int(i)][int(g)].visib_fract
                 for s, i, g in zip(table.scene_id, table.im_id, table.gt_id)]
        table["visib_fract"] = np.asarray(visib, dtype=float)
        table = table[["scene_id", "im_id", "gt_id", "obj_id", "predictions", "gt_poses", *INSTANCE_METRICS,
                       "visib_fract"]]
        if run.distrib is not None and len(table):
            for metric in ("mpd", "msd"):
                for kind in ("P", "R"):
                    stored = run.distrib[metric][kind]
                    again = float(table[f"{kind}_{metric.upper()}"].mean())
                    if abs(stored - again) > 1e-6:
                        warnings.warn(f"{run.path}: re-scored {kind}_{metric.upper()} {again:.6f} differs from "
                                      f"distrib.json's {stored:.6f} (GT or predictions changed since the run?)")
        if cache is not None:
            atomic_write_text(cache, table.to_csv(index=False))
        return table

    def prediction_type(self, run: Run) -> str:
        """"distrib" when some instance has more than one hypothesis, else "single"."""
        results = self.results(run)
        if len(results) == 0:
            return "single"
        owner = results.inst_id if results.has_inst_id else results.obj_id
        keys = np.stack([results.scene_id, results.im_id, results.obj_id, owner], axis=1)
        _, counts = np.unique(keys, axis=0, return_counts=True)
        return "distrib" if counts.max() > 1 else "single"
