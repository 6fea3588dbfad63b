"""Results files: no bad value is scored silently, one absurd row changes nothing else (issue: reliability).

Every case starts from the kit's dataset and its GT written as a submission (AR 1), and changes
one thing: an absurd but finite t, a bad weight or inst_id, ids beyond int64, rows that match no
target. Scores are checked against the same file without the bad row.
"""

from __future__ import annotations

import json
from pathlib import Path

from tests.robustness.kit import Case, csv_text, make_dataset, run_bopdist, submission_rows, write_submission

AREA = "silently wrong scores"
TRACEBACKS = "tracebacks instead of the tool's error"
DISTRIBUTION_COLUMNS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time", "inst_id", "weight")
SUBMISSION = "subs/x_lmo-test.csv"
REFERENCE = "subs/ref_lmo-test.csv"   # the same rows without the bad one (a case's check scores it)


def _score(command: str, path: str, *options: str) -> list[str]:
    return [command, path, "--bop-path", "bop", "--out", "out/x.json", "--quiet", *options]


def _write(tmp: Path, name: str, rows: list[dict], columns=None, header: bool = True) -> None:
    (tmp / name).parent.mkdir(parents=True, exist_ok=True)
    if columns is None:
        write_submission(tmp / name, rows, header=header)
    else:
        (tmp / name).write_text(csv_text(rows, columns, header=header))


def _with_weight(rows: list[dict], weight: str = "1.0") -> list[dict]:
    return [dict(row, weight=row.get("weight", weight)) for row in rows]


# ----------------------------------------------------------------------------------------------
# 1. A row with a finite but absurd t: a wrong pose, the other rows score exactly as without it.


def _absurd_bop19(t: str, R: str | None = None):
    """Image 0 holds two instances of object 1 (inst_count 2): the second one's row is replaced by
    an absurd one, so both are among the top-2 estimates of that target."""
    def build(tmp: Path) -> list[str]:
        make_dataset(tmp / "bop")
        rows = submission_rows()
        absurd = dict(rows[1], t=t, score="0.5", R=R or rows[1]["R"])
        _write(tmp, SUBMISSION, [rows[0], absurd] + rows[2:])
        _write(tmp, REFERENCE, [rows[0]] + rows[2:])
        return _score("score", SUBMISSION)
    return build


def _absurd_distribution(t: str):
    """Every GT row plus an absurd row for instance 0 of image 0 with weight 0 (--weighted): the
    weighted precision and every recall are those of the file without it."""
    def build(tmp: Path) -> list[str]:
        make_dataset(tmp / "bop")
        rows = _with_weight(submission_rows())
        absurd = dict(rows[0], t=t, score="0.5", weight="0.0")
        _write(tmp, SUBMISSION, rows[:1] + [absurd] + rows[1:], DISTRIBUTION_COLUMNS)
        _write(tmp, REFERENCE, rows, DISTRIBUTION_COLUMNS)
        return _score("score-distrib", SUBMISSION, "--weighted")
    return build


def _huge_weights(tmp: Path) -> list[str]:
    """Two hypotheses per instance (the GT twice), weight 1e308 each: the sums overflow float64."""
    make_dataset(tmp / "bop")
    rows = submission_rows()
    _write(tmp, SUBMISSION, _with_weight(rows + rows, "1e308"), DISTRIBUTION_COLUMNS)
    _write(tmp, REFERENCE, _with_weight(rows + rows, "1.0"), DISTRIBUTION_COLUMNS)
    return _score("score-distrib", SUBMISSION, "--weighted")


def _numbers(score: dict) -> dict:
    """The scores of an output JSON, without run-dependent keys (time, pair counts, issues)."""
    drop = {"seconds", "pose_pairs", "issues"}
    return {key: value for key, value in score.items() if key not in drop}


def _same_as_reference(command: str, *options: str):
    def check(tmp: Path, outcome) -> None:
        assert not outcome.runtime_warnings, outcome.runtime_warnings
        code, _, stderr, escaped, python_warnings = run_bopdist(
            [command, REFERENCE, "--bop-path", "bop", "--out", "out/ref.json", "--quiet", *options], tmp)
        assert code == 0 and escaped is None and not python_warnings, stderr
        got = json.loads((tmp / "out" / "x.json").read_text())
        expected = json.loads((tmp / "out" / "ref.json").read_text())
        assert _numbers(got) == _numbers(expected)
        if command == "score":  # the absurd row really is among the scored ones: one target of five missed
            assert got["mssd"]["AR"] == got["mspd"]["AR"] == 0.8
    return check


# ----------------------------------------------------------------------------------------------
# 2. Distribution files: weights and inst_id.


def _distribution(perturb, *options: str, command: str = "score-distrib"):
    def build(tmp: Path) -> list[str]:
        make_dataset(tmp / "bop")
        rows = _with_weight(submission_rows())
        rows = [row for row in (perturb(index, row) for index, row in enumerate(rows)) if row is not None]
        _write(tmp, SUBMISSION, rows, DISTRIBUTION_COLUMNS)
        return _score(command, SUBMISSION, *options)
    return build


def _set(index: int, **fields):
    return lambda i, row: dict(row, **fields) if i == index else row


def _all(**fields):
    return lambda i, row: dict(row, **fields)


def _check_skipped(count: int):
    def check(tmp: Path, outcome) -> None:
        assert json.loads((tmp / "out" / "x.json").read_text())["skipped_rows"] == count
    return check


def _check_weighted_precision(expected: float):
    def check(tmp: Path, outcome) -> None:
        score = json.loads((tmp / "out" / "x.json").read_text())
        assert score["mpd"]["P"] == expected and score["msd"]["P"] == expected
    return check


def _check_ignored(count: int):
    def check(tmp: Path, outcome) -> None:
        assert json.loads((tmp / "out" / "x.json").read_text())["ignored_hypotheses"] == count
    return check


# ----------------------------------------------------------------------------------------------
# 3. Files none of whose rows is for a target.


def _bop19(perturb=None, header: bool = True, text: str | None = None, command: str = "score",
           distribution: bool = False, *options: str):
    def build(tmp: Path) -> list[str]:
        make_dataset(tmp / "bop")
        (tmp / SUBMISSION).parent.mkdir(parents=True, exist_ok=True)
        if text is not None:
            (tmp / SUBMISSION).write_text(text)
        else:
            rows = submission_rows(perturb)
            if distribution:
                _write(tmp, SUBMISSION, _with_weight(rows), DISTRIBUTION_COLUMNS, header=header)
            else:
                _write(tmp, SUBMISSION, rows, header=header)
        return _score(command, SUBMISSION, *options)
    return build


def _check_zero_and_warned(tmp: Path, outcome) -> None:
    score = json.loads((tmp / "out" / "x.json").read_text())
    assert score["AR"] == 0.0
    assert any("nothing to score" in issue or "none of its" in issue for issue in score["issues"])


def _check_perfect(tmp: Path, outcome) -> None:
    score = json.loads((tmp / "out" / "x.json").read_text())
    assert score["mssd"]["AR"] == 1.0 and score["mspd"]["AR"] == 1.0 and score["issues"] == []


def _with_non_target_rows(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    rows = submission_rows()
    extra = [dict(rows[0], im_id="7"), dict(rows[1], scene_id="2"), dict(rows[2], obj_id="1", score="0.01")]
    _write(tmp, SUBMISSION, rows + extra)
    return _score("score", SUBMISSION)


HEADER = "scene_id,im_id,obj_id,score,R,t,time\n"
ROTATION_ERROR = "1 0 0 0 1 0 0 0 1.5"

CASES = [
    # 1. absurd t
    Case("results/absurd-t-1e20", AREA, "a row with t = 1e20 mm is a wrong pose; the other rows score as without it",
         _absurd_bop19("1e20 0.0 800.0"), "ok", check=_same_as_reference("score")),
    Case("results/absurd-t-1e300", AREA, "a row with t ~ 1e300 mm (squares overflow float64 too)",
         _absurd_bop19("1e300 -1e300 800.0"), "ok", check=_same_as_reference("score")),
    Case("results/absurd-t-max-float", AREA,
         "t at the largest float64 and an R at the edge of the reader's rotation tolerance",
         _absurd_bop19("1.7976931348623157e308 -1.7976931348623157e308 1.7976931348623157e308",
                       "1.0004 0 0 0 1.0004 0 0 0 1.0004"),
         "ok", check=_same_as_reference("score")),
    Case("results/absurd-t-depth-1e306", AREA, "t = (0, 0, 1e306): K t overflows float64 in the projection (MSPD)",
         _absurd_bop19("0.0 0.0 1e306"), "ok", check=_same_as_reference("score")),
    Case("results/absurd-t-distribution", AREA,
         "score-distrib --weighted: an absurd row of weight 0 changes neither precision nor recall",
         _absurd_distribution("1e20 -1e20 800.0"), "ok", check=_same_as_reference("score-distrib", "--weighted")),
    Case("results/absurd-t-distribution-1e300", AREA, "the same with t ~ 1e300",
         _absurd_distribution("1e300 0.0 1e300"), "ok", check=_same_as_reference("score-distrib", "--weighted")),
    # 2. distribution files
    Case("results/distrib-huge-weights", AREA,
         "weights 1e308 (finite): the weighted precision is that of equal weights, not inf / inf = NaN",
         _huge_weights, "ok", check=_same_as_reference("score-distrib", "--weighted")),
    Case("results/distrib-negative-weight", AREA, "a negative weight (precision 1.005 before) is a row problem",
         _distribution(_set(1, weight="-0.005"), "--weighted"), "error",
         pattern=r"x_lmo-test\.csv:3: weight must be >= 0, found '-0\.005'$"),
    Case("results/distrib-negative-weight-lenient", AREA, "--lenient: the row is skipped, with a warning",
         _distribution(_set(1, weight="-0.005"), "--weighted", "--lenient"), "warning",
         pattern=r"x_lmo-test\.csv:3: weight must be >= 0", check=_check_skipped(1)),
    Case("results/distrib-all-zero-weights", AREA,
         "--weighted with every weight 0: scored (weighted precision 0), with a warning naming the instances",
         _distribution(_all(weight="0"), "--weighted"), "warning",
         pattern=r"weighted precision: the hypotheses of 5 target instance\(s\) all have weight 0",
         check=_check_weighted_precision(0.0)),
    Case("results/distrib-all-zero-weights-unweighted", AREA,
         "every weight 0 without --weighted: weights are not used, the GT set scores P = 1 and no warning",
         _distribution(_all(weight="0")), "ok", check=_check_weighted_precision(1.0)),
    Case("results/distrib-nan-weight", AREA, "a NaN weight is a row problem (it was already)",
         _distribution(_set(0, weight="nan"), "--weighted"), "error",
         pattern=r"x_lmo-test\.csv:2: weight is not finite: 'nan'$"),
    Case("results/distrib-negative-inst-id", AREA, "inst_id -1 (only counted as ignored before) is a row problem",
         _distribution(_set(0, inst_id="-1")), "error",
         pattern=r"x_lmo-test\.csv:2: inst_id must be >= 0, found '-1'$"),
    Case("results/distrib-unknown-inst-id", AREA,
         "inst_id 7 in an image with 3 GT instances: a warning naming the rows (they are ignored)",
         _distribution(lambda i, row: dict(row, inst_id="7") if i in (0, 1) else row), "warning",
         pattern=r"x_lmo-test\.csv:2,3: inst_id 7 is not a GT instance of scene 1 image 0 \(3 instances\) "
                 r"\(ignored\)$", check=_check_ignored(2)),
    Case("results/distrib-inst-id-of-another-object", AREA,
         "a row of object 1 tied to the GT instance of object 2: a warning naming the row",
         _distribution(_set(0, inst_id="2")), "warning",
         pattern=r"x_lmo-test\.csv:2: inst_id 2 of scene 1 image 0 is a GT of object 2, not of object 1"),
    # 3. nothing matches a target
    Case("results/no-match-0-based-scenes", AREA, "scene ids written 0-based: AR 0 without a word before",
         _bop19(lambda i, row: dict(row, scene_id="0")), "error",
         pattern=r"x_lmo-test\.csv: none of its 5 rows is for a target image of lmo/test "
                 r"\(rows are for scenes 0; targets are in scenes 1\)$"),
    Case("results/no-match-0-based-scenes-lenient", AREA, "--lenient: scored (AR 0), with the warning",
         _bop19(lambda i, row: dict(row, scene_id="0"), True, None, "score", False, "--lenient"), "warning",
         pattern=r"none of its 5 rows is for a target image of lmo/test", check=_check_zero_and_warned),
    Case("results/no-match-other-images", AREA, "rows for images 10 and 11 of the target scene (another dataset's)",
         _bop19(lambda i, row: dict(row, im_id=str(10 + int(row["im_id"])))), "error",
         pattern=r"none of its 5 rows is for a target image of lmo/test \(rows in scenes 1 are for images 10, 11; "
                 r"target images there are 0, 1\)$"),
    Case("results/no-match-header-only", AREA, "a header and no row", _bop19(text=HEADER), "error",
         pattern=r"x_lmo-test\.csv: the file holds no rows \(a header only\): nothing to score"),
    Case("results/no-match-header-only-lenient", AREA, "--lenient: AR 0 with the warning",
         _bop19(None, True, HEADER, "score", False, "--lenient"), "warning",
         pattern=r"the file holds no rows \(a header only\)", check=_check_zero_and_warned),
    Case("results/no-match-empty-file", AREA, "a file of 0 bytes", _bop19(text=""), "error",
         pattern=r"x_lmo-test\.csv: the file is empty \(0 bytes\): nothing to score"),
    Case("results/no-match-every-row-malformed-lenient", AREA,
         "--lenient and every row malformed (not a rotation): AR 0 with a warning for the file",
         _bop19(lambda i, row: dict(row, R=ROTATION_ERROR), True, None, "score", False, "--lenient"), "warning",
         pattern=r"x_lmo-test\.csv: none of its 5 rows could be read", check=_check_zero_and_warned),
    Case("results/no-match-distribution", AREA, "score-distrib, scene ids 0-based",
         _bop19(lambda i, row: dict(row, scene_id="0"), True, None, "score-distrib", True), "error",
         pattern=r"none of its 5 rows is for a target image of lmo/test"),
    Case("results/some-rows-for-non-targets", AREA,
         "rows for non-target images and a low-scored extra row beside the target rows are normal: AR 1, no warning",
         _with_non_target_rows, "ok", check=_check_perfect),
    # 4. ids beyond int64
    Case("results/scene-id-beyond-int64", TRACEBACKS, "scene_id 99999999999999999999 (OverflowError before)",
         _bop19(_set(2, scene_id="99999999999999999999")), "error",
         pattern=r"x_lmo-test\.csv:4: scene_id is out of range \(beyond 64 bits\): '99999999999999999999'$"),
    Case("results/obj-id-beyond-int64-lenient", TRACEBACKS, "--lenient: the row is skipped, with a warning",
         _bop19(_set(0, obj_id=str(2**64)), True, None, "score", False, "--lenient"), "warning",
         pattern=r"x_lmo-test\.csv:2: obj_id is out of range"),
    Case("results/inst-id-beyond-int64", TRACEBACKS, "inst_id beyond int64 in a distribution file",
         _distribution(_set(3, inst_id="-99999999999999999999")), "error",
         pattern=r"x_lmo-test\.csv:5: inst_id is out of range \(beyond 64 bits\)"),
]

