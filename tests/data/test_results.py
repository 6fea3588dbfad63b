"""Tests for bopdist_eval.data.results: BOP19 / distribution CSV reading and writing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bopdist_eval.data.results import (
    LoadIssue,
    PoseResults,
    ResultsFileError,
    read_results,
    write_results,
)

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
IDENTITY = "1 0 0 0 1 0 0 0 1"
# A rotation of 90 degrees about z, with non-trivial entries.
ROT_Z90 = "0 -1 0 1 0 0 0 0 1"
SHARED_TLESS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "results" / "tless"
MALFORMED_FILE = "modalocclusionrgbd_tless-test.csv"


def write_csv(tmp_path: Path, lines: list[str], name: str = "method_tless-test.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def row(scene=1, im=1, obj=2, score="0.5", R=IDENTITY, t="1 2 3", time="2.5", extra=()) -> str:
    return ",".join([str(scene), str(im), str(obj), str(score), R, t, str(time), *map(str, extra)])


def assert_same_rows(a: PoseResults, b: PoseResults) -> None:
    for column in ("scene_id", "im_id", "obj_id", "score", "R", "t", "time", "inst_id", "weight"):
        left, right = getattr(a, column), getattr(b, column)
        assert left.dtype == right.dtype, column
        assert np.array_equal(left, right), column


# ---------------------------------------------------------------------------------------------
# Well-formed files


def test_reads_header_file_with_exact_values(tmp_path):
    path = write_csv(tmp_path, [
        HEADER,
        row(scene=1, im=3, obj=2, score="0.9633965492248535", R=ROT_Z90,
            t="-49.78205778 86.39767747 737.73818516", time="6.87515"),
        row(scene=1, im=3, obj=25, score="0.1", time="6.87515"),
    ])
    results = read_results(path)

    assert len(results) == 2
    assert results.path == str(path)
    assert results.name == "method_tless-test"
    assert results.scene_id.tolist() == [1, 1]
    assert results.im_id.tolist() == [3, 3]
    assert results.obj_id.tolist() == [2, 25]
    assert results.scene_id.dtype == np.int64 and results.score.dtype == np.float64
    # Bit-exact: the same doubles as Python float() on the text.
    assert results.score[0] == float("0.9633965492248535")
    assert results.t[0].tolist() == [-49.78205778, 86.39767747, 737.73818516]
    assert results.R.shape == (2, 3, 3) and results.t.shape == (2, 3)
    np.testing.assert_array_equal(results.R[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])  # row-major
    assert results.time.tolist() == [6.87515, 6.87515]
    assert results.line.tolist() == [2, 3]
    assert results.inst_id.tolist() == [-1, -1] and results.weight.tolist() == [1.0, 1.0]
    assert not results.has_inst_id and not results.has_weight
    assert results.issues == [] and results.skipped_rows == 0


def test_headerless_file_reads_line_one_as_data(tmp_path):
    path = write_csv(tmp_path, [row(obj=7), row(obj=8)])
    results = read_results(path)
    assert results.obj_id.tolist() == [7, 8]
    assert results.line.tolist() == [1, 2]


def test_leading_spaces_negative_scores_and_blank_lines(tmp_path):
    path = write_csv(tmp_path, [
        HEADER,
        "1, 1, 2,-0.38537901639938354, 0 -1 0 1 0 0 0 0 1, -48.311424 86.220772 738.111877,2.16829",
        "",
        "   ",
        "1,1,7,-2,1 0 0 0 1 0 0 0 1 ,  215.9 85.1 632.5 , 2.16829 ",
    ])
    results = read_results(path)
    assert results.score.tolist() == [-0.38537901639938354, -2.0]
    assert results.t[0].tolist() == [-48.311424, 86.220772, 738.111877]
    assert results.obj_id.tolist() == [2, 7]
    assert results.line.tolist() == [2, 5]
    assert results.time.tolist() == [2.16829, 2.16829]


def test_several_rows_per_image_and_object_are_allowed(tmp_path):
    path = write_csv(tmp_path, [HEADER, row(score="0.9"), row(score="0.8"), row(score="0.7")])
    assert read_results(path).score.tolist() == [0.9, 0.8, 0.7]


def test_time_minus_one_means_unknown_and_is_kept(tmp_path):
    path = write_csv(tmp_path, [HEADER, row(time=-1), row(obj=3, time=-1)])
    assert read_results(path).time.tolist() == [-1.0, -1.0]


def test_distribution_columns_inst_id_and_weight(tmp_path):
    path = write_csv(tmp_path, [
        HEADER + ",inst_id,weight",
        row(extra=(0, "0.25")),
        row(extra=(3, " 0.75")),
    ])
    results = read_results(path)
    assert results.has_inst_id and results.has_weight
    assert results.inst_id.tolist() == [0, 3]
    assert results.inst_id.dtype == np.int64
    assert results.weight.tolist() == [0.25, 0.75]


def test_distribution_column_inst_id_only(tmp_path):
    path = write_csv(tmp_path, [HEADER + ",inst_id", row(extra=(4,)), row(extra=(5,))])
    results = read_results(path)
    assert results.has_inst_id and not results.has_weight
    assert results.inst_id.tolist() == [4, 5]
    assert results.weight.tolist() == [1.0, 1.0]


def test_distribution_column_weight_only(tmp_path):
    path = write_csv(tmp_path, [HEADER + ",weight", row(extra=("0.5",))])
    results = read_results(path)
    assert results.has_weight and not results.has_inst_id
    assert results.weight.tolist() == [0.5] and results.inst_id.tolist() == [-1]


def test_distribution_columns_in_any_order(tmp_path):
    path = write_csv(tmp_path, [HEADER + ",weight,inst_id", row(extra=("0.5", 9))])
    results = read_results(path)
    assert results.inst_id.tolist() == [9] and results.weight.tolist() == [0.5]


@pytest.mark.parametrize("lines", [[], [HEADER], [HEADER, "", "  "], [""]])
def test_empty_or_header_only_file_gives_zero_rows(tmp_path, lines):
    path = tmp_path / "empty.csv"
    path.write_text("\n".join(lines), encoding="utf-8")
    results = read_results(path)
    assert len(results) == 0
    assert results.R.shape == (0, 3, 3) and results.t.shape == (0, 3)
    assert results.scene_id.dtype == np.int64
    assert results.issues == [] and results.skipped_rows == 0


def test_header_with_byte_order_mark(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_text("\ufeff" + HEADER + "\n" + row() + "\n", encoding="utf-8")
    assert len(read_results(path)) == 1


def test_bytes_that_are_not_utf8(tmp_path):
    path = tmp_path / "junk.csv"
    path.write_bytes((HEADER + "\n" + row() + "\n").encode() + b"1,1,\xff2,0.5\n" + (row(obj=3) + "\n").encode())
    with pytest.raises(ResultsFileError, match=r"junk\.csv:3: not UTF-8 text$"):
        read_results(path)
    results = read_results(path, strict=False)  # a row problem: that row is skipped
    assert results.obj_id.tolist() == [2, 3] and [i.line for i in results.issues] == [3]
    # Line 1 not UTF-8: not a text file (a spreadsheet, gzip), an error in both modes.
    path.write_bytes(b"\x1f\x8b\x08\x00\xff" + (row() + "\n").encode())
    for strict in (True, False):
        with pytest.raises(ResultsFileError, match=r"junk\.csv:1: not UTF-8 text \(is it a CSV file\?\)$"):
            read_results(path, strict=strict)


def test_crlf_line_endings(tmp_path):
    path = tmp_path / "crlf.csv"
    path.write_bytes((HEADER + "\r\n" + row() + "\r\n").encode())
    assert read_results(path).time.tolist() == [2.5]


# ---------------------------------------------------------------------------------------------
# Bad rows: strict raises `file:line: problem`, lenient skips and records


BAD_ROWS = [
    pytest.param(row().rsplit(",", 1)[0], "expected 7 comma-separated fields, found 6",
                 id="too-few-fields"),
    pytest.param(row(extra=(1, 2)),
                 "expected 7 comma-separated fields, found 9 "
                 "(extra columns need a header naming them)", id="unnamed-extra-columns"),
    pytest.param(row(scene="1.5"), "scene_id is not an integer: '1.5'", id="scene-not-int"),
    pytest.param(row(im="x"), "im_id is not an integer: 'x'", id="im-not-int"),
    pytest.param(row(obj=""), "obj_id is not an integer: ''", id="obj-empty"),
    pytest.param(row(score="high"), "score is not a number: 'high'", id="score-not-number"),
    pytest.param(row(score="nan"), "score is not finite: 'nan'", id="score-nan"),
    pytest.param(row(time="inf"), "time is not finite: 'inf'", id="time-inf"),
    pytest.param(row(time="fast"), "time is not a number: 'fast'", id="time-not-number"),
    pytest.param(row(R="1 0 0 0 1 0 0 0"), "R has 8 values, expected 9", id="R-8-values"),
    pytest.param(row(R="1 0 0 0 1 0 0 0 one"), "R value 9 of 9 is not a number: 'one'",
                 id="R-not-number"),
    pytest.param(row(R="1 0 0 0 nan 0 0 0 1"), "R has a non-finite value: 'nan'", id="R-nan"),
    pytest.param(row(t="-344.7035747"), "t has 1 value, expected 3", id="t-1-value"),
    pytest.param(row(t=""), "t has 0 values, expected 3", id="t-empty"),
    pytest.param(row(t="1 2 -inf"), "t has a non-finite value: '-inf'", id="t-inf"),
    pytest.param(row(t="1 2;3"), "t has 2 values, expected 3", id="t-bad-separator"),
    pytest.param(row(R="1 0 0 0 1 0 0 0 1.031"),
                 "R is not a rotation (max |R R^T - I| = 0.063)", id="R-not-orthonormal"),
    pytest.param(row(R="1 0 0 0 1 0 0 0 -1"),
                 "R is not a rotation (det(R) = -1, a reflection)", id="R-reflection"),
    pytest.param(HEADER, "a header is only allowed on line 1", id="header-not-on-line-1"),
    pytest.param(row(scene="99999999999999999999"),
                 "scene_id is out of range (beyond 64 bits): '99999999999999999999'", id="scene-beyond-int64"),
    pytest.param(row(im="-9223372036854775809"),
                 "im_id is out of range (beyond 64 bits): '-9223372036854775809'", id="im-beyond-int64"),
    pytest.param(row(obj=str(2**63)), f"obj_id is out of range (beyond 64 bits): '{2**63}'", id="obj-2-63"),
    pytest.param(row(scene="-1"), "scene_id must be >= 0, found '-1'", id="scene-negative"),
    pytest.param(row(obj="-2"), "obj_id must be >= 0, found '-2'", id="obj-negative"),
]


@pytest.mark.parametrize("bad_row, problem", BAD_ROWS)
def test_bad_row_strict_raises_with_file_and_line(tmp_path, bad_row, problem):
    path = write_csv(tmp_path, [HEADER, row(), row(obj=3), bad_row, row(obj=4)])
    with pytest.raises(ResultsFileError) as raised:
        read_results(path)
    assert str(raised.value) == f"{path}:4: {problem}"
    assert raised.value.issue == LoadIssue(str(path), 4, problem)


@pytest.mark.parametrize("bad_row, problem", BAD_ROWS)
def test_bad_row_lenient_skips_and_records(tmp_path, bad_row, problem):
    path = write_csv(tmp_path, [HEADER, row(), row(obj=3), bad_row, row(obj=4)])
    results = read_results(path, strict=False)
    assert results.skipped_rows == 1
    assert results.issues == [LoadIssue(str(path), 4, problem)]
    assert str(results.issues[0]) == f"{path}:4: {problem}"
    assert results.obj_id.tolist() == [2, 3, 4]
    assert results.line.tolist() == [2, 3, 5]


def test_distribution_bad_inst_id_and_weight(tmp_path):
    path = write_csv(tmp_path, [
        HEADER + ",inst_id,weight",
        row(extra=(0, "0.5")),
        row(extra=("2.5", "0.5")),
        row(extra=(1, "nan")),
        row(extra=(1, "heavy")),
        row(extra=(1,)),
    ])
    with pytest.raises(ResultsFileError, match=r":3: inst_id is not an integer: '2\.5'$"):
        read_results(path)
    results = read_results(path, strict=False)
    assert [str(issue) for issue in results.issues] == [
        f"{path}:3: inst_id is not an integer: '2.5'",
        f"{path}:4: weight is not finite: 'nan'",
        f"{path}:5: weight is not a number: 'heavy'",
        f"{path}:6: expected 9 comma-separated fields, found 8",
    ]
    assert results.skipped_rows == 4 and len(results) == 1


def test_distribution_negative_inst_id_and_weight_are_row_problems(tmp_path):
    path = write_csv(tmp_path, [
        HEADER + ",inst_id,weight",
        row(extra=(0, "0.5")),
        row(extra=(-1, "0.5")),
        row(extra=(1, "-0.005")),
        row(extra=(99999999999999999999, "1")),
        row(extra=(1, "0")),
    ])
    with pytest.raises(ResultsFileError, match=r":3: inst_id must be >= 0, found '-1'$"):
        read_results(path)
    results = read_results(path, strict=False)
    assert [str(issue) for issue in results.issues] == [
        f"{path}:3: inst_id must be >= 0, found '-1'",
        f"{path}:4: weight must be >= 0, found '-0.005'",
        f"{path}:5: inst_id is out of range (beyond 64 bits): '99999999999999999999'",
    ]
    assert results.weight.tolist() == [0.5, 0.0] and results.skipped_rows == 3


def test_weights_all_zero_are_read_as_they_are(tmp_path):
    # Weights matter only to a weighted precision, which warns about instances whose weights are all 0
    # (tests/robustness: results/distrib-all-zero-weights); an unweighted score ignores them.
    path = write_csv(tmp_path, [HEADER + ",weight", row(extra=("0",)), row(obj=3, extra=("0.0",))])
    results = read_results(path)
    assert results.weight.tolist() == [0.0, 0.0] and results.issues == [] and results.has_weight


def test_unknown_obj_id(tmp_path):
    path = write_csv(tmp_path, [HEADER, row(obj=2), row(obj=31), row(obj=30)])
    known = range(1, 31)
    with pytest.raises(ResultsFileError) as raised:
        read_results(path, known_obj_ids=known)
    assert str(raised.value) == f"{path}:3: unknown obj_id 31"
    results = read_results(path, strict=False, known_obj_ids=known)
    assert results.obj_id.tolist() == [2, 30] and results.skipped_rows == 1
    assert results.issues[0].problem == "unknown obj_id 31"
    # Without known ids any obj_id is accepted.
    assert len(read_results(path)) == 3


def test_orthonormal_tolerance_is_configurable(tmp_path):
    # max |R R^T - I| = 2 * 1e-4 + 1e-8: fine at the default 1e-3, bad at 1e-4.
    path = write_csv(tmp_path, [HEADER, row(R="1 0 0 0 1 0 0 0 1.0001")])
    assert len(read_results(path)) == 1
    with pytest.raises(ResultsFileError, match=r":2: R is not a rotation \(max \|R R\^T - I\| = "
                                               r"0\.0002\)$"):
        read_results(path, orthonormal_tol=1e-4)


def test_strict_reports_the_first_problem_in_file_order(tmp_path):
    # The rotation check runs after parsing; the earlier line must still win.
    path = write_csv(tmp_path, [
        HEADER, row(), row(R="2 0 0 0 1 0 0 0 1"), row(t="1"), row(obj=5, time="9"),
    ])
    with pytest.raises(ResultsFileError, match=r":3: R is not a rotation"):
        read_results(path)
    results = read_results(path, strict=False)
    assert [issue.line for issue in results.issues] == [3, 4, 5]
    assert results.skipped_rows == 2  # the time mismatch on line 5 is only a warning


def test_several_bad_rows_lenient(tmp_path):
    path = write_csv(tmp_path, [HEADER, row(t="1"), row(), row(obj="a"), row(R="1 2")])
    results = read_results(path, strict=False)
    assert results.skipped_rows == 3 and len(results) == 1
    assert [issue.line for issue in results.issues] == [2, 4, 5]


# ---------------------------------------------------------------------------------------------
# Per-image time consistency


def test_inconsistent_time_strict_raises(tmp_path):
    path = write_csv(tmp_path, [
        HEADER,
        row(scene=1, im=464, obj=5, time="2.9"),
        row(scene=1, im=2, obj=5, time="7"),
        row(scene=1, im=464, obj=10, time="3.2"),
    ])
    with pytest.raises(ResultsFileError) as raised:
        read_results(path)
    assert str(raised.value) == f"{path}:4: scene 1, image 464: time 3.2 differs from 2.9 on line 2"


def test_inconsistent_time_lenient_warns_and_keeps_rows(tmp_path):
    path = write_csv(tmp_path, [
        HEADER,
        row(scene=1, im=464, obj=5, time="2.9"),
        row(scene=1, im=464, obj=10, time="3.2"),
        row(scene=2, im=464, obj=10, time="3.2"),  # another scene: its own time
        row(scene=1, im=464, obj=11, time="2.9"),
    ])
    results = read_results(path, strict=False)
    assert len(results) == 4 and results.skipped_rows == 0
    assert results.issues == [
        LoadIssue(str(path), 3, "scene 1, image 464: time 3.2 differs from 2.9 on line 2")
    ]
    assert results.time.tolist() == [2.9, 3.2, 3.2, 2.9]


def test_time_consistency_ignores_skipped_rows(tmp_path):
    # The first row of the image is malformed, so the image's time comes from the next one.
    path = write_csv(tmp_path, [HEADER, row(t="1", time="5"), row(time="2"), row(obj=3, time="2")])
    results = read_results(path, strict=False)
    assert results.skipped_rows == 1 and len(results.issues) == 1


# ---------------------------------------------------------------------------------------------
# File-level errors


def test_missing_file(tmp_path):
    path = tmp_path / "nope.csv"
    with pytest.raises(ResultsFileError) as raised:
        read_results(path, strict=False)
    assert str(raised.value) == f"{path}: file not found"


@pytest.mark.parametrize("header, problem", [
    (HEADER + ",inst_id,score2", "unknown column 'score2' in header"),
    (HEADER + ",weight,weight", "column 'weight' appears twice in header"),
    ("im_id," + HEADER, "header must start with"),
])
def test_bad_header_raises_in_both_modes(tmp_path, header, problem):
    path = write_csv(tmp_path, [header, row()])
    for strict in (True, False):
        with pytest.raises(ResultsFileError) as raised:
            read_results(path, strict=strict)
        assert str(raised.value).startswith(f"{path}:1: {problem}")


def test_rows_must_match_the_header_width(tmp_path):
    path = write_csv(tmp_path, [HEADER + ",inst_id", row()])
    with pytest.raises(ResultsFileError) as raised:
        read_results(path)
    assert str(raised.value) == f"{path}:2: expected 8 comma-separated fields, found 7"


# ---------------------------------------------------------------------------------------------
# PoseResults and writing


def random_results(n: int, seed: int = 0, **kwargs) -> PoseResults:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=1).reshape(n, 3, 3)
    im_id = np.arange(n) // 3
    return PoseResults.from_arrays(
        scene_id=np.full(n, 2), im_id=im_id, obj_id=rng.integers(1, 31, n),
        score=rng.normal(size=n), R=R, t=rng.normal(size=(n, 3)) * 300,
        time=rng.random(im_id.max() + 1)[im_id] if n else np.zeros(0), **kwargs,
    )


def test_round_trip_is_exact(tmp_path):
    original = random_results(50)
    written = write_results(tmp_path / "out" / "rt.csv", original)
    assert written == tmp_path / "out" / "rt.csv"
    assert written.read_text().splitlines()[0] == HEADER
    loaded = read_results(written)
    assert_same_rows(original, loaded)
    assert not loaded.has_inst_id and not loaded.has_weight
    assert loaded.line.tolist() == list(range(2, 52))
    assert loaded.name == "rt"


def test_round_trip_distribution_columns(tmp_path):
    rng = np.random.default_rng(1)
    original = random_results(30, inst_id=rng.integers(0, 4, 30), weight=rng.random(30))
    path = write_results(tmp_path / "dist.csv", original)
    assert path.read_text().splitlines()[0] == HEADER + ",inst_id,weight"
    loaded = read_results(path)
    assert loaded.has_inst_id and loaded.has_weight
    assert_same_rows(original, loaded)


def test_round_trip_inst_id_only_and_distribution_flag(tmp_path):
    original = random_results(6, inst_id=[0, 1, 2, 0, 1, 2])
    path = write_results(tmp_path / "inst.csv", original)
    assert path.read_text().splitlines()[0] == HEADER + ",inst_id"
    assert_same_rows(original, read_results(path))

    plain = read_results(write_results(tmp_path / "plain.csv", original, distribution=False))
    assert not plain.has_inst_id and plain.inst_id.tolist() == [-1] * 6
    both = read_results(write_results(tmp_path / "both.csv", original, distribution=True))
    assert both.has_inst_id and both.has_weight
    assert both.inst_id.tolist() == [0, 1, 2, 0, 1, 2] and both.weight.tolist() == [1.0] * 6
    # Results without inst_id (-1: absent) cannot be written with the column: -1 is no gt_id.
    with pytest.raises(ValueError, match="inst_id is negative on row 0"):
        write_results(tmp_path / "none.csv", random_results(6), distribution=True)
    assert not (tmp_path / "none.csv").exists()


def test_round_trip_of_a_read_file_reproduces_the_arrays(tmp_path):
    path = write_csv(tmp_path, [
        HEADER,
        "1, 1, 2,-0.38537901639938354, 0.1 0.2 0.3 0.4 0.5 0.6 0.7 0.8 0.9, -48.3 86.2 738.1,2.16",
    ])
    loaded = read_results(path, orthonormal_tol=10.0)
    again = read_results(write_results(tmp_path / "again.csv", loaded), orthonormal_tol=10.0)
    assert_same_rows(loaded, again)


def test_write_empty_results(tmp_path):
    path = write_results(tmp_path / "empty.csv", random_results(0))
    assert path.read_text() == HEADER + "\n"
    assert len(read_results(path)) == 0


def test_write_refuses_non_finite_values(tmp_path):
    results = random_results(3)
    results.t[1, 2] = np.nan
    with pytest.raises(ValueError, match="t is not finite"):
        write_results(tmp_path / "bad.csv", results)
    assert not (tmp_path / "bad.csv").exists()


def test_from_arrays_shapes_and_defaults():
    results = PoseResults.from_arrays(
        [1, 1], [5, 6], [2, 3], [0.5, 0.6], np.tile(np.eye(3).reshape(1, 9), (2, 1)),
        np.ones((2, 3, 1)), [1.0, 1.0], name="mem",
    )
    assert len(results) == 2
    assert results.path == "" and results.name == "mem"
    assert results.R.shape == (2, 3, 3) and results.t.shape == (2, 3)
    assert results.line.tolist() == [0, 0]
    assert results.inst_id.tolist() == [-1, -1] and results.weight.tolist() == [1.0, 1.0]
    assert results.scene_id.dtype == np.int64 and results.time.dtype == np.float64
    with pytest.raises(ValueError, match="R must have shape"):
        PoseResults.from_arrays([1], [1], [1], [1.0], np.eye(3), np.zeros((1, 3)), [1.0])
    with pytest.raises(ValueError, match="obj_id must hold integers"):
        PoseResults.from_arrays([1], [1], [1.5], [1.0], np.eye(3)[None], np.zeros((1, 3)), [1.0])


def test_select_keeps_metadata(tmp_path):
    path = write_csv(tmp_path, [HEADER + ",inst_id", row(extra=(0,)), row(t="1", extra=(1,)),
                                row(obj=3, extra=(2,)), row(obj=4, extra=(3,))])
    results = read_results(path, strict=False)
    subset = results.select(results.obj_id != 3)
    assert subset.obj_id.tolist() == [2, 4]
    assert subset.inst_id.tolist() == [0, 3]
    assert subset.line.tolist() == [2, 5]
    assert subset.R.shape == (2, 3, 3)
    assert subset.path == results.path and subset.name == results.name
    assert subset.issues == results.issues and subset.skipped_rows == 1
    assert subset.has_inst_id and not subset.has_weight
    with pytest.raises(ValueError, match="bool mask"):
        results.select(np.array([0, 1]))


def test_to_dataframe(tmp_path):
    results = random_results(4, weight=[0.1, 0.2, 0.3, 0.4])
    frame = results.to_dataframe()
    assert len(frame) == 4
    expected_r = [f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
    assert list(frame.columns) == (
        ["scene_id", "im_id", "obj_id", "score"] + expected_r
        + ["tx", "ty", "tz", "time", "inst_id", "weight", "line"]
    )
    assert frame["r23"].tolist() == results.R[:, 1, 2].tolist()
    assert frame["tz"].tolist() == results.t[:, 2].tolist()
    assert frame["weight"].tolist() == [0.1, 0.2, 0.3, 0.4]


# ---------------------------------------------------------------------------------------------
# Real submissions (T-LESS test, shared data)


def tless_files() -> list[Path]:
    if not SHARED_TLESS.is_dir():
        pytest.skip(f"../shared not present ({SHARED_TLESS} missing)")
    return sorted(SHARED_TLESS.glob("*.csv"))


def data_line_count(path: Path) -> int:
    """Non-header, non-blank lines: the rows a clean file must yield."""
    lines = path.read_text(encoding="utf-8").splitlines()
    if lines and "scene_id,im_id,obj_id,score,R,t,time" in lines[0]:
        lines = lines[1:]
    return sum(1 for line in lines if line.strip())


def test_real_tless_files_load_leniently():
    files = tless_files()
    assert len(files) == 14
    for path in files:
        results = read_results(path, strict=False)
        if path.name == MALFORMED_FILE:
            assert results.skipped_rows == 1
            assert len(results.issues) == 1
            issue = results.issues[0]
            assert issue.line == 286 and "t has 1 value" in issue.problem
            assert len(results) == data_line_count(path) - 1
            assert 286 not in results.line
        else:
            assert results.skipped_rows == 0, path.name
            assert results.issues == [], path.name
            assert len(results) == data_line_count(path), path.name


def test_real_tless_files_strict():
    for path in tless_files():
        if path.name == MALFORMED_FILE:
            with pytest.raises(ResultsFileError) as raised:
                read_results(path)
            assert str(raised.value).startswith(f"{path}:286:")
            assert "t has 1 value, expected 3" in str(raised.value)
        else:
            results = read_results(path)
            assert len(results) == data_line_count(path), path.name
            assert results.name == path.stem


def test_real_tless_file_round_trips(tmp_path):
    path = next(p for p in tless_files() if p.name.startswith("gpose2023rgb"))  # leading spaces
    loaded = read_results(path)
    assert_same_rows(loaded, read_results(write_results(tmp_path / path.name, loaded)))
