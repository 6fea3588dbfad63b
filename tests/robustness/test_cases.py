"""Each robustness case (tests/robustness/cases_*.py): the expected error, warning or score, and no
input file changed."""

from __future__ import annotations

import pytest

from tests.robustness.cases import all_cases
from tests.robustness.kit import assert_outcome, run_case

CASES = all_cases()


@pytest.mark.parametrize("case", CASES, ids=[case.id for case in CASES])
def test_case(case, tmp_path):
    outcome = run_case(case, tmp_path)
    assert_outcome(case, outcome, tmp_path)
