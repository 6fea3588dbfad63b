"""The report layer: tables (CSV, Markdown, LaTeX), figures and an HTML page of evaluated runs
(``bopdist tables``; the page of ``bopdist score DIR --out`` too).

It reads run folders only — their JSONs, the per-instance records the harness wrote
(instances.csv / instances.npz) and its image crops (crops/) — plus score JSONs and sweep.json; it
never opens a dataset, a GT source or predictions.csv, and imports nothing of the evaluation layer.

- :mod:`~bopdist_eval.report.runs`: run folders (with their records), score JSONs, sweeps.
- :mod:`~bopdist_eval.report.tables`: the paper's table layouts as data, bootstrap intervals.
- :mod:`~bopdist_eval.report.formats`: CSV / Markdown / LaTeX writers.
- :mod:`~bopdist_eval.report.so3`, :mod:`~bopdist_eval.report.figures`: plots.
- :mod:`~bopdist_eval.report.html`: the self-contained page (report.html).
- :mod:`~bopdist_eval.report.build`: everything for a set of runs (:func:`write_report`).
"""

from bopdist_eval.report.build import ReportParams, ReportSummary, write_report
from bopdist_eval.report.runs import Run, Sweep, load_run, load_runs, load_sweep

__all__ = ["ReportParams", "ReportSummary", "Run", "Sweep", "load_run", "load_runs", "load_sweep", "write_report"]
