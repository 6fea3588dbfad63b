"""The report layer: tables (CSV, Markdown, LaTeX) and figures of evaluated runs (``bopdist tables``).

- :mod:`~bopdist_eval.report.runs`: run folders, score JSONs, sweeps; per-instance re-scoring.
- :mod:`~bopdist_eval.report.tables`: the paper's table layouts as data, bootstrap intervals.
- :mod:`~bopdist_eval.report.formats`: CSV / Markdown / LaTeX writers.
- :mod:`~bopdist_eval.report.so3`, :mod:`~bopdist_eval.report.figures`: plots.
- :mod:`~bopdist_eval.report.build`: everything for a set of runs (:func:`write_report`).
"""

from bopdist_eval.report.build import ReportParams, ReportSummary, write_report
from bopdist_eval.report.runs import InstanceScorer, Run, Sweep, load_run, load_runs, load_sweep

__all__ = ["InstanceScorer", "ReportParams", "ReportSummary", "Run", "Sweep", "load_run", "load_runs", "load_sweep",
           "write_report"]
