"""Writing a :class:`~bopdist_eval.report.tables.Table`: CSV (every column, full precision),
Markdown (shown columns, best in bold, confidence intervals in brackets), LaTeX (booktabs, best
in ``\\textbf``, optional red ``\\cellcolor`` shading by rank, darker = better), plus a standalone
document that ``\\input``'s every table and compiles with pdflatex, and HTML (a sortable
``<table>`` for :mod:`bopdist_eval.report.html`'s page).
"""

from __future__ import annotations

import html
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from bopdist_eval.io import atomic_write_text
from bopdist_eval.report.tables import Table

#: Shading of the best (darkest) and worst cells of a block: fraction of red mixed into white.
SHADE_BEST, SHADE_WORST = 0.55, 0.08
#: More rows than this: a longtable (breaks across pages) instead of a table float.
LONGTABLE_ROWS = 40

_TEX_HEADERS = {
    "P_MPD": r"$P_{\mathrm{MPD}}$", "R_MPD": r"$R_{\mathrm{MPD}}$", "P_MSD": r"$P_{\mathrm{MSD}}$",
    "R_MSD": r"$R_{\mathrm{MSD}}$", "AR_MSPD": r"$AR_{\mathrm{MSPD}}$", "AR_MSSD": r"$AR_{\mathrm{MSSD}}$",
    "rank_score": "mean", "obj_id": "object", "visib_fract": "visib.\\ fract.",
}
_TEX_PARAMETERS = {"k": "$k$", "tau_corr": r"$\tau_{\mathrm{corr}}$", "tau_dens": r"$\tau_{\mathrm{dens}}$",
                   "tau_score": r"$\tau_{\mathrm{score}}$"}
_MD_PARAMETERS = {"k": "k", "tau_corr": "τ_corr", "tau_dens": "τ_dens", "tau_score": "τ_score"}


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _missing(value) -> bool:
    """None, NaN or pandas' NA (the nullable integer columns)."""
    return value is None or value is pd.NA or (isinstance(value, (float, np.floating)) and math.isnan(value))


def _text(value, column: str, table: Table) -> str:
    if _missing(value):
        return "-"
    if column in table.formats and _is_number(value):
        return format(value, table.formats[column])
    if column in table.best and _is_number(value):
        return f"{value:.{table.decimals}f}"
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{value:g}"
    return str(value)


def _blocks(table: Table) -> list[np.ndarray]:
    """Row indices of each block (equal values of the group columns), in table order."""
    frame = table.frame
    if not table.groups or frame.empty:
        return [np.arange(len(frame))]
    keys = frame[table.groups].astype(str).agg("\x1f".join, axis=1)
    return [np.flatnonzero(keys.to_numpy() == key) for key in dict.fromkeys(keys)]


def best_cells(table: Table) -> set[tuple[int, str]]:
    """(row, column) of the best value of each value column in each block, compared as shown."""
    cells = set()
    for rows in _blocks(table):
        for column, direction in table.best.items():
            values = pd.to_numeric(table.frame[column].iloc[rows], errors="coerce").round(table.decimals).to_numpy()
            if np.all(np.isnan(values)):
                continue
            target = np.nanmax(values) if direction == "max" else np.nanmin(values)
            cells.update((int(rows[i]), column) for i in np.flatnonzero(values == target))
    return cells


def shade_levels(table: Table) -> dict[tuple[int, str], float]:
    """(row, column) -> shade in [SHADE_WORST, SHADE_BEST] by dense rank of the shown value within
    its block (best = SHADE_BEST); empty unless ``table.shade``."""
    if not table.shade:
        return {}
    levels = {}
    for rows in _blocks(table):
        for column, direction in table.best.items():
            values = pd.to_numeric(table.frame[column].iloc[rows], errors="coerce").round(table.decimals)
            ranks = values.rank(method="dense", ascending=(direction == "min"))
            worst = ranks.max()
            for position, value_rank in zip(rows, ranks.to_numpy()):
                if np.isnan(value_rank):
                    continue
                fraction = 0.0 if worst <= 1 else (value_rank - 1) / (worst - 1)
                levels[(int(position), column)] = SHADE_BEST - (SHADE_BEST - SHADE_WORST) * fraction
    return levels


def to_csv(table: Table) -> str:
    return table.frame.to_csv(index=False)


def to_markdown(table: Table) -> str:
    """A pipe table of the shown columns; best values in **bold**, intervals as ``[low, high]``."""
    bold = best_cells(table)
    lines = [f"**{table.caption}**", "", "| " + " | ".join(table.columns) + " |",
             "|" + "|".join("---:" if c in table.best or c in ("rank", "instances") else "---"
                            for c in table.columns) + "|"]
    for position, row in enumerate(table.frame.itertuples(index=False)):
        record = row._asdict()
        cells = []
        for column in table.columns:
            value = record[column]
            text = _MD_PARAMETERS.get(value, value) if column == "parameter" else value
            text = _text(text, column, table)
            if (position, column) in bold:
                text = f"**{text}**"
            if column in table.intervals and not _missing(value):
                low, high = (record[c] for c in table.intervals[column])
                if not _missing(low):
                    text += f" [{low:.{table.decimals}f}, {high:.{table.decimals}f}]"
            cells.append(text.replace("|", "\\|"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_TEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def tex_escape(text: str) -> str:
    return "".join(_TEX_SPECIAL.get(ch, ch) for ch in str(text))


def to_latex(table: Table, label_prefix: str = "tab:") -> str:
    """A booktabs table (a ``table`` float, or a ``longtable`` for long ones): best per block in
    ``\\textbf``, red ``\\cellcolor`` by rank when the table is shaded. Needs booktabs, colortbl,
    xcolor (and longtable for long tables)."""
    bold = best_cells(table)
    shades = shade_levels(table)
    align = "".join("r" if c in table.best or c in ("rank", "instances", "value") else "l" for c in table.columns)
    header = " & ".join(_TEX_HEADERS.get(c, tex_escape(c)) for c in table.columns) + r" \\"
    body = []
    previous = None
    for position, row in enumerate(table.frame.itertuples(index=False)):
        record = row._asdict()
        if table.rule_between is not None:
            current = str(record[table.rule_between])
            if previous is not None and current != previous:
                body.append(r"\midrule")
            previous = current
        cells = []
        for column in table.columns:
            value = record[column]
            if column == "parameter":
                text = _TEX_PARAMETERS.get(value, tex_escape(value))
            else:
                text = tex_escape(_text(value, column, table))
            if (position, column) in bold:
                text = rf"\textbf{{{text}}}"
            if (position, column) in shades:
                level = shades[(position, column)]
                text = rf"\cellcolor[rgb]{{1,{1 - level:.3f},{1 - level:.3f}}}{text}"
            cells.append(text)
        body.append(" & ".join(cells) + r" \\")
    caption = tex_escape(table.caption).replace("§", r"\S{}")
    label = f"{label_prefix}{table.name.replace('_', '-')}"
    if len(table.frame) > LONGTABLE_ROWS:
        lines = [rf"\begin{{longtable}}{{{align}}}", rf"\caption{{{caption}}}\label{{{label}}} \\",
                 r"\toprule", header, r"\midrule", r"\endfirsthead", r"\toprule", header, r"\midrule", r"\endhead",
                 r"\bottomrule", r"\endfoot", *body, r"\end{longtable}"]
    else:
        lines = [r"\begin{table}[ht]", r"\centering", r"\small", rf"\caption{{{caption}}}\label{{{label}}}",
                 r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%",
                 rf"\begin{{tabular}}{{{align}}}", r"\toprule", header, r"\midrule", *body, r"\bottomrule",
                 r"\end{tabular}}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def latex_document(fragments: list[str], title: str = "bopdist tables") -> str:
    """A standalone article that \\input's each table fragment (file names beside it)."""
    inputs = [rf"\input{{{Path(name).stem}}}" for name in fragments]
    return "\n".join([
        r"\documentclass{article}",
        r"\usepackage[T1]{fontenc}",
        r"\usepackage[utf8]{inputenc}",
        r"\usepackage{booktabs}",
        r"\usepackage{longtable}",
        r"\usepackage{graphicx}",
        r"\usepackage{xcolor}",
        r"\usepackage{colortbl}",
        r"\setlength{\textwidth}{16cm}\setlength{\oddsidemargin}{0cm}\setlength{\evensidemargin}{0cm}",
        r"\begin{document}",
        rf"\section*{{{tex_escape(title)}}}",
        *inputs,
        r"\end{document}",
    ]) + "\n"


def write_table(table: Table, out_dir: str | Path) -> list[Path]:
    """OUT_DIR/<name>.csv, .md and .tex (a LaTeX fragment)."""
    out_dir = Path(out_dir)
    return [atomic_write_text(out_dir / f"{table.name}.csv", to_csv(table)),
            atomic_write_text(out_dir / f"{table.name}.md", to_markdown(table)),
            atomic_write_text(out_dir / f"{table.name}.tex", to_latex(table))]


_HTML_HEADERS = {
    "P_MPD": "P<sub>MPD</sub>", "R_MPD": "R<sub>MPD</sub>", "P_MSD": "P<sub>MSD</sub>", "R_MSD": "R<sub>MSD</sub>",
    "AR_MSPD": "AR<sub>MSPD</sub>", "AR_MSSD": "AR<sub>MSSD</sub>", "AR_VSD": "AR<sub>VSD</sub>",
    "AP_MSPD": "AP<sub>MSPD</sub>", "AP_MSSD": "AP<sub>MSSD</sub>", "AP_MSSD_mm": "AP<sub>MSSD,mm</sub>",
    "bop24_mAP": "mAP", "bop24_mAP_mssd": "mAP<sub>MSSD</sub>", "bop24_mAP_mspd": "mAP<sub>MSPD</sub>",
    "bop24_mAP_mssd_mm": "mAP<sub>MSSD,mm</sub>", "bop24_average_time_per_image": "time / image (s)",
    "rank_score": "mean", "obj_id": "object", "visib_fract": "visib. fract.", "paper_rank": "paper rank",
    "skipped_rows": "skipped rows", "rank change": "rank change",
}
#: Header tooltips (``title``) of the columns whose name alone does not say what they hold.
_HTML_TITLES = {
    "P_MPD": "precision under MPD (mean over the thresholds)", "R_MPD": "recall under MPD (mean over the thresholds)",
    "P_MSD": "precision under MSD (mean over the thresholds)", "R_MSD": "recall under MSD (mean over the thresholds)",
    "rank_score": "mean of P_MPD, R_MPD, P_MSD and R_MSD (the rank rule mean4)",
    "AR": "BOP'19 average recall", "AR_MSPD": "average recall under MSPD", "AR_MSSD": "average recall under MSSD",
    "AR_VSD": "average recall under VSD", "rank change": "rank under the first GT source minus rank under the last "
                                                          "(positive: moved up)",
    "bop24_mAP": "BOP'24 mAP: mean of the MSSD and MSPD mAPs", "instances": "target instances",
    "paper_rank": "the rank the paper gives", "gt": "GT source of the scores",
}
#: Columns sorted largest first on a first click besides those the table marks "max".
_DESCENDING_FIRST = {"instances", "predictions", "gt_poses", "targets", "estimates"}


def _html_header(column: str) -> str:
    """The header label of a column; "NAME [gt]" (a GT comparison's) as NAME's label and the GT name."""
    found = re.fullmatch(r"(.*) \[([^\]]*)\]", column)
    if found:
        return f"{_html_header(found.group(1))} <span class=\"sub-label\">{html.escape(found.group(2))}</span>"
    return _HTML_HEADERS.get(column, html.escape(column))


def _base_column(column: str) -> str:
    return re.sub(r" \[[^\]]*\]$", "", column)


def _numeric_column(frame: pd.DataFrame, column: str) -> bool:
    values = [v for v in frame[column].tolist() if not _missing(v)]
    return bool(values) and all(_is_number(v) for v in values)


def to_html(table: Table, sortable: bool = True, links: dict[str, str] | None = None, hide_empty: bool = True,
            table_id: str | None = None) -> str:
    """A ``<table>`` of the shown columns, in a horizontally scrolling wrapper: the caption, numbers
    right-aligned with their confidence interval ``[low, high]`` after them, the best value of each
    block bold with a visually hidden "(best)" for screen readers, red shading by rank when the table
    is shaded, rows of published numbers (source "reported") marked so, each cell's value in
    ``data-value`` (what the page's script sorts by).

    sortable: header cells carry ``data-sort`` (the page's script makes them buttons; without it the
    table reads the same); links: method -> the page anchor its name links to; hide_empty: leave out
    the shown columns that have no value in any row."""
    frame = table.frame
    links = links or {}
    bold = best_cells(table)
    shades = shade_levels(table)
    columns = [c for c in table.columns if not (hide_empty and frame[c].map(_missing).all())] if len(frame) else \
        list(table.columns)
    numeric = {c: _numeric_column(frame, c) for c in columns}
    attributes = f' id="{html.escape(table_id)}"' if table_id else ""
    classes = "data sortable" if sortable else "data"
    lines = [f'<div class="table-wrap"><table class="{classes}"{attributes}>',
             f"<caption>{html.escape(table.caption)}</caption>", "<thead><tr>"]
    for column in columns:
        cells = ['scope="col"', f'class="{"num" if numeric[column] else "text"}"']
        title = _HTML_TITLES.get(_base_column(column))
        if title:
            cells.append(f'title="{html.escape(title)}"')
        if sortable:
            first = "descending" if (table.best.get(column) == "max" or _base_column(column) in _DESCENDING_FIRST
                                     or column == "rank change") else "ascending"
            cells.append(f'data-sort="{"number" if numeric[column] else "text"}" data-first="{first}"')
            if column == "rank" and frame[column].is_monotonic_increasing:
                cells.append('aria-sort="ascending"')
        lines.append(f"<th {' '.join(cells)}>{_html_header(column)}</th>")
    lines.append("</tr></thead>")
    lines.append("<tbody>")
    previous = None
    for position, row in enumerate(frame.itertuples(index=False)):
        record = dict(zip(frame.columns, row))
        row_classes = []
        if record.get("source") == "reported":
            row_classes.append("reported")
        if table.rule_between is not None:
            current = str(record[table.rule_between])
            if previous is not None and current != previous:
                row_classes.append("block-start")
            previous = current
        lines.append(f'<tr class="{" ".join(row_classes)}">' if row_classes else "<tr>")
        for column in columns:
            lines.append(_html_cell(table, record, position, column, numeric[column], bold, shades, links))
        lines.append("</tr>")
    lines.append("</tbody></table></div>")
    return "\n".join(lines) + "\n"


def _html_cell(table: Table, record: dict, position: int, column: str, numeric: bool, bold, shades, links) -> str:
    value = record[column]
    shown = _MD_PARAMETERS.get(value, value) if column == "parameter" else value
    text = html.escape(_text(shown, column, table))
    if (position, column) in bold:
        text = f'<strong>{text}</strong><span class="visually-hidden"> (best)</span>'
    if column == "method" and not _missing(value):
        anchor = links.get(str(value))
        if anchor is not None and record.get("source") != "reported":
            text = f'<a href="#{html.escape(anchor)}">{text}</a>'
        if record.get("source") == "reported":
            text += ' <span class="badge" title="published numbers (SPEC §9), not measured here">reported</span>'
    if column in table.intervals and not _missing(value):
        low, high = (record[c] for c in table.intervals[column])
        if not _missing(low):
            decimals = max(1, table.decimals - 1)
            text += (f' <span class="ci" title="bootstrap confidence interval">'
                     f'[{low:.{decimals}f}, {high:.{decimals}f}]</span>')
    classes = ["num" if numeric else "text"] + (["method"] if column == "method" else [])
    if (position, column) in bold:
        classes.append("best")
    style = ""
    if (position, column) in shades:
        level = shades[(position, column)]
        style = f' style="background-color: rgb(255, {round(255 * (1 - level))}, {round(255 * (1 - level))})"'
    if numeric:
        data = "" if _missing(value) else repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)
        return f'<td class="{" ".join(classes)}" data-value="{data}"{style}>{text}</td>'
    return f'<td class="{" ".join(classes)}"{style}>{text}</td>'

