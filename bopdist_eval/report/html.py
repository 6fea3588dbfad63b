"""The report as one self-contained HTML page: ``OUT/report.html`` of ``bopdist tables`` and of
``bopdist score DIR --out OUT`` (a leaderboard of submissions).

The page holds the leaderboard of every protocol present (distributions, the GT sources compared
with the rank changes, BOP'19, BOP'24), then one section per method: its per-object and
per-visibility tables, its precision/recall curves, the ablation when a sweep of it is given, and the
SO(3) plots of its most ambiguous instances with the image crop the harness kept beside each
(:mod:`bopdist_eval.data.instance_crops`; a run folder without crops gets a note saying how to make
them). Like the rest of the report it reads run folders and score files only, and scores nothing.

Self-contained: figures are PNGs in ``data:`` URIs, the style sheet and the one script (sorting the
tables by a click on a column header, with ``aria-sort`` kept up to date) are inline; nothing is
fetched when the page is viewed. Without JavaScript every table reads the same, unsorted. Every text
from a file (method names, paths) is escaped. The same inputs give the same bytes (no time stamps).
"""

from __future__ import annotations

import base64
import html
import re
import struct
from pathlib import Path
from urllib.parse import quote
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from bopdist_eval._version import __version__
from bopdist_eval.data.instance_records import most_ambiguous
from bopdist_eval.report import figures
from bopdist_eval.report.formats import to_html
from bopdist_eval.report.runs import Run, Sweep
from bopdist_eval.report.tables import (Table, bop19_table, bop24_table, detection_per_object_table,
                                        gt_comparison_table)

if TYPE_CHECKING:
    from bopdist_eval.report.build import ReportParams

PAGE_NAME = "report.html"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Widest page content (px): a laptop screen (1366 px and up) shows it whole; tables scroll inside.
MAX_WIDTH = 1280

STYLE = """
:root { --fg: #1f2328; --muted: #57606a; --line: #d0d7de; --soft-line: #eaeef2; --panel: #f6f8fa;
  --accent: #0b5cad; --best: #dff3e4; --reported: #fff6dc; }
* { box-sizing: border-box; }
html { -webkit-text-size-adjust: 100%; }
body { margin: 0; color: var(--fg); background: #fff;
  font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; }
.page { max-width: MAX_WIDTHpx; margin: 0 auto; padding: 24px 32px 64px; }
header.top { border-bottom: 1px solid var(--line); padding-bottom: 12px; margin-bottom: 16px; }
h1 { font-size: 26px; line-height: 1.25; margin: 0 0 6px; }
h2 { font-size: 21px; margin: 40px 0 12px; padding-bottom: 6px; border-bottom: 1px solid var(--line); }
h3 { font-size: 17px; margin: 28px 0 8px; }
p { margin: 6px 0 10px; }
.lede { color: var(--muted); margin: 0; }
a { color: var(--accent); }
code { font: 13px ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; background: var(--panel);
  padding: 1px 4px; border-radius: 4px; overflow-wrap: anywhere; }
nav.toc { background: var(--panel); border: 1px solid var(--line); border-radius: 6px; padding: 10px 16px;
  font-size: 14px; }
nav.toc .group-title { font-weight: 600; margin-right: 8px; }
nav.toc ul { list-style: none; margin: 0; padding: 0; display: inline; }
nav.toc li { display: inline-block; margin: 2px 18px 2px 0; }
nav.toc .group { display: block; margin: 2px 0; }
.table-wrap { overflow-x: auto; margin: 8px 0 6px; border: 1px solid var(--line); border-radius: 6px; }
table.data { border-collapse: collapse; width: 100%; font-size: 14px; }
table.data caption { caption-side: top; text-align: left; padding: 8px 12px; font-weight: 600;
  background: var(--panel); border-bottom: 1px solid var(--line); }
table.data th, table.data td { padding: 5px 10px; border-bottom: 1px solid var(--soft-line); }
table.data th { text-align: left; font-weight: 600; white-space: nowrap; vertical-align: bottom;
  border-bottom: 1px solid var(--line); }
table.data th.num, table.data td.num { text-align: right; }
table.data td.num { font-variant-numeric: tabular-nums; white-space: nowrap; }
table.data td.text { white-space: nowrap; }
table.data td.method { white-space: normal; overflow-wrap: anywhere; min-width: 14em; }
table.data td.num .ci { display: block; line-height: 1.2; }
table.data tbody tr:nth-child(even) { background: #fafbfc; }
table.data tbody tr:hover { background: #eef5ff; }
table.data tbody tr.reported { background: var(--reported); }
table.data td.best { background: var(--best); }
table.data tr.block-start td { border-top: 2px solid var(--line); }
table.data.resorted tr.block-start td { border-top: 0; }
.ci { color: var(--muted); font-size: 12.5px; }
.sub-label { display: block; font-weight: 400; font-size: 12px; color: var(--muted); }
.badge { display: inline-block; font-size: 11px; line-height: 16px; padding: 0 6px; margin-left: 6px;
  border-radius: 8px; border: 1px solid #d4a72c; background: #fff1c2; color: #6b4500; vertical-align: 1px; }
th button { font: inherit; color: inherit; background: none; border: 0; padding: 0; margin: 0; cursor: pointer;
  text-align: inherit; }
th button::after { content: " \\2195"; color: #8c959f; }
th[aria-sort="ascending"] button::after { content: " \\25B2"; color: var(--accent); }
th[aria-sort="descending"] button::after { content: " \\25BC"; color: var(--accent); }
th button:focus-visible { outline: 2px solid var(--accent); outline-offset: 2px; border-radius: 2px; }
.table-note { color: var(--muted); font-size: 13px; margin: 0 0 16px; }
figure { margin: 12px 0 20px; }
figure img { display: block; max-width: 100%; height: auto; border: 1px solid var(--soft-line); border-radius: 4px;
  background: #fff; }
figcaption { color: var(--muted); font-size: 13px; margin-top: 4px; }
.instance { display: grid; grid-template-columns: 256px minmax(0, 1fr); gap: 20px; align-items: start;
  border-top: 1px solid var(--soft-line); padding-top: 12px; margin-top: 12px; }
.instance figure { margin: 0; }
.instance .missing { border: 1px dashed var(--line); border-radius: 4px; padding: 12px; color: var(--muted);
  font-size: 13px; min-height: 120px; }
.note { border-left: 4px solid #d4a72c; background: var(--reported); padding: 8px 12px; margin: 8px 0 12px;
  font-size: 14px; border-radius: 0 4px 4px 0; }
dl.meta { display: grid; grid-template-columns: max-content minmax(0, 1fr); gap: 2px 18px; font-size: 14px;
  margin: 8px 0 12px; }
dl.meta dt { color: var(--muted); }
dl.meta dd { margin: 0; }
section.method { margin-top: 48px; }
footer { margin-top: 48px; padding-top: 12px; border-top: 1px solid var(--line); color: var(--muted);
  font-size: 13px; }
.visually-hidden { position: absolute !important; width: 1px; height: 1px; padding: 0; margin: -1px;
  overflow: hidden; clip: rect(0 0 0 0); white-space: nowrap; border: 0; }
@media (max-width: 800px) { .page { padding: 16px; } .instance { grid-template-columns: 1fr; } }
@media print { nav.toc { display: none; } th button::after { content: ""; } }
""".replace("MAX_WIDTH", str(MAX_WIDTH))

#: The page's only script: click a header (a button once the script runs) to sort its table by that
#: column (numbers by their data-value, rows without a value last; a second click reverses).
SCRIPT = """
(function () {
  "use strict";
  var status = document.getElementById("sort-status");
  function key(cell, numeric) {
    if (!cell) { return null; }
    if (numeric) {
      var raw = cell.getAttribute("data-value");
      if (raw === null || raw === "") { return null; }
      var value = parseFloat(raw);
      return isNaN(value) ? null : value;
    }
    return cell.textContent.trim().toLowerCase();
  }
  function sortTable(table, header) {
    var index = header.cellIndex;
    var numeric = header.getAttribute("data-sort") === "number";
    var current = header.getAttribute("aria-sort");
    var direction = current === "ascending" ? "descending" : current === "descending" ? "ascending"
      : (header.getAttribute("data-first") || "ascending");
    var sign = direction === "ascending" ? 1 : -1;
    var body = table.tBodies[0];
    var rows = Array.prototype.map.call(body.rows, function (row, position) {
      return { row: row, position: position, key: key(row.cells[index], numeric) };
    });
    rows.sort(function (a, b) {
      if (a.key === null || b.key === null) {
        return a.key === b.key ? a.position - b.position : (a.key === null ? 1 : -1);
      }
      if (a.key < b.key) { return -sign; }
      if (a.key > b.key) { return sign; }
      return a.position - b.position;
    });
    rows.forEach(function (item) { body.appendChild(item.row); });
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (cell) {
      if (cell !== header) { cell.removeAttribute("aria-sort"); }
    });
    header.setAttribute("aria-sort", direction);
    table.classList.add("resorted");
    if (status) { status.textContent = "Table sorted by " + header.textContent.trim() + ", " + direction + "."; }
  }
  Array.prototype.forEach.call(document.querySelectorAll("table.sortable"), function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (header) {
      if (!header.hasAttribute("data-sort")) { return; }
      var button = document.createElement("button");
      button.type = "button";
      while (header.firstChild) { button.appendChild(header.firstChild); }
      header.appendChild(button);
      button.addEventListener("click", function () { sortTable(table, header); });
    });
  });
})();
"""


# ----------------------------------------------------------------------------------------------
# Pieces of a page


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) of PNG bytes, from the IHDR chunk; ValueError for anything else."""
    if not data.startswith(PNG_SIGNATURE) or len(data) < 24:
        raise ValueError("not a PNG file")
    return struct.unpack(">II", data[16:24])


def figure_html(png: bytes, alt: str, caption: str = "", css_class: str = "", display_width: int | None = None) -> str:
    """A ``<figure>`` with the PNG embedded as a data URI (its pixel size as width/height, so the
    layout does not jump; ``display_width``: the width it is shown at, CSS px), ``alt`` text and an
    optional caption (HTML: escape text first)."""
    width, height = png_size(png)
    if display_width is not None and width > display_width:
        width, height = display_width, max(1, round(height * display_width / width))
    source = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    classes = f' class="{css_class}"' if css_class else ""
    caption_html = f"<figcaption>{caption}</figcaption>" if caption else ""
    return (f'<figure{classes}><img src="{source}" alt="{html.escape(alt)}" width="{width}" height="{height}">'
            f'{caption_html}</figure>')


def note_html(text: str) -> str:
    """A visible note (``text``: HTML; escape what comes from files)."""
    return f'<p class="note" role="note">{text}</p>'


def _meta_html(items: list[tuple[str, str]]) -> str:
    rows = "".join(f"<dt>{html.escape(term)}</dt><dd>{value}</dd>" for term, value in items)
    return f'<dl class="meta">{rows}</dl>'


def anchors(names: list[str], prefix: str = "method-") -> dict[str, str]:
    """A unique page anchor per name: ``prefix`` + the name's letters, digits, ``-`` and ``_``."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for name in names:
        base = prefix + (re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-") or "run")
        anchor, index = base, 2
        while anchor in used:
            anchor, index = f"{base}-{index}", index + 1
        used.add(anchor)
        out[name] = anchor
    return out


def _read_png(path: Path) -> bytes | None:
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    return data if data.startswith(PNG_SIGNATURE) else None


def _has_rows(table: Table) -> bool:
    return not table.frame.empty


def page_html(title: str, lede: str, contents: list[tuple[str, list[tuple[str, str]]]], body: list[str],
              footer: str) -> str:
    """The page: title, a line under it, the contents ([(group, [(anchor, label)])]), the body
    (HTML fragments), the footer, the style sheet and the sorting script."""
    groups = []
    for group, links in contents:
        if links:
            items = "".join(f'<li><a href="#{html.escape(anchor)}">{html.escape(label)}</a></li>'
                            for anchor, label in links)
            groups.append(f'<div class="group"><span class="group-title">{html.escape(group)}</span>'
                          f'<ul>{items}</ul></div>')
    nav = f'<nav class="toc" aria-label="Contents">{"".join(groups)}</nav>' if groups else ""
    return "\n".join([
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f'<meta name="generator" content="bopdist-eval {html.escape(__version__)}">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{STYLE}</style>",
        "</head>",
        "<body>",
        '<div class="page">',
        f'<header class="top"><h1>{html.escape(title)}</h1><p class="lede">{lede}</p></header>',
        nav,
        '<main>',
        *body,
        "</main>",
        f"<footer>{footer}</footer>",
        "</div>",
        '<p id="sort-status" class="visually-hidden" aria-live="polite"></p>',
        f"<script>{SCRIPT}</script>",
        "</body>",
        "</html>",
    ]) + "\n"


def _table_block(table: Table, links: dict[str, str], note: str = "", sortable: bool = True,
                 table_id: str | None = None) -> str:
    block = to_html(table, sortable=sortable, links=links, table_id=table_id)
    return block + (f'<p class="table-note">{note}</p>' if note else "")


_REPORTED_NOTE = ("Rows marked <span class=\"badge\">reported</span> are the published numbers of the Corr2Distrib "
                  "paper (on T-LESS; SPEC §9), not measured here.")


def _method_table(table: Table, method: str, caption: str) -> Table:
    """The rows of one method of a table that has a "method" column, without that column."""
    frame = table.frame[table.frame["method"] == method].reset_index(drop=True)
    columns = [c for c in table.columns if c != "method"]
    return Table(table.name, caption, frame, columns, best=dict(table.best), groups=[],
                 rule_between=None, intervals=dict(table.intervals), decimals=table.decimals,
                 formats=dict(table.formats))


def _escape_path(path) -> str:
    return f"<code>{html.escape(str(path))}</code>"


# ----------------------------------------------------------------------------------------------
# bopdist tables


def _run_meta(run: Run, types: dict[str, str]) -> list[tuple[str, str]]:
    items = [("source", ", ".join(_escape_path(p) for p in run.sources or [run.path]))]
    if run.config is not None:
        items.append(("method", html.escape(str(run.config.get("method", "-")))))
    if run.name in types:
        items.append(("prediction type", html.escape(types[run.name])))
    items += [("dataset", html.escape(run.dataset_name)), ("GT source", html.escape(run.gt))]
    if run.config is not None:
        items.append(("crop boxes", html.escape(run.box_source)))
    if run.distrib is not None and "instances" in run.distrib:
        items.append(("target instances", html.escape(str(run.distrib["instances"]))))
    if run.timing and "seconds_per_crop" in run.timing:
        items.append(("time per crop", f"{float(run.timing['seconds_per_crop']):.3f} s over "
                                       f"{html.escape(str(run.timing.get('crops', '?')))} crops"))
    return items


def _crop_block(run: Run, scene_id: int, im_id: int, gt_id: int, obj_id: int) -> str:
    where = f"scene {scene_id}, image {im_id}, instance {gt_id} (object {obj_id})"
    if run.crops_problem is not None:
        return f'<div class="missing" role="note">No image crop: {html.escape(run.crops_problem)}</div>'
    if run.crops is None:
        return ('<div class="missing" role="note">No image crop in this run folder: rerun <code>bopdist eval</code> '
                "with the same <code>--method</code>, <code>--dataset</code> and <code>--out</code> (it resumes "
                "from its cache and writes <code>crops/</code>).</div>")
    crop = run.crops.get(scene_id, im_id, gt_id)
    png = None if crop is None else _read_png(crop.path)
    if png is None:
        return ('<div class="missing" role="note">No image crop of this instance in '
                f"{_escape_path(run.crops.folder)} (<code>bopdist eval --crops N</code> keeps the N most ambiguous "
                "instances).</div>")
    if "box" in crop.outlines:
        drawn, legend = "its crop box (the dataset has no GT masks)", "magenta: the GT crop box (no GT mask found)"
    else:
        parts = {"mask_visib": "the visible GT mask (yellow)", "mask": "the full GT mask (cyan)"}
        drawn = " and ".join(parts[o] for o in crop.outlines)
        legend = "; ".join({"mask_visib": "yellow: visible GT mask", "mask": "cyan: full GT mask"}[o]
                           for o in crop.outlines)
    return figure_html(png, f"Image crop of {where} with the outline of {drawn}.",
                       html.escape(f"{legend}; image region x {crop.region[0]}-{crop.region[2]}, "
                                   f"y {crop.region[1]}-{crop.region[3]}"), css_class="crop", display_width=256)


def _instances_html(run: Run, params: ReportParams, shared: dict[tuple[int, int, int], Path], alone: bool) -> str:
    """The run's most ambiguous instances: its SO(3) plot (GT circles and its hypotheses; the shared
    figure when it is the only run) beside the image crop."""
    table = run.instance_table()
    picks = most_ambiguous(table, params.so3_instances)
    if picks.empty:
        return "<p>No target instance.</p>"
    blocks = []
    for item in picks.itertuples():
        scene_id, im_id, gt_id, obj_id = int(item.scene_id), int(item.im_id), int(item.gt_id), int(item.obj_id)
        row = run.records.row(scene_id, im_id, gt_id)
        gt_R, R, scores = run.records.rotations(row)
        title = (f"scene {scene_id}, image {im_id}, instance {gt_id} (obj {obj_id}, visib. "
                 f"{float(item.visib_fract):.2f}, GT: {run.records.gt})")
        png = _read_png(shared[(scene_id, im_id, gt_id)]) if alone and (scene_id, im_id, gt_id) in shared else None
        if png is None:
            png = figures.png_bytes(figures.so3_plot(gt_R, [(run.name, R, figures.hypothesis_probabilities(scores))],
                                                     title, params.so3_axis, gt_panel=False))
        alt = (f"SO(3) plot of {run.name}'s {len(R)} hypotheses against the GT set of {len(gt_R)} poses of "
               f"{title}: each rotation drawn as the direction of the model {params.so3_axis} axis (position) "
               "and the tilt about it (colour).")
        caption = html.escape(f"|G_k| = {len(gt_R)} GT poses (circles), |P_k| = {len(R)} hypotheses (dots, area by "
                              f"score); P_MPD {float(item.P_MPD):.3f}, R_MPD {float(item.R_MPD):.3f}, "
                              f"P_MSD {float(item.P_MSD):.3f}, R_MSD {float(item.R_MSD):.3f}")
        blocks.append(f'<div class="instance">{_crop_block(run, scene_id, im_id, gt_id, obj_id)}'
                      f'{figure_html(png, alt, caption, css_class="so3")}</div>')
    return "\n".join(blocks)


def tables_page(runs: list[Run], tables: dict[str, Table], figure_files: dict[str, Path],
                so3_files: dict[tuple[int, int, int], Path], types: dict[str, str], sweep: Sweep | None,
                params: ReportParams, notes: list[str]) -> str:
    """The page of ``bopdist tables``. tables: the built tables by name (distribution, ablation,
    per_object, per_visibility); figure_files: the written figures (pr_curves, ablation); so3_files:
    (scene, image, gt_id) -> the side-by-side SO(3) figure of the first run folder's instances."""
    links = anchors([run.name for run in runs])
    body, contents_boards = [], []
    body.append('<section id="leaderboards" aria-labelledby="leaderboards-title">'
                '<h2 id="leaderboards-title">Leaderboards</h2>')
    reported_note = _REPORTED_NOTE if params.reported else ""
    distribution = tables["distribution"]
    if _has_rows(distribution):
        interval = (f" Brackets: {100 * params.level:g}% bootstrap intervals over the target instances "
                    f"({params.bootstrap} resamples)." if distribution.intervals else "")
        body.append('<h3 id="board-distribution">Distributions (BOP-Distrib protocol, SPEC §6)</h3>')
        body.append(_table_block(distribution, links, "Precision and recall of the predicted pose sets under MPD "
                                 "(pixels) and MSD (3D), each the mean over ten thresholds; rank by their mean "
                                 f"(mean4).{interval} {reported_note}".strip(), table_id="table-distribution"))
        png = _read_png(figure_files["pr_curves"]) if "pr_curves" in figure_files else None
        if png is not None and any(r.distrib is not None for r in runs):
            body.append(figure_html(png, "Precision (solid) and recall (dashed) against the threshold for every "
                                         "method, MPD on the left, MSD on the right.",
                                    "Precision and recall vs threshold, every method (figures/pr_curves.png)"))
        contents_boards.append(("board-distribution", "Distributions"))
    for kind, what in (("distrib", "distributions"), ("single", "BOP'19 AR")):
        comparison = gt_comparison_table(runs, kind)
        if _has_rows(comparison):
            anchor = f"board-gt-{kind}"
            body.append(f'<h3 id="{anchor}">GT sources compared: {html.escape(what)}</h3>')
            body.append(_table_block(comparison, links, "The same scores under BOP's GT (global symmetries) and "
                                     "BOP-Distrib's (image-wise GT sets, SPEC §5); rank change: rank under bop "
                                     "minus rank under bop-distrib (positive: moved up)."))
            contents_boards.append((anchor, f"GT sources ({what})"))
    bop19 = bop19_table(runs, types, params.reported)
    if _has_rows(bop19):
        body.append('<h3 id="board-bop19">BOP\'19 single pose (SPEC §4)</h3>')
        body.append(_table_block(bop19, links, "AR as each score defines it; a run folder's row scores its best-"
                                 f"scored hypothesis per instance. {reported_note}".strip(), table_id="table-bop19"))
        plot = figures.recall_curves_plot(runs)
        if plot is not None:
            body.append(figure_html(figures.png_bytes(plot), "BOP'19 recall against the threshold for every method, "
                                                             "one panel per error type.",
                                    "Recall vs threshold, every method"))
        contents_boards.append(("board-bop19", "BOP'19"))
    bop24 = bop24_table(runs)
    if _has_rows(bop24):
        body.append('<h3 id="board-bop24">BOP\'24 6D detection (SPEC §4b)</h3>')
        body.append(_table_block(bop24, links, "mAP per error type (COCO's 101-point AP, mean over the objects "
                                 "and thresholds); time: the average per image (s, -1 unknown).",
                                 table_id="table-bop24"))
        contents_boards.append(("board-bop24", "BOP'24"))
    if not contents_boards:
        body.append(note_html("No scores to rank."))
    body.append("</section>")

    ablation = tables["ablation"]
    ablation_owner = None
    if _has_rows(ablation) and sweep is not None:
        ablation_owner = next((r.name for r in runs if r.config and r.config.get("method") == sweep.method), None)
    reported_rows = bool(_has_rows(ablation) and (ablation.frame["source"] == "reported").any())
    ablation_png = _read_png(figure_files["ablation"]) if "ablation" in figure_files else None
    shared_ablation = _has_rows(ablation) and (ablation_owner is None or reported_rows)
    if shared_ablation:  # the paper's rows (and the sweep's beside them), or a sweep of no method shown here
        body.append('<section id="ablation" aria-labelledby="ablation-title"><h2 id="ablation-title">Ablation</h2>')
        body.append(_table_block(ablation, links, "One parameter varied at a time around the defaults; cells shaded "
                                 "by rank within each block (darker: better). " + reported_note, sortable=False))
        if ablation_png is not None:
            body.append(figure_html(ablation_png, "Precision and recall against each varied parameter's value, one "
                                                  "panel per parameter; published values dashed.",
                                    "Ablation curves (figures/ablation.png)"))
        body.append("</section>")
        contents_boards.append(("ablation", "Ablation"))
    method_ablation = ""
    if ablation_owner is not None:  # the sweep's own rows in its method's section
        measured = Table(ablation.name, f"Ablation of the {sweep.method} sweep: precision and recall per parameter "
                                        "value (others at their defaults)",
                         ablation.frame[ablation.frame["source"] != "reported"].reset_index(drop=True),
                         [c for c in ablation.columns if c != "source"], best=dict(ablation.best),
                         groups=list(ablation.groups), shade=ablation.shade, rule_between=ablation.rule_between)
        png = ablation_png if not reported_rows else None
        if png is None:
            plot = figures.ablation_plot(measured)
            png = None if plot is None else figures.png_bytes(plot)
        method_ablation = _table_block(measured, links, "Cells shaded by rank within each parameter's block "
                                                        "(darker: better).", sortable=False)
        if png is not None:
            method_ablation += figure_html(png, f"Precision and recall of {sweep.method} against each swept "
                                                "parameter's value, one panel per parameter.", "Ablation curves")

    per_object, per_visibility = tables["per_object"], tables["per_visibility"]
    folders = [r for r in runs if r.is_run_folder]
    alone = len(folders) == 1
    contents_methods = []
    for run in runs:
        anchor = links[run.name]
        contents_methods.append((anchor, run.name))
        parts = [f'<section class="method" id="{html.escape(anchor)}" aria-labelledby="{html.escape(anchor)}-title">',
                 f'<h2 id="{html.escape(anchor)}-title">{html.escape(run.name)}</h2>',
                 _meta_html(_run_meta(run, types))]
        if run.distrib is not None:
            png = (_read_png(figure_files["pr_curves"]) if len([r for r in runs if r.distrib is not None]) == 1
                   and "pr_curves" in figure_files else None)
            if png is None:
                png = figures.png_bytes(figures.pr_curves_plot([run]))
            parts.append("<h3>Precision and recall vs threshold</h3>")
            parts.append(figure_html(png, f"Precision (solid) and recall (dashed) of {run.name} against the "
                                          "threshold, MPD on the left, MSD on the right.",
                                     html.escape(f"P_MPD {run.distrib['mpd']['P']:.3f}, R_MPD "
                                                 f"{run.distrib['mpd']['R']:.3f}, P_MSD {run.distrib['msd']['P']:.3f},"
                                                 f" R_MSD {run.distrib['msd']['R']:.3f}")))
        mine = _method_table(per_object, run.name, f"{run.name}: per object")
        if _has_rows(mine):
            parts.append("<h3>Per object</h3>")
            parts.append(_table_block(mine, links, "Distribution P/R (means over the thresholds) and best-pose AR "
                                                   "per object; best per column in bold."))
        if run.detection is not None:
            parts.append("<h3>BOP'24 per object</h3>")
            parts.append(_table_block(detection_per_object_table(run), links))
            png = _read_png(run.path.with_suffix(".png")) if run.path.suffix == ".json" else None
            if png is not None:
                parts.append(figure_html(png, f"BOP'24 precision against recall of {run.name}, per object and "
                                              "error type, one curve per threshold.",
                                         f"Precision/recall per object ({_escape_path(run.path.with_suffix('.png'))})"))
        if run.is_run_folder:
            mine = _method_table(per_visibility, run.name, f"{run.name}: per visibility bin")
            if _has_rows(mine):
                parts.append("<h3>Per visibility</h3>")
                parts.append(_table_block(mine, links, "Target instances binned by their visible fraction "
                                                       "(visib_fract); mean P/R over each bin."))
        if ablation_owner == run.name:
            parts.append(f"<h3>Ablation ({html.escape(sweep.method)} sweep)</h3>{method_ablation}")
        if run.is_run_folder and params.so3_instances > 0:
            parts.append("<h3>Most ambiguous instances</h3>")
            count = min(params.so3_instances, len(run.records.table))
            what = "target instance with the largest GT set" if count == 1 else \
                f"{count} target instances with the largest GT sets (one per object first)"
            parts.append(f"<p>The {what}, beside the image crop the evaluation kept with the GT mask outline: what "
                         "is visible decides which symmetries the GT set keeps.</p>")
            parts.append(_instances_html(run, params, so3_files, alone))
        elif not run.is_run_folder:
            parts.append(note_html("A score file, not a run folder: no prediction type, intervals, visibility bins, "
                                   "SO(3) plots or image crops (make a run folder with <code>bopdist eval</code>)."))
        parts.append("</section>")
        body.append("\n".join(parts))

    if notes:
        body.append('<section id="notes"><h2>Notes</h2>' + "".join(note_html(html.escape(n)) for n in notes)
                    + "</section>")
    datasets = sorted({run.dataset_name for run in runs})
    lede = html.escape(f"{len(runs)} run{'s' if len(runs) != 1 else ''} on {', '.join(datasets) or '-'}; "
                       f"GT: {', '.join(sorted({run.gt for run in runs}))}"
                       + (f"; ablation: the {sweep.method} sweep" if sweep is not None else ""))
    footer = (f"Written by <code>bopdist tables</code> (bopdist-eval {html.escape(__version__)}) from the run folders "
              "and score files above; the CSV, Markdown and LaTeX tables are in <code>tables/</code>, the figures in "
              "<code>figures/</code>. Click a column header to sort a table.")
    contents = [("Leaderboards", contents_boards), ("Methods", contents_methods)]
    return page_html("Pose distribution report", lede, contents, body, footer)


# ----------------------------------------------------------------------------------------------
# bopdist score DIR --out OUT


#: Columns of a score leaderboard whose largest value is best.
_BEST_MAX = re.compile(r"^(AR|AR_[A-Z]+|[PR]_M[PS]D|rank_score|bop24_mAP.*)$")


def board_table(board: pd.DataFrame, caption: str) -> Table:
    """A leaderboard.csv's table as a :class:`Table`: every column but the bop25_* aliases, the best
    value of each metric column (of each dataset's block) marked."""
    frame = board.reset_index(drop=True)
    columns = [c for c in frame.columns if not str(c).startswith("bop25_")]
    best = {c: "max" for c in columns if _BEST_MAX.match(re.sub(r" \[[^\]]*\]$", "", str(c)))}
    groups = ["dataset"] if "dataset" in frame.columns else []
    formats = {c: ".3f" for c in columns if str(c).endswith("_time_per_image")}
    return Table("leaderboard", caption, frame, columns, best=best, groups=groups,
                 rule_between="dataset" if groups else None, decimals=4, formats=formats)


def score_runs(entries) -> list[Run]:
    """Runs of the written scores: (name, JSON content, figure path or None) as write_outputs gives them."""
    runs = []
    for name, content, figure in entries:
        path = Path(figure).with_suffix(".json") if figure is not None else Path(f"{name}.json")
        if content.get("protocol") == "bop24":
            runs.append(Run(name, path, detection=content, sources=[path]))
        elif "mpd" in content:
            runs.append(Run(name, path, distrib=content, sources=[path]))
        else:
            runs.append(Run(name, path, single=content, sources=[path]))
    return runs


def _per_object_score_table(run: Run) -> Table:
    """Per object of one score: BOP'19 AR per error type, or the distribution P/R means."""
    if run.distrib is not None:
        rows = [{"obj_id": int(obj), "instances": entry.get("instances"),
                 **{m: entry.get(m, np.nan) for m in ("P_MPD", "R_MPD", "P_MSD", "R_MSD")}}
                for obj, entry in (run.distrib.get("per_object") or {}).items()]
        columns = ["obj_id", "instances", "P_MPD", "R_MPD", "P_MSD", "R_MSD"]
    else:
        objects = sorted({int(obj) for m in ("mssd", "mspd", "vsd") if m in run.single
                          for obj in (run.single[m].get("obj_recalls") or {})})
        columns = ["obj_id"] + [f"AR_{m.upper()}" for m in ("mssd", "mspd", "vsd") if m in run.single]
        recalls = {m: {int(obj): value for obj, value in (run.single[m].get("obj_recalls") or {}).items()}
                   for m in ("mssd", "mspd", "vsd") if m in run.single}
        rows = [{"obj_id": obj, **{f"AR_{m.upper()}": found.get(obj, np.nan) for m, found in recalls.items()}}
                for obj in objects]
    frame = pd.DataFrame(rows, columns=columns).sort_values("obj_id", kind="stable").reset_index(drop=True)
    return Table("per_object", f"{run.name}: per object", frame, columns,
                 best={c: "max" for c in columns if c not in ("obj_id", "instances")})


def score_page(board: pd.DataFrame, entries, title: str, command: str = "score") -> str:
    """The page of ``bopdist score DIR --out OUT``: the leaderboard (leaderboard.csv's table: with
    ``--compare`` both GT sources and the rank change), the recall (BOP'19) or precision/recall
    (distributions) curves of every file, and one section per file with its per-object table (and
    BOP'24: its precision/recall figure). entries: (name, the score's JSON content, its figure's
    path or None) per file, as write_outputs wrote them."""
    runs = score_runs(entries)
    links = anchors([run.name for run in runs])
    comparison = "rank change" in board.columns
    body = ['<section id="leaderboards" aria-labelledby="leaderboards-title">'
            '<h2 id="leaderboards-title">Leaderboard</h2>']
    what = ("BOP GT (global symmetries) vs BOP-Distrib GT (image-wise distributions), ranked under the last; rank "
            "change: positive = moved up" if comparison else "best first")
    body.append(_table_block(board_table(board, f"Leaderboard ({what})"), links,
                             "Columns as in leaderboard.csv beside this page; the best value of each metric column "
                             "in bold.", table_id="table-leaderboard"))
    recall = figures.recall_curves_plot(runs) if any(r.single is not None for r in runs) else None
    if recall is not None:
        body.append(figure_html(figures.png_bytes(recall), "BOP'19 recall against the threshold for every results "
                                                           "file, one panel per error type.",
                                "Recall vs threshold, every file"))
    elif any(r.distrib is not None for r in runs):
        body.append(figure_html(figures.png_bytes(figures.pr_curves_plot(runs)),
                                "Precision (solid) and recall (dashed) against the threshold for every results file, "
                                "MPD on the left, MSD on the right.", "Precision and recall vs threshold, every file"))
    body.append("</section>")
    for run, (_, content, figure) in zip(runs, entries):
        anchor = links[run.name]
        files = ", ".join(f'<a href="{html.escape(quote(f"{run.name}{suffix}"))}"><code>'
                          f'{html.escape(run.name + suffix)}</code></a>' for suffix in (".json", ".csv"))
        items = [("scores", files), ("GT source", html.escape(run.gt)),
                 ("skipped rows", html.escape(str(content.get("skipped_rows", 0))))]
        if "AR_definition" in content:
            items.append(("AR", html.escape(str(content["AR_definition"]))))
        parts = [f'<section class="method" id="{html.escape(anchor)}" aria-labelledby="{html.escape(anchor)}-title">',
                 f'<h2 id="{html.escape(anchor)}-title">{html.escape(run.name)}</h2>', _meta_html(items)]
        for issue in content.get("issues") or []:
            parts.append(note_html(html.escape(str(issue))))
        if run.detection is not None:
            parts.append(_table_block(detection_per_object_table(run), links))
        else:
            parts.append(_table_block(_per_object_score_table(run), links))
        png = _read_png(figure) if figure is not None else None
        if png is not None:
            parts.append(figure_html(png, f"BOP'24 precision against recall of {run.name}, per object and error "
                                          "type, one curve per threshold.",
                                     f"Precision/recall per object ({_escape_path(Path(figure).name)})"))
        parts.append("</section>")
        body.append("\n".join(parts))
    lede = html.escape(f"{len(runs)} results file{'s' if len(runs) != 1 else ''}")
    footer = (f"Written by <code>bopdist {html.escape(command)}</code> (bopdist-eval {html.escape(__version__)}) "
              "beside the score files it links to (each file's JSON and per-object CSV) and leaderboard.csv. Click a "
              "column header to sort a table.")
    return page_html(title, lede, [("Leaderboard", [("leaderboards", "ranking and curves")]),
                                   ("Results files", [(links[r.name], r.name) for r in runs])], body, footer)
