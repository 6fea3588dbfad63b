"""Data loss: no command writes over, or beside with the name of, a file it reads; folder runs skip
hidden files and the tool's own outputs; one dataset per results file; ``--out`` that cannot be
written is one line (issue: reliability)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from tests.robustness.kit import Case, make_dataset, submission_rows, write_submission

AREA = "data loss"
OUT_AREA = "tracebacks"   # "--out under a regular file, into a read-only folder, ..." is in that heading
MIXED_AREA = "silently wrong scores"
SUB = "subs/gt_lmo-test.csv"


def _dataset_and_submission(tmp: Path, name: str = SUB, **options) -> None:
    make_dataset(tmp / "bop")
    write_submission(tmp / name, **options)


def _score(*args: str) -> list[str]:
    return ["score", *args, "--bop-path", "bop", "--quiet"]


def _read(tmp: Path, name: str) -> dict:
    return json.loads((tmp / name).read_text())


def _shifted_rows(index: int, row: dict) -> dict:
    """Every second instance 30 mm off in x: a wrong pose under the tight thresholds only."""
    if index % 2:
        t = [float(v) for v in row["t"].split()]
        row = {**row, "t": " ".join(repr(v) for v in (t[0] + 30.0, t[1], t[2]))}
    return row


# -- valid runs: the numbers do not change ------------------------------------------------------

def _score_valid(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    return _score(SUB, "--out", "out/gt.json")


def _check_perfect(tmp: Path, outcome) -> None:
    score = _read(tmp, "out/gt.json")
    assert score["mssd"]["AR"] == 1.0 and score["mspd"]["AR"] == 1.0


def _score_folder_valid(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    write_submission(tmp / "subs" / "shifted_lmo-test.csv", submission_rows(_shifted_rows))
    return _score("subs", "--out", "out")


#: AR of the shifted submission (every second of the 5 instances 30 mm off in x), as the code before
#: the issue computed it (tests/robustness/outcomes.py --code /tmp/old): MSSD, MSPD.
SHIFTED_AR = {"mssd": 0.74, "mspd": 0.82}


def _check_folder_valid(tmp: Path, outcome) -> None:
    board = (tmp / "out" / "leaderboard.csv").read_text().splitlines()
    assert board[0].startswith("rank,method,AR,") and board[1].startswith("1,gt_lmo-test,1.0,")
    assert board[2].startswith("2,shifted_lmo-test,")
    shifted = _read(tmp, "out/shifted_lmo-test.json")
    for metric, expected in SHIFTED_AR.items():
        assert abs(shifted[metric]["AR"] - expected) < 1e-12, (metric, shifted[metric]["AR"])
    manifest = _read(tmp, "out/.bopdist-outputs.json")
    assert manifest["complete"] is True and "leaderboard.csv" in manifest["files"]


def _score_distrib_valid(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp, distribution=True)
    return ["score-distrib", SUB, "--bop-path", "bop", "--quiet", "--out", "out/gt.json"]


def _check_distrib_perfect(tmp: Path, outcome) -> None:
    """P = 1; R = 0.55 as before the issue: one hypothesis per instance covers one of object 1's four
    symmetric GT poses."""
    score = _read(tmp, "out/gt.json")
    assert all(score[m]["P"] == 1.0 and abs(score[m]["R"] - 0.55) < 1e-12 for m in ("mpd", "msd")), score


# -- writing over an input ----------------------------------------------------------------------

def _score_one_out_beside(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    return _score(SUB, "--out", "subs/gt_lmo-test.json")


def _score_distrib_out_beside(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp, distribution=True)
    return ["score-distrib", SUB, "--bop-path", "bop", "--quiet", "--out", "subs/gt_lmo-test.json"]


def _score_folder_into_itself(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    write_submission(tmp / "subs" / "shifted_lmo-test.csv", submission_rows(_shifted_rows))
    return _score("subs", "--lenient", "--out", "subs")


def _score_out_through_symlink(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    (tmp / "alias").symlink_to("subs", target_is_directory=True)
    return _score(SUB, "--out", "alias/gt_lmo-test.json")


def _score_out_beside_other_file(tmp: Path) -> list[str]:
    """OUT.csv would be another submission (not scored by this command, but not the tool's either)."""
    _dataset_and_submission(tmp)
    write_submission(tmp / "subs" / "other_lmo-test.csv", submission_rows(_shifted_rows))
    return _score(SUB, "--out", "subs/other_lmo-test.json")


def _score_out_over_dataset_file(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    return _score(SUB, "--out", "bop/lmo/models_eval/models_info.json")


def _score_two_files_same_name(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp, "a/gt_lmo-test.csv")
    write_submission(tmp / "b" / "gt_lmo-test.csv", submission_rows(_shifted_rows))
    return _score("a/gt_lmo-test.csv", "b/gt_lmo-test.csv", "--out", "out")


#: gt-single (the GT as one pose per target) on the kit's dataset: a cheap method to run eval with.
GT_SINGLE = ["--method", "gt-single", "--dataset", "lmo", "--bop-path", "bop"]
#: A sweep of the GT oracle over its one parameter (gt-single has none: it declares no grid).
GT_ORACLE_SWEEP = ["--method", "gt-oracle", "--dataset", "lmo", "--bop-path", "bop", "--grid", "gt=auto,bop"]


def _eval_out_over_config(tmp: Path) -> list[str]:
    from tests.robustness.cases_runs import make_runs_dataset

    make_runs_dataset(tmp / "bop")
    (tmp / "run").mkdir()
    (tmp / "run" / "config.json").write_text('{"bop_path": "bop", "dataset": "lmo"}\n')
    return ["eval", *GT_SINGLE, "--config", "run/config.json", "--out", "run", "--quiet"]


def _eval_out_over_method_input(tmp: Path) -> list[str]:
    """bop-csv reads the CSV its results= parameter names; eval --out would write predictions.csv over it."""
    from tests.robustness.cases_runs import make_runs_dataset

    make_runs_dataset(tmp / "bop")
    write_submission(tmp / "run" / "predictions.csv")
    return ["eval", "--method", "bop-csv", "--dataset", "lmo", "--bop-path", "bop", "--param",
            "results=run/predictions.csv", "--out", "run", "--quiet"]


def _sweep_out_over_config(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    (tmp / "sw").mkdir()
    (tmp / "sw" / "sweep.json").write_text('{}\n')
    return ["sweep", *GT_ORACLE_SWEEP, "--config", "sw/sweep.json", "--out", "sw", "--executor", "serial", "--quiet"]


# -- folder expansion ---------------------------------------------------------------------------

def _folder_with_temporary(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    (tmp / "subs" / ".gt_lmo-test.csv.k3j9x2.tmp.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,0,1,")
    return _score("subs", "--out", "out")


def _check_folder_one_method(tmp: Path, outcome) -> None:
    lines = (tmp / "out" / "leaderboard.csv").read_text().splitlines()
    assert len(lines) == 2 and lines[1].startswith("1,gt_lmo-test,1.0,"), lines


def _run_first(tmp: Path, argv: list[str]) -> None:
    """Run bopdist in ``tmp`` while building a case (its output is the case's input), silently."""
    import contextlib
    import io

    from bopdist_eval.cli import main

    previous = os.getcwd()
    os.chdir(tmp)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            main(argv)
    finally:
        os.chdir(previous)


def _folder_with_own_outputs(tmp: Path) -> list[str]:
    """A single-file score wrote subs/first.json + subs/first.csv beside the submission; the folder run
    must not read first.csv as a submission."""
    _dataset_and_submission(tmp)
    _run_first(tmp, _score(SUB, "--out", "subs/first.json"))
    return _score("subs", "--out", "out")


def _folder_of_own_outputs_only(tmp: Path) -> list[str]:
    """Scoring an output folder of an earlier folder run: nothing in it is a results file."""
    _dataset_and_submission(tmp)
    _run_first(tmp, _score("subs", "--out", "out"))
    return _score("out")


def _train_out_over_init(tmp: Path) -> list[str]:
    """bopdist train continuing from OUT/model.pt into OUT would replace its own starting checkpoint."""
    make_dataset(tmp / "bop")
    (tmp / "run").mkdir()
    (tmp / "run" / "model.pt").write_bytes(b"a checkpoint")
    return ["train", "--method", "corr2distrib", "--dataset", "lmo", "--bop-path", "bop", "--param",
            "init=run/model.pt", "--out", "run", "--quiet"]


def _train_install_over_init(tmp: Path) -> list[str]:
    argv = _train_out_over_init(tmp)
    return argv[:-3] + ["--out", "run2", "--install", "run/model.pt", "--quiet"]


# -- --out that cannot be written -----------------------------------------------------------------

def _score_out_under_file(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    (tmp / "afile").write_text("not a folder\n")
    return _score(SUB, "--out", "afile/score.json")


def _score_folder_out_under_file(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    write_submission(tmp / "subs" / "shifted_lmo-test.csv", submission_rows(_shifted_rows))
    (tmp / "afile").write_text("not a folder\n")
    return _score("subs", "--out", "afile/board")


def _score_out_existing_text_file(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    (tmp / "notes.txt").write_text("my notes\n")
    return _score(SUB, "--out", "notes.txt")


def _score_out_existing_other_json(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    (tmp / "settings.json").write_text('{"theme": "dark"}\n')
    return _score(SUB, "--out", "settings.json")


def _score_out_read_only(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    (tmp / "locked").mkdir()
    (tmp / "locked").chmod(0o555)
    return _score(SUB, "--out", "locked/score.json")


def _gt_info_out_under_file(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    (tmp / "afile").write_text("not a folder\n")
    return ["gt-info", "--dataset", "lmo", "--bop-path", "bop", "--out", "afile/gtinfo", "--quiet"]


def _annotate_out_under_file(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    (tmp / "afile").write_text("not a folder\n")
    return ["annotate", "--dataset", "lmo", "--bop-path", "bop", "--candidates", "models_info", "--out",
            "afile/distrib", "--quiet"]


def _symmetries_out_is_file(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    (tmp / "afile").write_text("not a folder\n")
    return ["symmetries", "--dataset", "lmo", "--bop-path", "bop", "--objects", "2", "--out", "afile", "--quiet"]


def _eval_out_under_file(tmp: Path) -> list[str]:
    from tests.robustness.cases_runs import eval_argv, make_runs_dataset

    make_runs_dataset(tmp / "bop")
    (tmp / "afile").write_text("not a folder\n")
    return eval_argv("afile/run")


def _tables_out_is_file(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    _run_first(tmp, _score(SUB, "--out", "scores/gt_lmo-test.json"))
    (tmp / "afile").write_text("not a folder\n")
    return ["tables", "scores/gt_lmo-test.json", "--out", "afile", "--bootstrap", "0", "--quiet"]


# -- a folder holding files of two datasets -------------------------------------------------------

def _make_ycbv(tmp: Path) -> list[dict]:
    """bop/ycbv: the kit's dataset with every GT 40 mm further in x; returns its GT as submission rows."""
    shutil.copytree(tmp / "bop" / "lmo", tmp / "bop" / "ycbv")
    path = tmp / "bop" / "ycbv" / "test" / "000001" / "scene_gt.json"
    gt = json.loads(path.read_text())
    for entries in gt.values():
        for entry in entries:
            entry["cam_t_m2c"][0] += 40.0
    path.write_text(json.dumps(gt))

    def moved(index: int, row: dict) -> dict:
        t = np.array(row["t"].split(), dtype=float) + [40.0, 0.0, 0.0]
        return {**row, "t": " ".join(repr(float(v)) for v in t)}
    return submission_rows(moved)


def _two_datasets(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    write_submission(tmp / "subs" / "a_lmo-test.csv")
    write_submission(tmp / "subs" / "b_ycbv-test.csv", _make_ycbv(tmp))
    return _score("subs", "--out", "out")


def _check_two_datasets(tmp: Path, outcome) -> None:
    for name in ("a_lmo-test", "b_ycbv-test"):
        score = _read(tmp, f"out/{name}.json")
        assert score["mssd"]["AR"] == 1.0 and score["mspd"]["AR"] == 1.0, (name, score["mssd"]["AR"])
    lines = (tmp / "out" / "leaderboard.csv").read_text().splitlines()
    assert lines[0].startswith("rank,dataset,method,") and lines[1].startswith("1,lmo/test,a_lmo-test,")
    assert lines[2].startswith("1,ycbv/test,b_ycbv-test,"), lines


def _two_datasets_one_distrib_root(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    write_submission(tmp / "subs" / "a_lmo-test.csv", distribution=True)
    write_submission(tmp / "subs" / "b_ycbv-test.csv", _make_ycbv(tmp), distribution=True)
    return ["score-distrib", "subs", "--bop-path", "bop", "--compare", "--distrib-root", "bop/lmo/test",
            "--quiet"]



# -- review findings: outputs that are not the command's own ----------------------------------------

def _synth_over_real_dataset(tmp: Path) -> list[str]:
    """synth --name lmo into the BOP root of a real dataset (no synth_dataset.json there)."""
    make_dataset(tmp / "bop")
    return ["synth", "--preset", "tiny", "--out", "bop", "--name", "lmo", "--splits", "test", "--workers", "1",
            "--quiet"]


def _eval_out_dot_with_user_temporary(tmp: Path) -> list[str]:
    """eval --out . where the user keeps a hidden .notes.old.tmp: only eval's own temporaries go."""
    from tests.robustness.cases_runs import eval_argv, make_runs_dataset

    make_runs_dataset(tmp / "bop")
    (tmp / ".notes.old.tmp").write_text("my notes\n")
    (tmp / ".other.csv.ab12cd34.tmp.csv").write_text("someone else's temporary\n")
    return eval_argv(".")


def _check_eval_dot(tmp: Path, outcome) -> None:
    single = _read(tmp, "single.json")
    assert single["mssd"]["AR"] == 1.0 and single["mspd"]["AR"] == 1.0, single
    assert (tmp / ".notes.old.tmp").exists() and (tmp / ".other.csv.ab12cd34.tmp.csv").exists()


def _eval_out_with_existing(name: str, content: str):
    def build(tmp: Path) -> list[str]:
        from tests.robustness.cases_runs import eval_argv, make_runs_dataset

        make_runs_dataset(tmp / "bop")
        (tmp / "run").mkdir()
        (tmp / "run" / name).write_text(content)
        return eval_argv("run")
    return build


def _sweep_out_with_users_csv(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    (tmp / "sw").mkdir()
    (tmp / "sw" / "sweep.csv").write_text("name,score\nmine,1\n")
    return ["sweep", *GT_ORACLE_SWEEP, "--out", "sw", "--executor", "serial", "--quiet"]


def _sweep_out_with_users_configuration_folder(tmp: Path) -> list[str]:
    """A folder named like a configuration of the grid, holding someone's predictions.csv."""
    from bopdist_eval.evaluate.sweep import parse_grid

    make_dataset(tmp / "bop")
    write_submission(tmp / "sw" / parse_grid("gt-oracle", [GT_ORACLE_SWEEP[-1]]).names()[0] / "predictions.csv")
    return ["sweep", *GT_ORACLE_SWEEP, "--out", "sw", "--executor", "serial", "--quiet"]


def _sweep_method_without_grid_parameters(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    return ["sweep", *GT_SINGLE, "--out", "sw", "--executor", "serial", "--quiet"]


def _mark_incomplete(manifest: Path) -> None:
    content = json.loads(manifest.read_text())
    content["complete"] = False
    manifest.write_text(json.dumps(content))


def _folder_with_killed_run(tmp: Path) -> list[str]:
    """A score --out subs/first.json killed mid-write: subs/ holds its manifest, "complete": false."""
    _dataset_and_submission(tmp)
    _run_first(tmp, _score(SUB, "--out", "subs/first.json"))
    _mark_incomplete(tmp / "subs" / ".bopdist-outputs.json")
    return _score("subs", "--out", "out")


#: The files a folder score run of the kit's submission writes into out/ (a rerun replaces them).
_OUT_FILES = ("out/gt_lmo-test.json", "out/gt_lmo-test.csv", "out/shifted_lmo-test.json", "out/shifted_lmo-test.csv",
              "out/leaderboard.csv", "out/report.html", "out/.bopdist-outputs.json")


def _out_of_killed_run(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    write_submission(tmp / "subs" / "shifted_lmo-test.csv", submission_rows(_shifted_rows))
    _run_first(tmp, _score("subs", "--out", "out"))
    _mark_incomplete(tmp / "out" / ".bopdist-outputs.json")
    (tmp / "out" / "leaderboard.csv").unlink()  # killed before the leaderboard was written
    return _score("subs", "--out", "out")


def _check_out_completed(tmp: Path, outcome) -> None:
    _check_folder_valid(tmp, outcome)


def _users_file_in_out(tmp: Path, name: str, text: str) -> list[str]:
    """Two submissions scored into an --out folder that already holds a user's file ``name``."""
    _dataset_and_submission(tmp)
    write_submission(tmp / "subs" / "shifted_lmo-test.csv", submission_rows(_shifted_rows))
    (tmp / "out").mkdir()
    (tmp / "out" / name).write_text(text)
    return _score("subs", "--out", "out")


def _users_leaderboard_in_out(tmp: Path) -> list[str]:
    return _users_file_in_out(tmp, "leaderboard.csv", "method,rank_note\nmine,best so far\n")


def _users_page_in_out(tmp: Path) -> list[str]:
    return _users_file_in_out(tmp, "report.html", "<p>my notes</p>\n")


def _score_out_upper_case_json(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    return _score(SUB, "--out", "sub/M.JSON")


def _check_upper_case_json(tmp: Path, outcome) -> None:
    assert (tmp / "sub" / "M.JSON").is_file(), sorted(p.name for p in (tmp / "sub").iterdir())
    assert _read(tmp, "sub/M.JSON")["mssd"]["AR"] == 1.0
    assert (tmp / "sub" / "M.csv").read_text().startswith("metric,")


def _score_out_csv_name(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    return _score(SUB, "--out", "res.csv")


# -- gt-info --out into a dataset's own folders (helper H) ----------------------------------------

def _gt_info_out_other_split(tmp: Path) -> list[str]:
    """A train split whose scene 000001 is a dataset scene (scene_gt.json, scene_gt_info.json):
    gt-info of the test split with --out that split folder replaced its files before."""
    dataset = make_dataset(tmp / "bop")
    shutil.copytree(dataset / "test" / "000001", dataset / "train" / "000001")
    return ["gt-info", "--dataset", "lmo", "--bop-path", "bop", "--split", "test", "--out", "bop/lmo/train",
            "--scenes", "1", "--images", "0", "--quiet"]


def _gt_info_out_inside_scene(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    return ["gt-info", "--dataset", "lmo", "--bop-path", "bop", "--split", "test", "--out", "bop/lmo/test/000001",
            "--scenes", "1", "--images", "0", "--quiet"]


CASES = [
    Case("score/valid-gt-submission", AREA, "the GT as a submission scores AR 1 (the kit's dataset is valid)",
         _score_valid, "ok", check=_check_perfect),
    Case("score/valid-folder", AREA, "a folder of two valid submissions: the same numbers and leaderboard as before",
         _score_folder_valid, "ok", check=_check_folder_valid),
    Case("score-distrib/valid-gt-submission", AREA, "the GT as a distribution submission: P 1, R 0.55 as before",
         _score_distrib_valid, "ok", check=_check_distrib_perfect),
    Case("score/out-json-beside-submission", AREA,
         "score X.csv --out X.json would write the per-object table over X.csv",
         _score_one_out_beside, "error", pattern=r"would write over subs/gt_lmo-test\.csv \(an input"),
    Case("score-distrib/out-json-beside-submission", AREA, "the same for score-distrib",
         _score_distrib_out_beside, "error", pattern=r"would write over subs/gt_lmo-test\.csv \(an input"),
    Case("score/folder-out-into-itself", AREA, "score DIR --lenient --out DIR would replace every submission in DIR",
         _score_folder_into_itself, "error", pattern=r"--out subs: would write over subs/\S+_lmo-test\.csv"),
    Case("score/out-through-symlink", AREA, "--out names the submission's folder through a symlink",
         _score_out_through_symlink, "error", pattern=r"would write over subs/gt_lmo-test\.csv"),
    Case("score/out-csv-beside-is-other-file", AREA,
         "--out other.json where other.csv is someone's submission (not scored now): not replaced",
         _score_out_beside_other_file, "error", pattern=r"would replace subs/other_lmo-test\.csv, an existing file"),
    Case("score/out-over-dataset-file", AREA, "--out names the dataset's models_info.json",
         _score_out_over_dataset_file, "error", pattern=r"models_info\.json: is an existing file that this command"),
    Case("score/two-files-one-output-name", AREA, "a/X.csv and b/X.csv would both write OUT/X.json",
         _score_two_files_same_name, "error", pattern=r"two outputs would go to out/gt_lmo-test\.json"),
    Case("eval/out-over-config", AREA, "eval --config RUN/config.json --out RUN would replace the --config file",
         _eval_out_over_config, "error", pattern=r"--out run: would write over run/config\.json \(an input"),
    Case("eval/out-over-method-input", AREA, "eval --method bop-csv --param results=RUN/predictions.csv --out RUN "
         "would replace the CSV the method reads", _eval_out_over_method_input, "error",
         pattern=r"--out run: would write over run/predictions\.csv \(an input"),
    Case("sweep/out-over-config", AREA, "sweep --config OUT/sweep.json --out OUT would replace the --config file",
         _sweep_out_over_config, "error", pattern=r"--out sw: would write over sw/sweep\.json \(an input"),
    Case("score/folder-skips-temporary", AREA, "a hidden .X.csv.<rand>.tmp.csv left by a kill is not a submission",
         _folder_with_temporary, "warning", pattern=r"skipped \.gt_lmo-test\.csv\.k3j9x2\.tmp\.csv: hidden",
         check=_check_folder_one_method),
    Case("score/folder-skips-own-outputs", AREA, "the per-object CSV an earlier score wrote into the folder is "
         "skipped (the folder's manifest lists it)", _folder_with_own_outputs, "warning",
         pattern=r"skipped first\.csv: outputs of bopdist score", check=_check_folder_one_method),
    Case("score/folder-of-own-outputs-only", AREA, "a folder that holds only an earlier run's outputs: the error "
         "says which files were skipped and why", _folder_of_own_outputs_only, "error",
         pattern=r"out: folder holds no \.csv results file \(skipped \S+\.csv, leaderboard\.csv: outputs of "
                 r"bopdist score"),
    Case("train/out-over-init-checkpoint", AREA, "train --param init=run/model.pt --out run",
         _train_out_over_init, "error", pattern=r"--out run: would write over run/model\.pt"),
    Case("train/install-over-init-checkpoint", AREA, "train --param init=run/model.pt --install run/model.pt",
         _train_install_over_init, "error", pattern=r"--install run/model\.pt: would write over run/model\.pt"),
    Case("score/out-under-regular-file", OUT_AREA, "--out afile/score.json where afile is a file",
         _score_out_under_file, "error", pattern=r"--out afile/score\.json: \S*afile is a file, not a folder"),
    Case("score/folder-out-under-regular-file", OUT_AREA, "a folder --out under a regular file",
         _score_folder_out_under_file, "error", pattern=r"--out afile/board: \S*afile is a file, not a folder"),
    Case("score/out-existing-non-json-file", OUT_AREA, "--out names an existing text file",
         _score_out_existing_text_file, "error", pattern=r"--out notes\.txt: an existing file, not a folder"),
    Case("score/out-existing-other-json", OUT_AREA, "--out names an existing JSON that is no score",
         _score_out_existing_other_json, "error", pattern=r"--out settings\.json: is an existing file that this"),
    Case("gt-info/out-under-regular-file", OUT_AREA, "gt-info --out under a regular file",
         _gt_info_out_under_file, "error", pattern=r"--out afile/gtinfo: \S*afile is a file, not a folder"),
    Case("annotate/out-under-regular-file", OUT_AREA, "annotate --out under a regular file",
         _annotate_out_under_file, "error", pattern=r"--out afile/distrib: \S*afile is a file, not a folder"),
    Case("symmetries/out-is-regular-file", OUT_AREA, "symmetries --out names a regular file",
         _symmetries_out_is_file, "error", pattern=r"--out afile: is a file, not a folder"),
    Case("eval/out-under-regular-file", OUT_AREA, "eval --out under a regular file",
         _eval_out_under_file, "error", pattern=r"--out afile/run: \S*afile is a file, not a folder"),
    Case("tables/out-is-regular-file", OUT_AREA, "tables --out names a regular file",
         _tables_out_is_file, "error", pattern=r"--out afile: is a file, not a folder"),
    Case("score/folder-two-datasets", MIXED_AREA, "a_lmo-test.csv and b_ycbv-test.csv: each against its own dataset "
         "(both are their dataset's GT: AR 1 each; ranked within each dataset)", _two_datasets, "ok",
         check=_check_two_datasets),
    Case("score-distrib/two-datasets-one-distrib-root", MIXED_AREA,
         "--distrib-root belongs to one dataset: two datasets in the folder are refused",
         _two_datasets_one_distrib_root, "error", pattern=r"results files of several datasets \(lmo/test, ycbv/test\)"),
    Case("synth/over-a-real-dataset", AREA, "synth --out bop --name lmo where bop/lmo is a real dataset (no "
         "synth_dataset.json): its models, GT, cameras and targets were rewritten", _synth_over_real_dataset,
         "error", pattern=r"bop/lmo: an existing folder that is not a synth dataset \(no synth_dataset\.json\)"),
    Case("eval/out-dot-keeps-users-temporaries", AREA, "eval --out . removed every hidden .X.Y.tmp file there (a "
         "user's .notes.old.tmp): only the temporaries of eval's own outputs go", _eval_out_dot_with_user_temporary,
         "ok", check=_check_eval_dot),
    Case("eval/out-with-users-predictions", AREA, "eval --out RUN where RUN/predictions.csv is someone's "
         "submission and RUN holds no eval run (no config.json): not replaced",
         _eval_out_with_existing("predictions.csv", "scene_id,im_id,obj_id,score,R,t,time\n"), "error",
         pattern=r"run/predictions\.csv: an existing file that bopdist eval did not write"),
    Case("eval/out-with-users-timing", AREA, "eval --out RUN where RUN/timing.json is someone's file",
         _eval_out_with_existing("timing.json", '{"mine": 1}\n'), "error",
         pattern=r"run/timing\.json: an existing file that bopdist eval did not write"),
    Case("eval/out-with-users-config", AREA, "eval --out RUN where RUN/config.json is someone's (not an eval "
         "run's) config", _eval_out_with_existing("config.json", '{"theme": "dark"}\n'), "error",
         pattern=r"run/config\.json: not the config\.json of a bopdist eval run"),
    Case("sweep/out-with-users-sweep-csv", AREA, "sweep --out SW where SW/sweep.csv is someone's table (no "
         "sweep.json)", _sweep_out_with_users_csv, "error",
         pattern=r"sw/sweep\.csv: an existing file that bopdist sweep did not write"),
    Case("sweep/out-with-users-configuration-folder", AREA, "sweep --out SW where a configuration's folder holds "
         "someone's predictions.csv", _sweep_out_with_users_configuration_folder, "error",
         pattern=r"predictions\.csv: an existing file that bopdist eval did not write"),
    Case("sweep/method-without-grid-parameters", OUT_AREA, "sweep of a method that takes no k, tau_corr, ... "
         "(gt-single, which declares no grid): a TypeError traceback before", _sweep_method_without_grid_parameters,
         "error", pattern=r"gt-single declares no sweep grid; give --grid KEY=V1,V2,\.\.\."),
    Case("score/folder-of-a-killed-run", AREA, "scoring a folder whose manifest says its run did not finish "
         "(\"complete\": false, written and never read before): a warning", _folder_with_killed_run, "warning",
         pattern=r"subs: the last bopdist score run writing here did not finish", check=_check_folder_one_method),
    Case("score/out-of-a-killed-run", AREA, "--out into the folder of a killed folder run: a warning, and the "
         "outputs are complete again", _out_of_killed_run, "warning",
         pattern=r"--out out: the last bopdist score run writing here did not finish .*; its files are replaced",
         check=_check_out_completed, rewrites=_OUT_FILES),
    Case("score/out-over-users-leaderboard", AREA, "--out DIR where DIR/leaderboard.csv is someone's table with "
         "columns method,rank_note (replaced before)", _users_leaderboard_in_out, "error",
         pattern=r"would replace out/leaderboard\.csv, an existing file that this command did not write"),
    Case("score/out-over-users-page", AREA, "--out DIR where DIR/report.html is someone's page (the leaderboard's "
         "page goes there)", _users_page_in_out, "error",
         pattern=r"would replace out/report\.html, an existing file that this command did not write"),
    Case("score/out-upper-case-json", AREA, "--out sub/M.JSON is one file (it became a folder before)",
         _score_out_upper_case_json, "ok", check=_check_upper_case_json),
    Case("score/out-csv-file-name", OUT_AREA, "--out res.csv (a file name) became a folder res.csv/",
         _score_out_csv_name, "error", pattern=r"--out res\.csv: .*give OUT\.json for one file, or a folder"),
    Case("gt-info/out-into-another-split", AREA, "gt-info --out another split's folder, whose scene 000001 "
         "holds scene_gt.json and scene_gt_info.json (replaced, masks added beside, exit 0 before)",
         _gt_info_out_other_split, "error",
         pattern=r"train/000001: a dataset's scene folder \(it holds scene_gt\.json\), not this split's; "
                 r"pass --overwrite"),
    Case("gt-info/out-inside-a-scene-folder", AREA, "gt-info --out test/000001 (a scene folder of the dataset "
         "read): a scene 000001 nested inside it before", _gt_info_out_inside_scene, "error",
         pattern=r"bop/lmo/test/000001: inside the dataset scene folder \S*test/000001 \(it holds "
                 r"scene_gt\.json\)"),
]

if os.geteuid() != 0:  # root writes into a folder that chmod made read-only: there it is tests/test_cli.py's skip
    CASES.append(Case("score/out-into-read-only-folder", OUT_AREA, "--out into a folder without write permission",
                      _score_out_read_only, "error", pattern=r"locked is read-only"))


# -- eval run folders, folder scans, the manifest's name (helper I) -----------------------------

#: What an eval run's config.json holds (harness.is_run_config: its keys), and its two score JSONs.
_EVAL_CONFIG = {"method": "gt-single", "method_config": {}, "dataset": "lmo", "split": "test", "bop_path": "bop",
                "model_type": "eval", "harness": {"box": "bbox_visib"}}
_EVAL_SINGLE = {"mspd": {"AR": 0.25}, "mssd": {"AR": 0.5}, "seconds": 1.0}
_EVAL_DISTRIB = {"mpd": {"P": 0.25, "R": 0.5}, "msd": {"P": 0.25, "R": 0.5}, "instances": 5, "seconds": 1.0}


def _eval_run_folder(tmp: Path, folder: str = "run") -> Path:
    run = tmp / folder
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(_EVAL_CONFIG))
    (run / "single.json").write_text(json.dumps(_EVAL_SINGLE))
    (run / "distrib.json").write_text(json.dumps(_EVAL_DISTRIB))
    write_submission(run / "predictions.csv", distribution=True)
    return run


def _score_out_over_eval_single(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp)
    _eval_run_folder(tmp)
    return _score(SUB, "--out", "run/single.json")


def _score_distrib_out_over_eval_distrib(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp, distribution=True)
    _eval_run_folder(tmp)
    return ["score-distrib", SUB, "--bop-path", "bop", "--quiet", "--out", "run/distrib.json"]


def _score_eval_run_folder(tmp: Path) -> list[str]:
    make_dataset(tmp / "bop")
    _eval_run_folder(tmp)
    return _score("run", "--dataset", "lmo", "--split", "test")


def _score_upper_case_csv_folder(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp, name="subs/gt_lmo-test.CSV")
    return _score("subs", "--out", "out")


def _check_upper_case_csv(tmp: Path, outcome) -> None:
    assert _read(tmp, "out/gt_lmo-test.json")["mssd"]["AR"] == 1.0


def _score_results_named_like_the_manifest(tmp: Path) -> list[str]:
    _dataset_and_submission(tmp, name="subs/.bopdist-outputs.csv")
    write_submission(tmp / "subs" / "other_lmo-test.csv")
    return _score("subs/.bopdist-outputs.csv", "subs/other_lmo-test.csv", "--dataset", "lmo", "--split", "test",
                  "--out", "out")


CASES += [
    Case("score/out-over-eval-single-json", AREA, "score --out RUN/single.json of an eval run folder (its "
         "{mspd, mssd} passed for a score JSON: replaced, tables read the wrong numbers, before)",
         _score_out_over_eval_single, "error",
         pattern=r"--out run/single\.json: would replace run/single\.json, an output of the bopdist eval run of "
                 r"run/config\.json"),
    Case("score-distrib/out-over-eval-distrib-json", AREA, "score-distrib --out RUN/distrib.json of an eval run "
         "folder (replaced before)", _score_distrib_out_over_eval_distrib, "error",
         pattern=r"--out run/distrib\.json: would replace run/distrib\.json, an output of the bopdist eval run"),
    Case("score/folder-of-an-eval-run", MIXED_AREA, "score RUN (an eval run folder): its predictions.csv was "
         "scored as a method \"predictions\" before", _score_eval_run_folder, "error",
         pattern=r"run: folder holds no \.csv results file \(skipped predictions\.csv: files of a bopdist eval run"),
    Case("score/folder-upper-case-csv", MIXED_AREA, "score DIR where DIR holds X.CSV (skipped without a note "
         "before: the glob was case-sensitive)", _score_upper_case_csv_folder, "ok", check=_check_upper_case_csv),
    Case("score/results-named-like-the-manifest", AREA, "a results file .bopdist-outputs.csv planned the output "
         ".bopdist-outputs.json, the manifest (written over by the run) before",
         _score_results_named_like_the_manifest, "error",
         pattern=r"subs/\.bopdist-outputs\.csv: its name gives the output out/\.bopdist-outputs\.json"),
]


def _tables_argv() -> list[str]:
    return ["tables", "scores/gt_lmo-test.json", "--out", "res", "--bootstrap", "0", "--quiet"]


def _tables_over_users_file(name: str, text: str) -> callable:
    def build(tmp: Path) -> list[str]:
        _dataset_and_submission(tmp)
        _run_first(tmp, _score(SUB, "--out", "scores/gt_lmo-test.json"))
        (tmp / "res" / name).parent.mkdir(parents=True)
        (tmp / "res" / name).write_text(text)
        return _tables_argv()
    return build


def _tables_rerun(drop_manifests: bool) -> callable:
    def build(tmp: Path) -> list[str]:
        _dataset_and_submission(tmp)
        _run_first(tmp, _score(SUB, "--out", "scores/gt_lmo-test.json"))
        _run_first(tmp, _tables_argv())
        if drop_manifests:  # a run from before the manifest
            for folder in ("tables", "figures"):
                (tmp / "res" / folder / ".bopdist-outputs.json").unlink()
        (tmp / "res" / "tables" / "notes.txt").write_text("mine\n")
        return _tables_argv()
    return build


_TABLES_OUT = tuple(f"res/tables/{name}.{suffix}" for name in ("distribution", "best_pose", "ablation", "per_object",
                                                                 "per_visibility") for suffix in ("csv", "md", "tex")) \
    + ("res/tables/tables.tex", "res/figures/pr_curves.png", "res/tables/.bopdist-outputs.json",
       "res/figures/.bopdist-outputs.json", "res/report.html", "res/.bopdist-outputs.json")


def _tables_beside_score_outputs(tmp: Path) -> list[str]:
    """tables --out scores, the folder of a score --out scores/x.json: the page joins the folder's manifest
    beside score's entry, and a rerun of that score still replaces its own files."""
    _dataset_and_submission(tmp)
    _run_first(tmp, _score(SUB, "--out", "scores/gt_lmo-test.json"))
    _run_first(tmp, ["tables", "scores/gt_lmo-test.json", "--out", "scores", "--bootstrap", "0", "--quiet"])
    return _score(SUB, "--out", "scores/gt_lmo-test.json")


def _check_tables_beside_score_outputs(tmp: Path, outcome) -> None:
    manifest = _read(tmp, "scores/.bopdist-outputs.json")
    assert manifest["written_by"] == "bopdist score" and manifest["files"] == ["gt_lmo-test.csv", "gt_lmo-test.json"]
    assert manifest["others"] == {"bopdist tables": {"complete": True, "files": ["report.html"]}}
    assert (tmp / "scores" / "report.html").read_text().startswith("<!DOCTYPE html>")


def _check_tables_rerun(tmp: Path, outcome) -> None:
    assert (tmp / "res" / "tables" / "notes.txt").read_text() == "mine\n"
    for folder, name in (("tables", "distribution.csv"), ("figures", "pr_curves.png")):
        manifest = _read(tmp, f"res/{folder}/.bopdist-outputs.json")
        assert manifest["written_by"] == "bopdist tables" and manifest["complete"] is True
        assert name in manifest["files"] and "notes.txt" not in manifest["files"]
    assert not list((tmp / "res").glob(".bopdist-tables-staging.*"))


CASES += [
    Case("tables/out-over-users-table", AREA, "tables --out res where res/tables/distribution.csv is someone's "
         "file (replaced before)", _tables_over_users_file("tables/distribution.csv", "my,notes\n1,2\n"), "error",
         pattern=r"res/tables/distribution\.csv: an existing file that bopdist tables did not write"),
    Case("tables/out-over-users-figure", AREA, "tables --out res where res/figures/pr_curves.png is someone's "
         "file, not a PNG (replaced before)", _tables_over_users_file("figures/pr_curves.png", "my sketch\n"),
         "error", pattern=r"res/figures/pr_curves\.png: an existing file that bopdist tables did not write"),
    Case("tables/out-over-users-page", AREA, "tables --out res where res/report.html is someone's page (the "
         "report's page goes there)", _tables_over_users_file("report.html", "<p>my notes</p>\n"), "error",
         pattern=r"res/report\.html: an existing file that bopdist tables did not write"),
    Case("tables/out-beside-score-outputs", AREA, "tables --out DIR where DIR holds score's outputs and manifest: "
         "the page is listed beside them, and score still replaces its own files (its manifest's owner was taken "
         "over otherwise)", _tables_beside_score_outputs, "ok", check=_check_tables_beside_score_outputs,
         rewrites=("scores/gt_lmo-test.json", "scores/gt_lmo-test.csv", "scores/.bopdist-outputs.json")),
    Case("tables/rerun-over-own-outputs", AREA, "tables into the folder of an earlier tables run (its manifests "
         "list the files): replaced, a user's file beside kept", _tables_rerun(False), "ok",
         check=_check_tables_rerun, rewrites=_TABLES_OUT),
    Case("tables/rerun-over-pre-manifest-outputs", AREA, "tables into the folder of a tables run from before the "
         "manifest: its files are recognised by name and content, and replaced", _tables_rerun(True), "ok",
         check=_check_tables_rerun, rewrites=_TABLES_OUT),
]
