"""The HTML report in a real browser: headless Chromium (driven through the DevTools protocol,
tests/report/chromium.py) renders report.html, a screenshot is taken and checked for content, the
figures load, the page fits a laptop screen, and clicks on column headers sort the leaderboard; with
JavaScript off the page reads the same, unsorted.

Skipped when no Chromium is installed (``make install`` installs the system package ``chromium``
where apt-get is available). Screenshots go to $BOPDIST_SCREENSHOT_DIR when it is set (to look at
them), else to the test's temporary folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from bopdist_eval.evaluate.harness import EvalParams, run_evaluation
from bopdist_eval.report.build import ReportParams, write_report
from bopdist_eval.report.runs import load_runs
from tests.conftest import make_tiny_dataset
from tests.report.chromium import Browser, find_browser
from tests.report.helpers import FixedPoses, with_images

BROWSER = find_browser()
pytestmark = pytest.mark.skipif(BROWSER is None, reason="no Chromium on PATH (chromium, chromium-browser or "
                                                        "google-chrome): `make install` installs it with apt-get "
                                                        "(package chromium); the HTML report's browser test is skipped")
WIDTH, HEIGHT = 1366, 900  # a laptop screen


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    """report.html of a run folder of the tiny dataset with the published rows beside it."""
    root = tmp_path_factory.mktemp("browser")
    dataset = make_tiny_dataset(root)
    with_images(dataset)
    run = run_evaluation(FixedPoses("distrib-method"), dataset, root / "run", EvalParams(), progress=False).out_dir
    write_report(load_runs([run]), root / "out", None, ReportParams(bootstrap=20, so3_instances=1, reported=True))
    return root / "out" / "report.html"


def _shots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("BOPDIST_SCREENSHOT_DIR") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _column(browser: Browser, table: str, label: str) -> int:
    """The index of the column whose header reads ``label`` (its text, sub-labels included)."""
    index = browser.evaluate(f"Array.from(document.querySelectorAll('#{table} thead th'))"
                             f".findIndex(th => th.textContent.replace(/[^A-Za-z_ ]/g, '').trim() === '{label}')")
    assert index >= 0, f"no column {label} in {table}"
    return index


def _values(browser: Browser, table: str, index: int, numeric: bool = True) -> list:
    cell = f"r.cells[{index}]"
    read = f"parseFloat({cell}.dataset.value)" if numeric else f"{cell}.textContent.trim()"
    return browser.evaluate(f"Array.from(document.querySelectorAll('#{table} tbody tr')).map(r => {read})")


def _aria_sort(browser: Browser, table: str) -> list:
    return browser.evaluate(f"Array.from(document.querySelectorAll('#{table} thead th'))"
                            ".map(th => th.getAttribute('aria-sort'))")


def test_report_in_chromium_screenshot_figures_and_sorting(report, tmp_path):
    shots = _shots(tmp_path)
    with Browser(BROWSER, WIDTH, HEIGHT) as browser:
        browser.open(report.as_uri())
        errors = [e for e in browser.events if e.get("method") == "Runtime.exceptionThrown"]
        assert not errors, errors
        top = browser.screenshot(shots / "report_top.png")
        browser.screenshot(shots / "report_full.png", full_page=True)
        image = np.asarray(Image.open(top).convert("RGB"))
        assert image.shape == (HEIGHT, WIDTH, 3)
        # Not blank: text, tables and colours (pixel spread and many distinct colours).
        assert image.std() > 15 and len(np.unique(image.reshape(-1, 3), axis=0)) > 100
        # The leaderboard is on the first screen; the page fits the laptop's width (wide tables scroll inside).
        top_of_board = browser.evaluate("document.querySelector('#table-distribution').getBoundingClientRect().top")
        assert 0 < top_of_board < HEIGHT
        assert browser.evaluate("document.documentElement.scrollWidth") <= WIDTH
        # Every figure decodes (PNG data URIs) and is shown at a real size.
        images = browser.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
                                  "i.getBoundingClientRect().width, i.alt.length])")
        assert len(images) >= 5 and all(done and natural > 0 and shown > 100 and alt > 20
                                        for done, natural, shown, alt in images)
        # The script turned the sortable headers into buttons; rank is the order as written.
        table = "table-distribution"
        assert browser.evaluate(f"document.querySelectorAll('#{table} thead th button').length") >= 10
        rank = _column(browser, table, "rank")
        assert _values(browser, table, rank) == [1, 2, 3, 4] and _aria_sort(browser, table)[rank] == "ascending"
        # A click on P_MPD sorts by it, largest first; a second click reverses; aria-sort follows.
        p_mpd = _column(browser, table, "PMPD")
        browser.click(f"#{table} thead th:nth-child({p_mpd + 1}) button")
        values = _values(browser, table, p_mpd)
        assert values == sorted(values, reverse=True) and values != _values(browser, table, p_mpd)[::-1]
        sort = _aria_sort(browser, table)
        assert sort[p_mpd] == "descending" and sort[rank] is None
        browser.click(f"#{table} thead th:nth-child({p_mpd + 1}) button")
        assert _values(browser, table, p_mpd) == sorted(values) and _aria_sort(browser, table)[p_mpd] == "ascending"
        # Text columns sort by their text.
        method = _column(browser, table, "method")
        browser.click(f"#{table} thead th:nth-child({method + 1}) button")
        names = _values(browser, table, method, numeric=False)
        assert [n.lower() for n in names] == sorted(n.lower() for n in names)
        assert browser.evaluate("document.getElementById('sort-status').textContent").startswith("Table sorted by")
        browser.screenshot(shots / "report_sorted.png")

        # Without JavaScript: the same tables and figures, plain headers, rows as written.
        browser.send("Emulation.setScriptExecutionDisabled", {"value": True}, session=True)
        browser.open(report.as_uri())
        assert browser.evaluate("document.querySelectorAll('th button').length") == 0
        assert _values(browser, table, rank) == [1, 2, 3, 4]
        assert browser.evaluate("Array.from(document.images).every(i => i.complete && i.naturalWidth > 0)")
        browser.screenshot(shots / "report_no_script.png")
