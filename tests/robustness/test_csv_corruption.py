"""Random corruptions of a valid results CSV never give a traceback (issue: reliability).

A seeded generator damages the kit's GT submission (BOP19 and distribution columns) a few hundred
ways: fields dropped or duplicated, numbers replaced by NaN / inf / huge / strings / nothing,
lines truncated, commas added, columns swapped, binary junk, headers damaged. Each variant goes
through ``read_results`` in both modes, a sample through ``bopdist score``:

- strict either reads the file or raises one ``ResultsFileError`` ``FILE[:LINE]: problem``, and that
  problem is the first one lenient mode records;
- lenient raises only for what no row skipping can fix (line 1 not UTF-8 text: not a CSV file; a
  header it cannot interpret); every row it keeps is valid (finite, ids >= 0, a rotation);
- the CLI exits 0, or 2 with one line ``bopdist: error: FILE[:LINE]: problem``; no Python warning.
"""

from __future__ import annotations

import random
import re

import numpy as np
import pytest

from tests.robustness.kit import csv_text, make_dataset, run_bopdist, submission_rows

BOP19 = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
DISTRIBUTION = BOP19 + ("inst_id", "weight")
VARIANTS = 400
CLI_VARIANTS = 50

REPLACEMENTS = ["nan", "NaN", "inf", "-inf", "1e400", "-1e400", "1e20", "-1e300", "1.7976931348623157e308",
                "99999999999999999999", "-99999999999999999999", "18446744073709551616", "-1", "-0.5", "0",
                "abc", "", " ", "0x10", "1_000", "1e", "--1", "+", "\u0661", "\u00bd", "None", "'1'", "1 2"]
JUNK = [b"\x00", b"\xff\xfe", b"\x80", b"\xc3", b"\x1b[31m", b"\r", b"\t", b"\xef\xbb\xbf", b"\x7f", "\u2028".encode()]


def _valid_text(distribution: bool) -> str:
    rows = submission_rows()
    if distribution:
        rows = [dict(row, weight=f"{0.25 * (index + 1)!r}") for index, row in enumerate(rows)]
    return csv_text(rows, DISTRIBUTION if distribution else BOP19)


def _corrupt(text: str, rng: random.Random) -> bytes:
    """One to three random corruptions of ``text``."""
    lines = text.splitlines()
    junk: list[tuple[int, bytes]] = []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice(["drop", "duplicate", "replace", "replace", "replace", "truncate", "comma", "swap",
                           "junk", "header", "line", "blank"])
        index = rng.randrange(len(lines)) if lines else 0
        fields = lines[index].split(",") if lines else [""]
        if kind == "drop" and len(fields) > 1:
            del fields[rng.randrange(len(fields))]
        elif kind == "duplicate":
            position = rng.randrange(len(fields))
            fields.insert(position, fields[position])
        elif kind == "replace":
            position = rng.randrange(len(fields))
            tokens = fields[position].split(" ")
            tokens[rng.randrange(len(tokens))] = rng.choice(REPLACEMENTS)
            fields[position] = " ".join(tokens)
        elif kind == "truncate":
            joined = "\n".join(lines)
            return joined[: rng.randrange(len(joined) + 1)].encode("utf-8")
        elif kind == "comma":
            line = lines[index] if lines else ""
            cut = rng.randrange(len(line) + 1)
            fields = (line[:cut] + "," + line[cut:]).split(",")
        elif kind == "swap" and len(fields) > 1:
            a, b = rng.sample(range(len(fields)), 2)
            fields[a], fields[b] = fields[b], fields[a]
        elif kind == "junk":
            junk.append((rng.randrange(len(text) + 1), rng.choice(JUNK)))
        elif kind == "header" and lines:
            lines[0] = rng.choice(["", lines[0].replace("score", "confidence"), lines[0] + ",extra",
                                   lines[0] + ",weight,weight", lines[0].upper(), lines[0][:-3]])
            continue
        elif kind == "line" and lines:
            lines.insert(rng.randrange(len(lines) + 1), lines[index])
            continue
        elif kind == "blank":
            lines.insert(rng.randrange(len(lines) + 1), rng.choice(["", "   ", ",,,", "#"]))
            continue
        if lines:
            lines[index] = ",".join(fields)
    data = ("\n".join(lines) + rng.choice(["\n", "", "\r\n"])).encode("utf-8")
    for position, chunk in sorted(junk, reverse=True):
        position = min(position, len(data))
        data = data[:position] + chunk + data[position:]
    return data


def _variants(count: int, seed: int) -> list[tuple[str, bytes]]:
    rng = random.Random(seed)
    texts = {False: _valid_text(False), True: _valid_text(True)}
    return [(f"v{k:03d}", _corrupt(texts[k % 3 == 2], rng)) for k in range(count)]


FILE_LEVEL = re.compile(r":1: (not UTF-8 text|header must start|unknown column|column '\w+' appears twice)")


def _assert_valid_rows(results) -> None:
    for column in (results.score, results.R, results.t, results.time, results.weight):
        assert np.all(np.isfinite(column))
    for column in (results.scene_id, results.im_id, results.obj_id):
        assert np.all(column >= 0)
    assert np.all(results.weight >= 0)
    if results.has_inst_id:
        assert np.all(results.inst_id >= 0)
    deviation = np.abs(results.R @ np.swapaxes(results.R, 1, 2) - np.eye(3)).max(axis=(1, 2), initial=0.0)
    assert np.all(deviation <= 1e-3) and np.all(np.linalg.det(results.R) > 0)
    assert np.all(np.diff(results.line) > 0)


def test_random_corruptions_read_or_fail_with_one_line(tmp_path):
    from bopdist_eval.data.results import ResultsFileError, read_results

    outcomes = {"read": 0, "strict error": 0, "lenient error": 0}
    for name, data in _variants(VARIANTS, seed=13):
        path = tmp_path / f"{name}_lmo-test.csv"
        path.write_bytes(data)
        try:
            strict = read_results(path)
            strict_error = None
        except ResultsFileError as error:
            strict, strict_error = None, error
            assert re.match(rf"{re.escape(str(path))}(:\d+)?: \S", str(error)), str(error)
            assert "\n" not in str(error)
        try:
            lenient = read_results(path, strict=False)
        except ResultsFileError as error:
            # Only what no skipping of rows can fix; then strict fails the same way.
            assert FILE_LEVEL.search(str(error)), f"{name}: lenient raised for {error}\n{data!r}"
            assert strict_error is not None and str(strict_error) == str(error)
            outcomes["lenient error"] += 1
            continue
        _assert_valid_rows(lenient)
        text_lines = data.decode("utf-8", "replace").replace("\r\n", "\n").replace("\r", "\n").count("\n") + 1
        assert len(lenient) + lenient.skipped_rows <= text_lines
        if strict_error is None:
            outcomes["read"] += 1
            assert lenient.issues == [] and len(lenient) == len(strict)
            assert np.array_equal(lenient.t, strict.t) and np.array_equal(lenient.line, strict.line)
        else:
            outcomes["strict error"] += 1
            # Strict stops at the first problem in file order; lenient records it too, and before it
            # at most a warning about the rows it kept (all weights 0: line 1).
            first = strict_error.issue
            earlier = [i for i in lenient.issues if i.line < first.line] if first is not None else []
            assert first in lenient.issues and all("column 'weight' is 0" in i.problem for i in earlier), (
                f"{name}: strict {strict_error}, lenient {[str(i) for i in lenient.issues]}\n{data!r}")
    # The generator does exercise every outcome.
    assert all(count >= 10 for count in outcomes.values()), outcomes


@pytest.fixture(scope="module")
def bop_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("corruption")
    make_dataset(root / "bop")
    return root


ERROR_LINE = re.compile(r"^bopdist: error: \S+?(:\d+)?: \S")


MODES = {"strict": ["score"], "lenient": ["score", "--lenient"],
         "distribution-lenient": ["score-distrib", "--weighted", "--lenient"]}


@pytest.mark.parametrize("mode", list(MODES))
def test_random_corruptions_through_the_cli(bop_root, mode):
    codes = {0: 0, 2: 0}
    for name, data in _variants(CLI_VARIANTS, seed=29):
        path = bop_root / "subs" / f"{name}_lmo-test.csv"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(data)
        command, *options = MODES[mode]
        argv = [command, str(path.relative_to(bop_root)), "--bop-path", "bop", "--quiet", *options]
        code, _, stderr, escaped, python_warnings = run_bopdist(argv, bop_root)
        assert escaped is None, f"{name}: traceback\n{stderr}\n{data!r}"
        assert not python_warnings, f"{name}: {python_warnings}"
        assert code in (0, 2), f"{name}: exit {code}\n{stderr}"
        errors = [line for line in stderr.splitlines() if line.startswith("bopdist: error:")]
        if code == 2:
            assert len(errors) == 1 and ERROR_LINE.match(errors[0]), f"{name}: {stderr}"
            if mode != "strict":
                assert FILE_LEVEL.search(errors[0]), f"{name}: lenient failed on a row problem: {errors[0]}"
        else:
            assert not errors
        codes[code] += 1
    assert codes[2 if mode == "strict" else 0] >= 10, codes
