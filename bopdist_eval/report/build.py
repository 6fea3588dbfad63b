"""``bopdist tables``: every table and figure of a set of runs, in one call.

    OUT/tables/{distribution,best_pose,ablation,per_object,per_visibility}.{csv,md,tex}
    OUT/tables/tables.tex        standalone LaTeX document that \\input's the fragments
    OUT/tables/instances/*.csv   per-instance P/R of each run (from its instances.csv; the bootstrap's input)
    OUT/figures/pr_curves.png, ablation.png, so3_<scene>_<im>_<gt_id>.png
    OUT/report.html              the whole report as one self-contained page (:mod:`bopdist_eval.report.html`)

Everything is read from the run folders (their JSONs and per-instance records, see
:mod:`bopdist_eval.report.runs`), score JSONs and sweep.json: no dataset, GT source or
predictions file is opened.

Every file is made in a staging folder first (``OUT/.bopdist-tables-staging.<random>``) and moved
into place only when no file at those names is someone else's: each of OUT, OUT/tables,
OUT/tables/instances and OUT/figures keeps a manifest (:data:`~bopdist_eval.io.MANIFEST_NAME`) of
the files ``bopdist tables`` wrote there (in OUT, beside another command's manifest entry when
one is there, e.g. score files of ``bopdist score --out OUT/x.json``), and a file it does not list
is not replaced (one from a run before the manifest is recognised by its name, in a folder without
a manifest; see :func:`replaceable_report_file`; a report.html only by the manifest).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bopdist_eval.io import (MANIFEST_NAME, DataFileError, atomic_write_text, manifest_files, read_manifest,
                             remove_stale_temporaries, write_manifest)
from bopdist_eval.report import figures
from bopdist_eval.report.formats import latex_document, write_table
from bopdist_eval.report.html import PAGE_NAME, tables_page
from bopdist_eval.report.runs import Run, Sweep
from bopdist_eval.report.tables import (ablation_table, best_pose_table, bootstrap_intervals, distribution_table,
                                        per_object_table, per_visibility_table)


@dataclass(frozen=True)
class ReportParams:
    """bootstrap: resamples of the target instances for the confidence intervals (0: none);
    level: their coverage (percentile interval); seed: the resampling seed; reported: add the
    published rows (SPEC §9); so3_instances: instances drawn as SO(3) plots; so3_axis: the model
    axis whose direction they show (see :mod:`bopdist_eval.report.so3`)."""

    bootstrap: int = 1000
    level: float = 0.95
    seed: int = 0
    reported: bool = False
    so3_instances: int = 3
    so3_axis: str = "x"


@dataclass
class ReportSummary:
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


STAGING_PREFIX = ".bopdist-tables-staging."

#: The names a ``bopdist tables`` run from before the manifest wrote, by folder (relative to OUT).
_TABLE_NAMES = ("distribution", "best_pose", "ablation", "per_object", "per_visibility")
_PRE_MANIFEST_NAMES = {
    "tables": re.compile(rf"^(({'|'.join(_TABLE_NAMES)})\.(csv|md|tex)|tables\.tex)$"),
    "figures": re.compile(r"^(pr_curves|ablation|so3_\d{6}_\d{6}_\d+)\.png$"),
    "tables/instances": re.compile(r"^[A-Za-z0-9_.-]+\.csv$"),
}
_INSTANCE_HEADER = "scene_id,im_id,gt_id,obj_id,"
#: How each kind of file of a run from before the manifest begins (its name alone is not enough).
_PRE_MANIFEST_STARTS = {".png": (b"\x89PNG\r\n\x1a\n",), ".md": (b"**",),
                        ".tex": (b"\\begin{table}", b"\\documentclass{article}"),
                        ".csv": (b"rank,method,", b"method,", b"source,parameter,", b"obj_id,method,",
                                 b"visib_fract,method,")}


def replaceable_report_file(path: Path, out: Path) -> bool:
    """Whether an existing ``path`` (OUT/report.html, or under OUT/tables or OUT/figures) is one
    ``bopdist tables`` wrote: listed in its folder's manifest by ``bopdist tables``; in a folder
    without a manifest (a run from before it), a file of a name it writes that begins as that file
    does: a table (csv with one of the tables' first columns, md, tex fragment) or tables.tex, a
    figure that is a PNG file, an instance table whose header is the per-instance table's (never
    OUT/report.html: no run before the manifest wrote one)."""
    path, out = Path(path), Path(out)
    if not path.is_file():
        return False
    manifest = read_manifest(path.parent)
    if manifest is not None:
        return path.name in manifest_files(manifest, "bopdist tables")
    folder = path.parent.relative_to(out).as_posix()
    pattern = _PRE_MANIFEST_NAMES.get(folder)
    if pattern is None or not pattern.match(path.name):
        return False
    with open(path, "rb") as handle:
        start = handle.read(64)
    if folder == "tables/instances":
        return start.startswith(_INSTANCE_HEADER.encode())
    return start.startswith(_PRE_MANIFEST_STARTS[path.suffix])


def write_report(runs: list[Run], out: str | Path, sweep: Sweep | None = None,
                 params: ReportParams = ReportParams()) -> ReportSummary:
    """Write the tables, figures and page of the module docstring for ``runs`` (and a sweep): made in
    a staging folder, then moved into OUT, OUT/tables and OUT/figures when none of them would replace a
    file that ``bopdist tables`` did not write (:func:`replaceable_report_file`; else DataFileError,
    and nothing is written there)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f"{STAGING_PREFIX}*"):  # left by a killed run
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale, ignore_errors=True)
    staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        summary = _write_report(runs, staging, sweep, params)
        moves = [(path, out / path.relative_to(staging)) for path in summary.written]
        for _, final in moves:
            if final.exists() or final.is_symlink():
                if not replaceable_report_file(final, out):
                    raise DataFileError(f"{final}: an existing file that bopdist tables did not write (not "
                                        f"replaced; {final.parent} has no {MANIFEST_NAME} listing it); move it "
                                        "away or give another --out")
        folders: dict[Path, list[str]] = {}
        for _, final in moves:
            folders.setdefault(final.parent, []).append(final.name)
        for folder, names in folders.items():
            folder.mkdir(parents=True, exist_ok=True)
            remove_stale_temporaries(folder / MANIFEST_NAME)
            write_manifest(folder, "tables", names, complete=False)
        for staged, final in moves:
            os.replace(staged, final)
        for folder, names in folders.items():
            write_manifest(folder, "tables", names, complete=True)
        summary.written = [final for _, final in moves]
        return summary
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_report(runs: list[Run], out: Path, sweep: Sweep | None, params: ReportParams) -> ReportSummary:
    tables_dir, figures_dir = out / "tables", out / "figures"
    summary = ReportSummary()

    types, instance_tables, intervals = {}, {}, {}
    for run in runs:
        if not run.is_run_folder:
            summary.notes.append(f"{run.name}: a score JSON, no run folder: no type, bootstrap intervals, visibility "
                                 "bins or SO(3) plots")
            continue
        types[run.name] = run.prediction_type
        table = run.instance_table()
        instance_tables[run.name] = table
        summary.written.append(atomic_write_text(tables_dir / "instances" / f"{_file_name(run.name)}.csv",
                                                 table.to_csv(index=False)))
        if params.bootstrap > 0:
            intervals[run.name] = bootstrap_intervals(table, params.bootstrap, params.seed, params.level)

    tables = [distribution_table(runs, types, params.reported, intervals),
              best_pose_table(runs, types, params.reported),
              ablation_table(sweep, params.reported),
              per_object_table(runs),
              per_visibility_table(instance_tables)]
    for table in tables:
        summary.written += write_table(table, tables_dir)
    summary.written.append(atomic_write_text(tables_dir / "tables.tex",
                                             latex_document([f"{t.name}.tex" for t in tables])))

    summary.written.append(figures.pr_curves_figure(runs, figures_dir / "pr_curves.png"))
    ablation = figures.ablation_figure(tables[2], figures_dir / "ablation.png")
    if ablation is None:
        summary.notes.append("no ablation rows (give --sweep DIR or --reported): no ablation.png")
    else:
        summary.written.append(ablation)
    so3 = _so3_figures(runs, instance_tables, figures_dir, params.so3_instances, params.so3_axis)
    summary.written += list(so3.values())
    figure_files = {"pr_curves": figures_dir / "pr_curves.png"}
    if ablation is not None:
        figure_files["ablation"] = ablation
    named = {"distribution": tables[0], "ablation": tables[2], "per_object": tables[3], "per_visibility": tables[4]}
    page = tables_page(runs, named, figure_files, so3, types, sweep, params, summary.notes)
    summary.written.append(atomic_write_text(out / PAGE_NAME, page))
    return summary


def _file_name(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


def _so3_figures(runs, instance_tables: dict, figures_dir: Path, count: int,
                 axis: str = "x") -> dict[tuple[int, int, int], Path]:
    """SO(3) plots of the most ambiguous instances of the first run folder, with every run on the
    same dataset side by side (GT set, hypotheses and title from the runs' records): (scene_id,
    im_id, gt_id) -> the figure's path."""
    folders = [r for r in runs if r.name in instance_tables]
    if not folders or count <= 0:
        return {}
    first = folders[0]
    records = first.records
    same = [r for r in folders if r.dataset_key == first.dataset_key]
    written = {}
    for item in figures.pick_instances(instance_tables[first.name], count).itertuples():
        scene_id, im_id, gt_id = int(item.scene_id), int(item.im_id), int(item.gt_id)
        gt_R, _, _ = records.rotations(records.row(scene_id, im_id, gt_id))
        panels = []
        for run in same:
            row = run.records.row(scene_id, im_id, gt_id)
            if row is None:  # not one of that run's targets
                panels.append((run.name, np.zeros((0, 3, 3)), np.zeros(0)))
                continue
            _, R, scores = run.records.rotations(row)
            panels.append((run.name, R, figures.hypothesis_probabilities(scores)))
        title = (f"{records.dataset} scene {scene_id}, image {im_id}, instance {gt_id} (obj {int(item.obj_id)}, "
                 f"visib. {float(item.visib_fract):.2f}, GT: {records.gt})")
        written[(scene_id, im_id, gt_id)] = figures.so3_instance_figure(
            figures_dir / f"so3_{scene_id:06d}_{im_id:06d}_{gt_id}.png", gt_R, panels, title, axis)
    return written
