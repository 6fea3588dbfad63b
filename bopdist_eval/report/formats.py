"""Writing a :class:`~bopdist_eval.report.tables.Table`: CSV (every column, full precision),
Markdown (shown columns, best in bold, confidence intervals in brackets) and LaTeX (booktabs, best
in ``\\textbf``, optional red ``\\cellcolor`` shading by rank, darker = better), plus a standalone
document that ``\\input``'s every table and compiles with pdflatex.
"""

from __future__ import annotations

import math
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
