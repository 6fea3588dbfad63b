"""Every robustness case, from the per-area modules (each holds a ``CASES`` list of kit.Case)."""

from __future__ import annotations

import importlib

from tests.robustness.kit import Case

AREA_MODULES = ("cases_outputs", "cases_dataset", "cases_results", "cases_runs")


def all_cases() -> list[Case]:
    cases: list[Case] = []
    for name in AREA_MODULES:
        try:
            module = importlib.import_module(f"tests.robustness.{name}")
        except ModuleNotFoundError as error:
            if error.name == f"tests.robustness.{name}":
                continue
            raise
        cases.extend(module.CASES)
    ids = [case.id for case in cases]
    duplicates = {i for i in ids if ids.count(i) > 1}
    if duplicates:
        raise ValueError(f"duplicate case ids: {sorted(duplicates)}")
    return cases
