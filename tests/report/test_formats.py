"""CSV / Markdown / LaTeX writers: bold best, shading, booktabs structure, and a pdflatex build."""

from __future__ import annotations

import io
import re
import shutil
import subprocess

import pandas as pd
import pytest

from bopdist_eval.report.formats import latex_document, tex_escape, to_csv, to_latex, to_markdown, write_table
from bopdist_eval.report.tables import ablation_table, best_pose_table, distribution_table


def test_markdown_bold_best_and_intervals():
    table = distribution_table([], reported=True)
    table.frame["P_MPD_ci_low"], table.frame["P_MPD_ci_high"] = 0.5, 0.7
    table.intervals = {"P_MPD": ("P_MPD_ci_low", "P_MPD_ci_high")}
    text = to_markdown(table)
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    assert lines[0].startswith("| rank | method |")
    assert "| 1 | Corr2Distrib | reported |" in lines[1]
    assert "**0.623** [0.500, 0.700]" in lines[1] and "**0.328**" in lines[3]
    assert "| 0.612 [0.500, 0.700] |" in lines[2]


def test_csv_keeps_every_column_at_full_precision():
    table = ablation_table(None, reported=True)
    frame = pd.read_csv(io.StringIO(to_csv(table)))
    assert list(frame.columns) == ["source", "parameter", "value", "P_MPD", "R_MPD", "P_MSD", "R_MSD", "name",
                                   "is_default", "rank_score"]
    assert frame.loc[0, "P_MPD"] == 0.622 and frame.loc[0, "rank_score"] == pytest.approx((0.622 + 0.875 + 0.277
                                                                                           + 0.625) / 4)


def _check_latex_structure(tex: str, columns: int):
    assert tex.count(r"\toprule") == 1 and tex.count(r"\bottomrule") == 1
    assert tex.count("{") == tex.count("}")
    rows = [line for line in tex.splitlines() if line.endswith(r"\\") and "&" in line]
    assert rows and all(line.count("&") == columns - 1 for line in rows)


def test_latex_booktabs_bold_and_red_shading():
    table = ablation_table(None, reported=True)
    tex = to_latex(table)
    _check_latex_structure(tex, len(table.columns))
    assert tex.startswith(r"\begin{table}") and r"\begin{tabular}{llrrrrr}" in tex
    assert tex.count(r"\midrule") == 1 + 3  # header rule + between the 4 parameter blocks
    assert r"$\tau_{\mathrm{corr}}$" in tex
    k3 = next(line for line in tex.splitlines() if line.startswith("reported & $k$ & 3 &"))
    # P_MSD 0.277 is the best of the k block: bold and the darkest red; R_MSD 0.625 the lightest.
    assert r"\cellcolor[rgb]{1,0.450,0.450}\textbf{0.277}" in k3
    assert r"\cellcolor[rgb]{1,0.920,0.920}0.625" in k3
    assert len(re.findall(r"\\cellcolor", tex)) == 17 * 4


def test_latex_escapes_and_long_tables():
    assert tex_escape("gt_oracle 50% & #1") == r"gt\_oracle 50\% \& \#1"
    table = best_pose_table([], reported=True)
    tex = to_latex(table)
    _check_latex_structure(tex, len(table.columns))
    assert r"\textbf{0.854}" in tex and r"\textbf{0.693}" in tex and r"\textbf{0.719}" in tex
    assert r"\cellcolor" not in tex
    long = best_pose_table([], reported=True)
    long.frame = pd.concat([long.frame] * 10, ignore_index=True)
    assert to_latex(long).startswith(r"\begin{longtable}")


def test_latex_document_inputs_fragments():
    document = latex_document(["distribution.tex", "ablation.tex"])
    assert document.startswith(r"\documentclass{article}")
    for package in ("booktabs", "colortbl", "xcolor", "longtable"):
        assert rf"\usepackage{{{package}}}" in document
    assert r"\input{distribution}" in document and r"\input{ablation}" in document
    assert document.rstrip().endswith(r"\end{document}")


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex is not installed")
def test_tables_compile_with_pdflatex(tmp_path):
    tables = [distribution_table([], reported=True), best_pose_table([], reported=True),
              ablation_table(None, reported=True)]
    long = best_pose_table([], reported=True)
    long.name = "long"
    long.frame = pd.concat([long.frame] * 10, ignore_index=True)
    tables.append(long)
    for table in tables:
        write_table(table, tmp_path)
    (tmp_path / "tables.tex").write_text(latex_document([f"{t.name}.tex" for t in tables]))
    done = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:]
    assert (tmp_path / "tables.pdf").stat().st_size > 0
