"""Figures: precision and recall vs threshold per method, ablation plots, and per-instance SO(3) plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from bopdist_eval.data.instance_records import most_ambiguous
from bopdist_eval.report.reported import REPORTED_DATASET
from bopdist_eval.report.runs import Run
from bopdist_eval.report.tables import DISTRIBUTION_METRICS, Table

_METRIC_LABELS = {"mpd": ("MPD", "threshold θ (px, × 640 / image width)"),
                  "msd": ("MSD", "threshold θ (fraction of the diameter)")}
_PARAMETER_LABELS = {"k": "k", "tau_corr": "τ_corr", "tau_dens": "τ_dens", "tau_score": "τ_score"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path, dpi: int = 130) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=dpi, bbox_inches="tight")
    _pyplot().close(figure)
    return path


def png_bytes(figure, dpi: int = 130) -> bytes:
    """A figure as PNG bytes (what the HTML page embeds), closed after. The same figure gives the same bytes."""
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, dpi=dpi, bbox_inches="tight", format="png")
    _pyplot().close(figure)
    return buffer.getvalue()


def pr_curves_figure(runs: list[Run], path: str | Path) -> Path:
    """Precision (solid) and recall (dashed) vs threshold per method, one panel per distance."""
    return _save(pr_curves_plot(runs), Path(path))


def pr_curves_plot(runs: list[Run]):
    """The figure of :func:`pr_curves_figure` (a matplotlib Figure)."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, run in enumerate(r for r in runs if r.distrib is not None):
        colour = colours[index % len(colours)]
        for ax, metric in zip(axes, ("mpd", "msd")):
            entry = run.distrib[metric]
            ax.plot(entry["thresholds"], entry["precision"], "-o", color=colour, markersize=3,
                    label=f"{run.name} P ({entry['P']:.3f})")
            ax.plot(entry["thresholds"], entry["recall"], "--s", color=colour, markersize=3,
                    label=f"{run.name} R ({entry['R']:.3f})")
    for ax, metric in zip(axes, ("mpd", "msd")):
        name, xlabel = _METRIC_LABELS[metric]
        ax.set_title(f"{name}: precision and recall vs threshold")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("precision / recall")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # runs without curves (nothing scored) draw none
            ax.legend(fontsize=7, loc="upper left")
    figure.tight_layout()
    return figure


#: BOP'19 error types of the recall curves, with their threshold labels.
_RECALL_METRICS = (("mssd", "MSSD", "threshold θ (fraction of the diameter)"),
                   ("mspd", "MSPD", "threshold θ (px, × 640 / image width)"),
                   ("vsd", "VSD", "threshold θ (recall: mean over τ)"))


def _recall_curve(single: dict, metric: str) -> tuple[list, np.ndarray] | None:
    """(thresholds, recalls) of one error type of a BOP'19 score (VSD: recall per θ, the mean over τ),
    None when the score has no such curve."""
    entry = single.get(metric)
    if not isinstance(entry, dict):
        return None
    try:
        if metric == "vsd":
            return list(entry["thetas"]), np.asarray(entry["recalls"], dtype=float).mean(axis=0)
        return list(entry["thresholds"]), np.asarray(entry["recalls"], dtype=float)
    except (KeyError, TypeError, ValueError):
        return None


def recall_curves_plot(runs: list[Run]):
    """BOP'19 recall vs threshold of each run's single-pose score, one panel per error type (VSD when
    some score has it: recall per θ, the mean over τ); a matplotlib Figure, None when no score has
    a curve."""
    scored = [r for r in runs if r.single is not None]
    metrics = [m for m in _RECALL_METRICS if any(_recall_curve(r.single, m[0]) is not None for r in scored)]
    if not metrics:
        return None
    plt = _pyplot()
    figure, axes = plt.subplots(1, len(metrics), figsize=(4.6 * len(metrics), 4.0), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    markers = "os^vDP*X"
    for index, run in enumerate(scored):
        style = {"color": colours[index % len(colours)], "marker": markers[(index // len(colours)) % len(markers)],
                 "markersize": 3, "linewidth": 1.2}
        for ax, (metric, _, _) in zip(axes[0], metrics):
            curve = _recall_curve(run.single, metric)
            if curve is not None:
                ax.plot(*curve, label=run.name, **style)
    for ax, (_, name, xlabel) in zip(axes[0], metrics):
        ax.set_title(f"{name}: recall vs threshold")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("recall")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
    figure.tight_layout()
    labelled = max((ax.get_legend_handles_labels() for ax in axes[0]), key=lambda found: len(found[0]))
    if labelled[0]:  # below the panels, where a long list hides no curve
        figure.legend(*labelled, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=min(3, len(labelled[0])),
                      fontsize=8, frameon=False)
    return figure


def ablation_figure(table: Table, path: str | Path) -> Path | None:
    """P/R per parameter value, one panel per parameter; reported rows dashed. None without rows."""
    figure = ablation_plot(table)
    return None if figure is None else _save(figure, Path(path))


def ablation_plot(table: Table):
    """The figure of :func:`ablation_figure` (a matplotlib Figure), None without rows."""
    frame = table.frame
    if frame.empty:
        return None
    plt = _pyplot()
    parameters = list(dict.fromkeys(frame["parameter"]))
    figure, axes = plt.subplots(1, len(parameters), figsize=(3.6 * len(parameters), 3.6), squeeze=False)
    colours = dict(zip(DISTRIBUTION_METRICS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, parameter in zip(axes[0], parameters):
        block = frame[frame["parameter"] == parameter]
        # Numbers on a numeric axis; values such as top=all: one tick per value, in the table's order.
        labels = None if all(_is_number(v) for v in block["value"]) else list(dict.fromkeys(map(str, block["value"])))
        for source in dict.fromkeys(block["source"]):
            rows = block[block["source"] == source]
            if labels is None:
                rows = rows.sort_values("value")
                x = rows["value"].astype(float)
            else:
                x = [labels.index(str(v)) for v in rows["value"]]
            style = "--" if source == "reported" else "-"
            where = f", {REPORTED_DATASET}: the paper's" if source == "reported" else ""
            for metric in DISTRIBUTION_METRICS:
                ax.plot(x, rows[metric], style, marker="o", markersize=3,
                        color=colours[metric], label=f"{metric} ({source}{where})")
        if labels is not None:
            ax.set_xticks(range(len(labels)), labels)
        ax.set_xlabel(_PARAMETER_LABELS.get(parameter, parameter))
        ax.set_ylim(0, 1)
        ax.grid(True, alpha=0.3)
        ax.set_title(f"varying {_PARAMETER_LABELS.get(parameter, parameter)}")
    axes[0][0].set_ylabel("precision / recall")
    handles, labels = axes[0][0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, bbox_to_anchor=(0.5, -0.08))
    figure.tight_layout()
    return figure


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.number)) and not isinstance(value, bool)


def hypothesis_probabilities(scores: np.ndarray) -> np.ndarray:
    """Hypothesis probabilities for the SO(3) plots: the scores clipped at 0, normalised (uniform if all 0)."""
    clipped = np.clip(np.asarray(scores, dtype=float), 0.0, None)
    return clipped / clipped.sum() if clipped.sum() > 0 else np.full(len(clipped), 1.0 / max(1, len(clipped)))


def pick_instances(instances: pd.DataFrame, count: int) -> pd.DataFrame:
    """The instances drawn as SO(3) plots: :func:`~bopdist_eval.data.instance_records.most_ambiguous`
    (the rule the harness keeps its image crops by)."""
    return most_ambiguous(instances, count)


def so3_instance_figure(path: str | Path, R_gt: np.ndarray, panels, title: str = "", axis: str = "x") -> Path:
    """One instance: GT, then each method's hypotheses with the GT circles, side by side."""
    return _save(so3_plot(R_gt, panels, title, axis), Path(path))


def so3_plot(R_gt: np.ndarray, panels, title: str = "", axis: str = "x", gt_panel: bool = True):
    """The figure of :func:`so3_instance_figure` (a matplotlib Figure); ``gt_panel`` False: no GT-alone
    panel (each method's panel shows the GT circles too)."""
    from bopdist_eval.report.so3 import so3_figure

    return so3_figure(panels, R_gt, title, axis, gt_panel)


#: BOP'24 error types, in the order of the figure's columns, with their panel titles.
_DETECTION_ERRORS = (("mssd", "MSSD"), ("mssd_mm", "MSSD (mm)"), ("mspd", "MSPD"))


def detection_pr_figure(score: dict, path: str | Path, title: str = "") -> Path:
    """BOP'24 precision/recall curves of one results file: one row of panels per object, one column
    per error type (MSSD, MSSD in mm, MSPD), one curve per threshold (COCO's interpolated precision
    at the 101 recall levels, whose mean is that threshold's AP). ``score``: the score's JSON
    content (``Bop24Score.to_dict()``); written atomically (PNG)."""
    from bopdist_eval.io import atomic_path

    plt = _pyplot()
    obj_ids = list(score["mssd"]["objects"])
    rows = max(1, len(obj_ids))
    width, row_height, top, bottom = 4.0 * len(_DETECTION_ERRORS), 2.5, 0.8, 1.3  # inches
    height = row_height * rows + top + bottom
    figure, axes = plt.subplots(rows, len(_DETECTION_ERRORS), figsize=(width, height), squeeze=False,
                                sharex=True, sharey=True)
    # A fixed layout (no tight_layout / bbox_inches="tight": each would draw the figure once more).
    figure.subplots_adjust(left=0.06, right=0.99, top=1 - top / height, bottom=bottom / height, hspace=0.35,
                           wspace=0.08)
    ticks = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    colormap = plt.get_cmap("viridis")
    for column, (name, label) in enumerate(_DETECTION_ERRORS):
        entry = score[name]
        recall = entry["recall_levels"]
        thresholds = entry["thresholds"]
        for row, obj_id in enumerate(obj_ids):
            ax = axes[row][column]
            found = entry["objects"][obj_id]
            for index, (threshold, precision) in enumerate(zip(thresholds, found["precision"])):
                ax.plot(recall, precision, color=colormap(index / max(1, len(thresholds) - 1)), linewidth=1.0,
                        label=f"{threshold:g}")
            ax.set_title(f"obj {obj_id}, {label}: AP {found['AP']:.3f} ({found['targets']} GT, "
                         f"{found['estimates']} est.)", fontsize=8)
            ax.grid(True, alpha=0.3)
        if obj_ids:  # below the last row, where it hides no curve
            axes[-1][column].legend(title=f"threshold θ ({entry['threshold_unit']})", fontsize=7, title_fontsize=7,
                                    loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=5)
        else:
            axes[0][column].set_title(f"{label}: no object with a visible GT instance", fontsize=8)
        axes[-1][column].set_xlabel("recall")
    axes[0][0].set_xlim(0, 1)
    axes[0][0].set_ylim(-0.02, 1.02)
    axes[0][0].set_xticks(ticks)
    axes[0][0].set_yticks(ticks)
    for row in range(rows):
        axes[row][0].set_ylabel("precision")
    heading = title or "BOP'24 6D detection"
    figure.suptitle(f"{heading}: bop24_mAP {score['bop24_mAP']:.4f} (MSSD {score['bop24_mAP_mssd']:.4f}, "
                    f"MSPD {score['bop24_mAP_mspd']:.4f}, MSSD mm {score['bop24_mAP_mssd_mm']:.4f})", fontsize=9)
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=100 if rows <= 8 else 60, format="png")
    plt.close(figure)
    return path
