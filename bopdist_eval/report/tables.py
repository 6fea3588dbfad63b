"""The tables of the Corr2Distrib paper, as data: distribution P/R with rank (SPEC §6, Table I), best
pose MSPD/MSSD/AVG with type and box source (SPEC §4, Table II), ablation P/R per parameter value
(Table III), and per-object / per-visibility breakdowns. Each builder returns a :class:`Table`;
:mod:`bopdist_eval.report.formats` writes it as CSV, Markdown or LaTeX.

The rank is the project's rule (``mean4``, SPEC §6: :func:`bopdist_eval.metrics.distribution.rank_score`,
ties sharing the best rank), applied to published and measured rows alike. Every input is a file
of a run folder, a score JSON or a sweep.json (:mod:`bopdist_eval.report.runs`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bopdist_eval.metrics.distribution import competition_ranks
from bopdist_eval.metrics.distribution import rank_score as pooled_rank_score
from bopdist_eval.metrics.matching import MSPD_THRESHOLDS, MSSD_THRESHOLDS
from bopdist_eval.report.reported import (REPORTED_ABLATION, REPORTED_BEST_POSE, REPORTED_DATASET,
                                          REPORTED_DEFAULTS, REPORTED_DISTRIBUTION)
from bopdist_eval.report.runs import INSTANCE_METRICS, Run, Sweep

DISTRIBUTION_METRICS = INSTANCE_METRICS  # P_MPD, R_MPD, P_MSD, R_MSD
#: visib_fract bin edges of the per-visibility breakdown; the last bin is closed ([0.9, 1]).
VISIBILITY_EDGES = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)


@dataclass
class Table:
    """A table to write. frame: every column (the CSV); columns: the ones shown in Markdown/LaTeX.

    best: value column -> "max" or "min": the best value of each group is bold; groups: columns
    whose equal values form a block for bold and shading (empty: the whole table); shade: red cell
    shading by rank within each block (darker = better); rule_between: a column whose change of
    value starts a new block of rows (a \\midrule in LaTeX); intervals: column -> (low, high)
    columns of its confidence interval; formats: column -> the format spec of its numbers where
    the default (``decimals`` for the best-marked columns, else ``g``) does not fit.
    """

    name: str
    caption: str
    frame: pd.DataFrame
    columns: list[str]
    best: dict[str, str] = field(default_factory=dict)
    groups: list[str] = field(default_factory=list)
    shade: bool = False
    rule_between: str | None = None
    intervals: dict[str, tuple[str, str]] = field(default_factory=dict)
    decimals: int = 3
    formats: dict[str, str] = field(default_factory=dict)


def _flat_mean(value: float, thresholds) -> float:
    """The mean over the thresholds of a curve that is ``value`` at each: how a score pools a table
    row's number (a row ranks as a score with these pooled P and R would)."""
    return float(np.full(len(thresholds), value).mean())


def rank_score(values: dict[str, float]) -> float:
    """The value methods are ranked by (SPEC §6, rule mean4) for pooled P/R ``values``."""
    return pooled_rank_score(*(_flat_mean(values[column], MSPD_THRESHOLDS if "MPD" in column else MSSD_THRESHOLDS)
                               for column in DISTRIBUTION_METRICS))


def rank(rows: list[dict]) -> tuple[list[float], list[int]]:
    """(rank_score, 1-based rank) per row of P_MPD, R_MPD, P_MSD, R_MSD: best first, ties share the best rank."""
    scores = [rank_score(row) for row in rows]
    return scores, competition_ranks(scores)


def bootstrap_intervals(instances: pd.DataFrame, replicates: int = 1000, seed: int = 0, level: float = 0.95,
                        chunk: int = 200) -> dict[str, tuple[float, float]]:
    """Percentile confidence intervals of the pooled P_MPD, R_MPD, P_MSD, R_MSD and rank_score,
    resampling target instances with replacement.

    instances: (n rows) with the four per-instance columns. Deterministic for a seed. Returns
    {column: (low, high)}; NaN intervals when there is no instance.
    """
    columns = list(DISTRIBUTION_METRICS)
    values = instances[columns].to_numpy(dtype=float)  # (n, 4)
    n = len(values)
    if n == 0 or replicates <= 0:
        return {c: (float("nan"), float("nan")) for c in [*columns, "rank_score"]}
    rng = np.random.default_rng(seed)
    means = np.empty((replicates, len(columns)))
    for start in range(0, replicates, chunk):  # (chunk, n) indices at a time bounds the memory
        count = min(chunk, replicates - start)
        picks = rng.integers(0, n, size=(count, n))
        means[start:start + count] = values[picks].mean(axis=1)
    ranks = np.array([rank_score(dict(zip(columns, row))) for row in means])
    tail = 100 * (1 - level) / 2
    out = {}
    for name, samples in [*zip(columns, means.T), ("rank_score", ranks)]:
        low, high = np.percentile(samples, [tail, 100 - tail])
        out[name] = (float(low), float(high))
    return out


def _interval_columns(frame: pd.DataFrame, intervals: dict[str, dict], columns) -> dict[str, tuple[str, str]]:
    """Add <col>_ci_low / <col>_ci_high per column from {method: {col: (low, high)}}; the mapping."""
    if not intervals:
        return {}
    mapping = {}
    for column in columns:
        low, high = f"{column}_ci_low", f"{column}_ci_high"
        frame[low] = [intervals.get(m, {}).get(column, (np.nan, np.nan))[0] for m in frame["method"]]
        frame[high] = [intervals.get(m, {}).get(column, (np.nan, np.nan))[1] for m in frame["method"]]
        mapping[column] = (low, high)
    return mapping


def distribution_table(runs: list[Run], types: dict[str, str] | None = None, reported: bool = False,
                       intervals: dict[str, dict] | None = None) -> Table:
    """Table I: P_MPD, R_MPD, P_MSD, R_MSD and rank (mean4), best rank first.

    types: method -> "distrib"/"single"; intervals: method -> bootstrap_intervals(...).
    """
    types = types or {}
    rows = []
    if reported:
        rows += [{"method": r["method"], "source": "reported", "type": "distrib", "dataset": REPORTED_DATASET,
                  "gt": "bop-distrib", "instances": np.nan, **{m: r[m] for m in DISTRIBUTION_METRICS},
                  "paper_rank": r["paper_rank"]} for r in REPORTED_DISTRIBUTION]
    for run in runs:
        if run.distrib is None:
            continue
        values = {f"{k}_{m.upper()}": float(run.distrib[m][k]) for m in ("mpd", "msd") for k in ("P", "R")}
        rows.append({"method": run.name, "source": "measured", "type": types.get(run.name, "-"),
                     "dataset": run.dataset_name, "gt": run.gt, "instances": run.distrib.get("instances", np.nan),
                     **{m: values[m] for m in DISTRIBUTION_METRICS}, "paper_rank": np.nan})
    scores, ranks = rank(rows)
    frame = pd.DataFrame(rows, columns=["method", "source", "type", "dataset", "gt", "instances",
                                        *DISTRIBUTION_METRICS, "paper_rank"])
    frame["instances"] = frame["instances"].astype("Int64")
    frame["paper_rank"] = frame["paper_rank"].astype("Int64")
    frame["rank_score"] = scores
    frame.insert(0, "rank", ranks)
    frame = frame.sort_values("rank", kind="stable").reset_index(drop=True)
    mapping = _interval_columns(frame, intervals or {}, [*DISTRIBUTION_METRICS, "rank_score"])
    return Table("distribution", "Distribution precision and recall (SPEC §6; rank: mean of the four, best first)",
                 frame, ["rank", "method", "source", "type", "dataset", "gt", "instances", *DISTRIBUTION_METRICS,
                         "rank_score"],
                 best={m: "max" for m in [*DISTRIBUTION_METRICS, "rank_score"]}, intervals=mapping,
                 rule_between=None)


def best_pose_table(runs: list[Run], types: dict[str, str] | None = None, reported: bool = False) -> Table:
    """Table II: best pose of each method, BOP'19 AR under MSPD and MSSD (SPEC §4) and their mean
    (AVG), with the prediction type and the box source; published rows first, then the runs."""
    types = types or {}
    rows = []
    if reported:
        rows += [{**r, "source": "reported", "dataset": REPORTED_DATASET, "gt": "bop-distrib"}
                 for r in REPORTED_BEST_POSE]
    for run in runs:
        if run.single is None:
            continue
        mspd, mssd = float(run.single["mspd"]["AR"]), float(run.single["mssd"]["AR"])
        rows.append({"method": run.name, "type": types.get(run.name, "-"), "boxes": run.box_source,
                     "MSPD": mspd, "MSSD": mssd, "AVG": (mspd + mssd) / 2, "source": "measured",
                     "dataset": run.dataset_name, "gt": run.gt})
    frame = pd.DataFrame(rows, columns=["method", "type", "boxes", "source", "dataset", "gt", "MSPD", "MSSD", "AVG"])
    return Table("best_pose", "Best pose of each distribution: BOP'19 AR (SPEC §4) and their mean", frame,
                 list(frame.columns), best={m: "max" for m in ("MSPD", "MSSD", "AVG")}, rule_between="source")


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.number)) and not isinstance(value, bool)


def _same_value(a, b) -> bool:
    """Equal parameter values: numbers up to rounding (np.isclose), others (e.g. "all") as given."""
    if _is_number(a) and _is_number(b):
        return bool(np.isclose(float(a), float(b)))
    return not (_is_number(a) or _is_number(b)) and a == b


def _on_axis(config: dict, parameter: str, defaults: dict) -> bool:
    """Whether a configuration varies ``parameter`` alone (every other one at its default)."""
    return all(_same_value(config[key], value) for key, value in defaults.items() if key != parameter and key in config)


def _value_order(values: list):
    """Sort key of a parameter's values: numbers by value, then the others (e.g. "all") in the sweep's order."""
    def key(value):
        if _is_number(value):
            return (0, float(value))
        return (1, values.index(value) if value in values else len(values))
    return key


def ablation_table(sweep: Sweep | None = None, reported: bool = False) -> Table:
    """Table III: P/R per parameter value, one parameter varied at a time around the defaults.

    Blocks: (source, parameter); cells are shaded by rank within their block. The default
    configuration appears in every block, as in the paper; other configurations of a full grid
    (more than one parameter off its default) are left out.
    """
    rows = []
    if reported:
        for parameter, value, *numbers in REPORTED_ABLATION:
            rows.append({"source": "reported", "parameter": parameter, "value": value,
                         **dict(zip(DISTRIBUTION_METRICS, numbers)), "name": "",
                         "is_default": bool(np.isclose(value, REPORTED_DEFAULTS[parameter]))})
    if sweep is not None:
        for parameter in sweep.values:
            block = [c for c in sweep.configurations if parameter in c and _on_axis(c, parameter, sweep.defaults)]
            order = _value_order(list(sweep.values[parameter]))
            for config in sorted(block, key=lambda c: order(c[parameter])):
                rows.append({"source": f"measured ({sweep.method})", "parameter": parameter,
                             "value": config[parameter], **{m: float(config[m]) for m in DISTRIBUTION_METRICS},
                             "name": config.get("name", ""),
                             "is_default": _same_value(config[parameter], sweep.defaults.get(parameter, np.nan))})
    frame = pd.DataFrame(rows, columns=["source", "parameter", "value", *DISTRIBUTION_METRICS, "name", "is_default"])
    frame["rank_score"] = [rank_score(r) for r in frame[list(DISTRIBUTION_METRICS)].to_dict("records")]
    return Table("ablation", "Ablation: precision and recall per parameter value (others at their defaults)",
                 frame, ["source", "parameter", "value", *DISTRIBUTION_METRICS],
                 best={m: "max" for m in DISTRIBUTION_METRICS}, groups=["source", "parameter"], shade=True,
                 rule_between="parameter")


def per_object_table(runs: list[Run]) -> Table:
    """Per object: the distribution means (distrib.json per_object) and the best-pose AR per metric
    (single.json obj_recalls); best method per object in bold."""
    rows = []
    for run in runs:
        per_object: dict[int, dict] = {}
        if run.distrib is not None:
            for obj_id, entry in (run.distrib.get("per_object") or {}).items():
                per_object.setdefault(int(obj_id), {}).update(
                    {"instances": entry.get("instances"), **{m: entry[m] for m in DISTRIBUTION_METRICS}})
        if run.single is not None:
            for metric in ("mspd", "mssd"):
                for obj_id, value in (run.single[metric].get("obj_recalls") or {}).items():
                    per_object.setdefault(int(obj_id), {})[f"AR_{metric.upper()}"] = float(value)
        rows += [{"obj_id": obj_id, "method": run.name, **values} for obj_id, values in per_object.items()]
    columns = ["obj_id", "method", "instances", *DISTRIBUTION_METRICS, "AR_MSPD", "AR_MSSD"]
    frame = pd.DataFrame(rows, columns=columns)
    order = {run.name: i for i, run in enumerate(runs)}
    frame = frame.assign(_order=frame["method"].map(order)).sort_values(["obj_id", "_order"], kind="stable")
    frame = frame.drop(columns="_order").reset_index(drop=True)
    return Table("per_object", "Per object: distribution precision/recall and best-pose AR", frame, columns,
                 best={m: "max" for m in [*DISTRIBUTION_METRICS, "AR_MSPD", "AR_MSSD"]}, groups=["obj_id"],
                 rule_between="obj_id")


def visibility_labels(edges=VISIBILITY_EDGES) -> list[str]:
    """The bin labels: "[a, b)" for each pair of edges, the last one closed "[a, b]"."""
    return [f"[{a:g}, {b:g})" for a, b in zip(edges[:-2], edges[1:-1])] + [f"[{edges[-2]:g}, {edges[-1]:g}]"]


def visibility_bins(visib_fract: np.ndarray, edges=VISIBILITY_EDGES) -> list[str]:
    """Bin label per instance (visib_fract (n,)); values outside the edges go to the end bins."""
    visib = np.clip(np.asarray(visib_fract, dtype=float), edges[0], edges[-1])
    index = np.clip(np.searchsorted(edges, visib, side="right") - 1, 0, len(edges) - 2)
    labels = visibility_labels(edges)
    return [labels[i] for i in index]


def per_visibility_table(instance_tables: dict[str, pd.DataFrame], edges=VISIBILITY_EDGES) -> Table:
    """Per visib_fract bin and method: instances and mean P/R (and rank_score) over the bin's instances.

    instance_tables: method -> per-instance table (:meth:`~bopdist_eval.report.runs.Run.instance_table`)."""
    all_labels = visibility_labels(edges)
    rows = []
    for method, table in instance_tables.items():
        if table.empty:
            continue
        bins = pd.Series(visibility_bins(table["visib_fract"].to_numpy(), edges), index=table.index)
        for label in all_labels:
            members = table[bins == label]
            if len(members) == 0:
                continue
            values = {m: float(members[m].mean()) for m in DISTRIBUTION_METRICS}
            rows.append({"visib_fract": label, "method": method, "instances": len(members), **values,
                         "rank_score": rank_score(values)})
    frame = pd.DataFrame(rows, columns=["visib_fract", "method", "instances", *DISTRIBUTION_METRICS, "rank_score"])
    if len(frame):
        position = {label: i for i, label in enumerate(all_labels)}
        frame = frame.assign(_bin=frame["visib_fract"].map(position)).sort_values("_bin", kind="stable")
        frame = frame.drop(columns="_bin").reset_index(drop=True)
    return Table("per_visibility", "Per visibility bin (visib_fract of the target instance)", frame,
                 list(frame.columns), best={m: "max" for m in [*DISTRIBUTION_METRICS, "rank_score"]},
                 groups=["visib_fract"], rule_between="visib_fract")


def _ranked(frame: pd.DataFrame, key: str) -> pd.DataFrame:
    """``frame`` with a first column "rank" (competition ranks of ``key``, largest first; rows
    without a value last, unranked), sorted by it."""
    values = pd.to_numeric(frame[key], errors="coerce").to_numpy(dtype=float)
    ranks = competition_ranks(np.where(np.isnan(values), -np.inf, values))
    frame.insert(0, "rank", pd.array([r if not np.isnan(v) else pd.NA for r, v in zip(ranks, values)], dtype="Int64"))
    return frame.sort_values("rank", kind="stable", na_position="last").reset_index(drop=True)


def bop19_table(runs: list[Run], types: dict[str, str] | None = None, reported: bool = False) -> Table:
    """The BOP'19 leaderboard: AR as each score defines it (the mean of AR_MSSD and AR_MSPD, and of
    AR_VSD where the score computed VSD), its terms, best first. A run folder's row is its best pose
    (single.json); published rows (Table II, BOP-Distrib GT) give their AVG as AR."""
    types = types or {}
    rows = []
    if reported:
        rows += [{"method": r["method"], "source": "reported", "type": r["type"], "boxes": r["boxes"],
                  "dataset": REPORTED_DATASET, "gt": "bop-distrib", "AR": r["AVG"], "AR_MSSD": r["MSSD"],
                  "AR_MSPD": r["MSPD"], "AR_VSD": np.nan} for r in REPORTED_BEST_POSE]
    for run in runs:
        if run.single is None:
            continue
        single = run.single
        terms = {f"AR_{m.upper()}": float(single[m]["AR"]) for m in ("mssd", "mspd", "vsd") if m in single}
        rows.append({"method": run.name, "source": "measured", "type": types.get(run.name, "-"),
                     "boxes": run.box_source, "dataset": run.dataset_name, "gt": str(single.get("gt", run.gt)),
                     "AR": float(single.get("AR", np.mean(list(terms.values())))), "AR_VSD": np.nan, **terms})
    columns = ["method", "source", "type", "boxes", "dataset", "gt", "AR", "AR_MSSD", "AR_MSPD", "AR_VSD"]
    frame = _ranked(pd.DataFrame(rows, columns=columns), "AR")
    return Table("bop19", "BOP'19 single pose: AR = mean(AR_MSSD, AR_MSPD), with AR_VSD where the score has it "
                          "(a run folder: its best-scored pose per instance); best first",
                 frame, ["rank", *columns], best={m: "max" for m in ("AR", "AR_MSSD", "AR_MSPD", "AR_VSD")})


#: BOP'24 leaderboard columns: the reference's keys (scores_bop24.json).
BOP24_COLUMNS = ("bop24_mAP", "bop24_mAP_mssd", "bop24_mAP_mspd", "bop24_mAP_mssd_mm", "bop24_average_time_per_image")


def bop24_table(runs: list[Run]) -> Table:
    """The BOP'24 6D-detection leaderboard of the runs with a BOP'24 score: bop24_mAP (mean of the
    MSSD and MSPD mAPs), each error type's mAP and the average time per image (s; -1: unknown)."""
    rows = [{"method": run.name, "dataset": run.dataset_name, "gt": run.gt,
             **{c: float(run.detection.get(c, np.nan)) for c in BOP24_COLUMNS},
             "skipped_rows": run.detection.get("skipped_rows", np.nan)}
            for run in runs if run.detection is not None]
    columns = ["method", "dataset", "gt", *BOP24_COLUMNS, "skipped_rows"]
    frame = _ranked(pd.DataFrame(rows, columns=columns), "bop24_mAP")
    frame["skipped_rows"] = frame["skipped_rows"].astype("Int64")
    return Table("bop24", "BOP'24 6D detection: mAP (mean of the MSSD and MSPD mAPs), best first", frame,
                 ["rank", *columns], best={c: "max" for c in BOP24_COLUMNS[:4]}, decimals=4,
                 formats={"bop24_average_time_per_image": ".3f"})


def _compared_value(kind: str, scores: dict) -> float:
    """What a GT comparison ranks by: a distribution score's rank_score (mean4), a BOP'19 score's AR."""
    if kind == "single":
        return float(scores["AR"])
    if "rank_score" in scores:
        return float(scores["rank_score"])
    return rank_score({f"{k}_{m.upper()}": float(scores[m][k]) for m in ("mpd", "msd") for k in ("P", "R")})


GT_SOURCES = ("bop", "bop-distrib")


def gt_comparison_table(runs: list[Run], kind: str = "distrib") -> Table:
    """The same runs under both GT sources, BOP's global symmetries and the image-wise BOP-Distrib
    sets (SPEC §5): per GT the rank and the value ranked by (kind "distrib": rank_score, mean4; "single":
    AR), and the rank change (rank under bop minus rank under bop-distrib: positive = moved up).
    Rows: the runs whose scores hold both (a ``--compare`` score, :meth:`Run.scores_by_gt`), and pairs
    of run folders that differ in their GT source only (``bopdist eval --gt bop`` and ``--gt
    bop-distrib`` of one method; the row is named after the bop-distrib one), ranked among themselves;
    ordered by the bop-distrib rank."""
    column = "rank_score" if kind == "distrib" else "AR"
    rows = []
    for run in runs:
        by_gt = run.scores_by_gt(kind)
        if all(gt in by_gt for gt in GT_SOURCES):
            rows.append({"method": run.name, "dataset": run.dataset_name,
                         **{f"{column} [{gt}]": _compared_value(kind, by_gt[gt]) for gt in GT_SOURCES}})
    for pair in _gt_pairs(runs, kind):
        rows.append({"method": pair[GT_SOURCES[1]].name, "dataset": pair[GT_SOURCES[1]].dataset_name,
                     **{f"{column} [{gt}]": _compared_value(kind, pair[gt].scores_by_gt(kind)[gt])
                        for gt in GT_SOURCES}})
    frame = pd.DataFrame(rows, columns=["method", "dataset", *(f"{column} [{gt}]" for gt in GT_SOURCES)])
    for gt in GT_SOURCES:
        ranks = competition_ranks(frame[f"{column} [{gt}]"].to_numpy(dtype=float)) if len(frame) else []
        frame.insert(frame.columns.get_loc(f"{column} [{gt}]"), f"rank [{gt}]", pd.array(ranks, dtype="Int64"))
    frame["rank change"] = (frame[f"rank [{GT_SOURCES[0]}]"] - frame[f"rank [{GT_SOURCES[1]}]"]).astype("Int64")
    frame = frame.sort_values(f"rank [{GT_SOURCES[1]}]", kind="stable").reset_index(drop=True)
    what = "distribution P/R (mean4)" if kind == "distrib" else "BOP'19 AR"
    return Table(f"gt_comparison_{kind}", f"{what} under BOP's GT (global symmetries) and BOP-Distrib's (image-wise "
                                          "GT sets), and the rank change (positive: moved up under BOP-Distrib)",
                 frame, list(frame.columns), best={f"{column} [{gt}]": "max" for gt in GT_SOURCES})


def _gt_pairs(runs: list[Run], kind: str) -> list[dict[str, Run]]:
    """Run folders of the same configuration (config.json without the harness's GT choice) scored under
    both GT sources: [{gt: run}], in the order of the runs (the first of each GT when there are more)."""
    groups: dict[str, dict[str, Run]] = {}
    for run in runs:
        by_gt = run.scores_by_gt(kind)
        if run.config is None or len(by_gt) != 1:
            continue
        config = {**run.config, "harness": {k: v for k, v in (run.config.get("harness") or {}).items() if k != "gt"}}
        groups.setdefault(json.dumps(config, sort_keys=True), {}).setdefault(next(iter(by_gt)), run)
    return [group for group in groups.values() if all(gt in group for gt in GT_SOURCES)]


def detection_per_object_table(run: Run) -> Table:
    """Per object of a BOP'24 score: its GT instances (targets), evaluated estimates and AP (mean over
    the thresholds) under each error type."""
    detection = run.detection or {}
    objects = (detection.get("mssd") or {}).get("objects") or {}
    rows = []
    for obj_id, entry in objects.items():
        row = {"obj_id": int(obj_id), "targets": entry.get("targets"), "estimates": entry.get("estimates")}
        for name, column in (("mssd", "AP_MSSD"), ("mspd", "AP_MSPD"), ("mssd_mm", "AP_MSSD_mm")):
            found = ((detection.get(name) or {}).get("objects") or {}).get(obj_id) or {}
            row[column] = float(found.get("AP", np.nan))
        rows.append(row)
    frame = pd.DataFrame(rows, columns=["obj_id", "targets", "estimates", "AP_MSSD", "AP_MSPD", "AP_MSSD_mm"])
    frame = frame.sort_values("obj_id", kind="stable").reset_index(drop=True)
    return Table("per_object_bop24", "Per object: BOP'24 AP (mean over the thresholds) per error type", frame,
                 list(frame.columns), best={c: "max" for c in ("AP_MSSD", "AP_MSPD", "AP_MSSD_mm")})
