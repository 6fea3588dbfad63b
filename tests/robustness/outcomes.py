"""The outcome table of the robustness cases: ``python -m tests.robustness.outcomes [--code DIR]``.

``--code DIR`` runs the cases against another checkout's ``bopdist_eval`` (e.g. a git worktree of
an older commit), which is how the "before" column of the issue's table was made. ``--markdown``
prints a Markdown table (case, expected, outcome).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--code", type=Path, default=None, help="checkout whose bopdist_eval is run")
    parser.add_argument("--markdown", action="store_true")
    parser.add_argument("--only", default=None, help="run the cases whose id contains this text")
    args = parser.parse_args(argv)
    if args.code is not None:
        sys.path.insert(0, str(args.code.resolve()))
    from tests.robustness.cases import all_cases
    from tests.robustness.kit import assert_outcome, run_case

    import bopdist_eval

    print(f"code: {Path(bopdist_eval.__file__).parent}", file=sys.stderr)
    rows = []
    for case in all_cases():
        if args.only and args.only not in case.id:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            try:
                outcome = run_case(case, Path(tmp))
                summary = outcome.summary()
                try:
                    assert_outcome(case, outcome, Path(tmp))
                    verdict = "as expected"
                except AssertionError as failure:
                    # A score check that fails on an exit-0 run is a wrong number scored silently.
                    reason = str(failure).splitlines()[0] if str(failure) else "a check failed"
                    verdict = f"NOT as expected ({reason[:120]})"
            except Exception as error:  # noqa: BLE001 - a case whose build fails on old code
                summary, verdict = f"case could not run: {type(error).__name__}: {error}", "NOT as expected"
        rows.append((case.id, case.expect, summary.replace("|", "\\|").replace("\n", " ")[:300],
                     verdict.replace("|", "\\|")))
        if not args.markdown:
            print(f"{case.id:<48} {case.expect:<8} {verdict[:14]:<14} {summary[:200]}")
    if args.markdown:
        print("| case | expected | outcome | verdict |\n|---|---|---|---|")
        for row in rows:
            print(f"| {row[0]} | {row[1]} | {row[2]} | {row[3]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
