import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from bopdist_eval.cli import main
from tests.conftest import SHARED_DATA, SLICE_REFERENCE, SLICE_RESULTS, require_shared


def bop(*args):
    return ["--bop-path", str(SHARED_DATA / "bop"), "--quiet", *args]


def test_score_one_file_writes_json_and_csv(tmp_path, capsys):
    require_shared()
    out = tmp_path / "gdrnpp.json"
    assert main(["score", str(SLICE_RESULTS / "gdrnpppbrrealrgbdmmodel_tless-test.csv"), *bop("--out", str(out))]) == 0
    printed = capsys.readouterr().out
    assert "recall_MSSD" in printed and "AR" in printed
    written = json.loads(out.read_text())
    reference = json.loads(SLICE_REFERENCE.read_text())["gdrnpppbrrealrgbdmmodel_tless-test"]
    for metric in ("mssd", "mspd"):
        assert written[metric]["recalls"] == pytest.approx(reference[metric]["recalls"], abs=1e-12)
        assert written[metric]["AR"] == pytest.approx(reference[metric]["AR"], abs=1e-12)
        assert written[metric]["targets_count"] == reference[metric]["targets_count"]
    assert written["skipped_rows"] == 0
    per_object = pd.read_csv(out.with_suffix(".csv"))
    assert set(per_object["metric"]) == {"MSSD", "MSPD"} and set(per_object["obj_id"]) == {2, 25, 29, 30}


def test_score_a_folder_prints_a_leaderboard(tmp_path, capsys):
    require_shared()
    out = tmp_path / "board"
    assert main(["score", str(SLICE_RESULTS), *bop("--lenient", "--out", str(out))]) == 0
    printed = capsys.readouterr().out
    # --quiet (in bop()): the leaderboard, without the 14 per-file tables.
    assert "leaderboard" in printed and "threshold_MSSD" not in printed
    board = pd.read_csv(out / "leaderboard.csv")
    assert len(board) == 14 and board.loc[0, "method"] == "groundtruth_tless-test" and board.loc[0, "rank"] == 1
    assert (out / "modalocclusionrgbd_tless-test.json").exists()
    assert json.loads((out / "modalocclusionrgbd_tless-test.json").read_text())["skipped_rows"] == 1


def test_strict_mode_fails_with_one_line_and_exit_code_2(capsys):
    require_shared()
    path = SLICE_RESULTS / "modalocclusionrgbd_tless-test.csv"
    assert main(["score", str(path), *bop()]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"bopdist: error: {path}:286: t has 1 value, expected 3"


def test_score_distrib(tmp_path, capsys):
    require_shared()
    out = tmp_path / "d.json"
    assert main(["score-distrib", str(SLICE_RESULTS / "groundtruth_tless-test.csv"), *bop("--out", str(out))]) == 0
    written = json.loads(out.read_text())
    assert written["instances"] == 197
    for metric in ("mpd", "msd"):
        assert written[metric]["P"] == 1.0 and written[metric]["R"] == 1.0


def test_missing_inputs_are_one_line_errors(tmp_path, capsys):
    assert main(["score", str(tmp_path / "nope.csv"), "--bop-path", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"bopdist: error: {tmp_path / 'nope.csv'}: results file not found"
    (tmp_path / "m_tless-test.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n")
    assert main(["score", str(tmp_path / "m_tless-test.csv"), "--bop-path", str(tmp_path / "x")]) == 2
    assert "BOP datasets root not found" in capsys.readouterr().err


def test_help_for_each_command():
    for command in ([], ["score"], ["score-distrib"]):
        done = subprocess.run([sys.executable, "-m", "bopdist_eval.cli", *command, "--help"],
                              capture_output=True, text=True)
        assert done.returncode == 0 and "usage: bopdist" in done.stdout


def test_synth_unknown_preset_is_one_clear_line(capsys, tmp_path):
    from bopdist_eval.cli import main

    assert main(["synth", "--preset", "huge", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["bopdist: error: --preset huge: unknown preset; choose from tiny, default, large"]


# -- outputs never replace inputs (issue: reliability, "data loss"; the cases are tests/robustness/cases_outputs.py)

def _kit_submission(tmp_path):
    from tests.robustness.kit import make_dataset, write_submission

    make_dataset(tmp_path / "bop")
    return write_submission(tmp_path / "subs" / "gt_lmo-test.csv")


def _kit_score(tmp_path, *args):
    return main(["score", *map(str, args), "--bop-path", str(tmp_path / "bop"), "--quiet"])


def test_help_says_what_is_never_overwritten(capsys):
    for command, promise in (("score", "Never written over"), ("score-distrib", "Never written over"),
                             ("eval", "is refused"), ("sweep", "is refused"), ("gt-info", "without --overwrite"),
                             ("annotate", "never writes over an input"), ("symmetries", "never a model"),
                             ("tables", "refuses an OUT")):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert promise in " ".join(capsys.readouterr().out.split()), command


#: Root writes into a folder chmod made read-only (CAP_DAC_OVERRIDE); without that capability it does not.
WITHOUT_DAC_OVERRIDE = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", "--inh-caps",
                        "-dac_override,-dac_read_search", "--"]


def _unprivileged_prefix() -> list[str]:
    """A command prefix under which chmod 0555 makes a folder read-only to this test: none for a user,
    root without CAP_DAC_OVERRIDE (setpriv); skips where neither is available."""
    if os.geteuid() != 0:
        return []
    import shutil

    if shutil.which("setpriv") is None:
        pytest.skip("root writes into a folder chmod made read-only, and setpriv is missing to drop that privilege")
    probe = subprocess.run([*WITHOUT_DAC_OVERRIDE, "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"root writes into a folder chmod made read-only, and setpriv cannot drop that privilege here: "
                    f"{probe.stderr.decode(errors='replace').strip()}")
    return WITHOUT_DAC_OVERRIDE


def test_out_into_read_only_folder_is_one_line(tmp_path):
    prefix = _unprivileged_prefix()
    submission = _kit_submission(tmp_path)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        done = subprocess.run([*prefix, sys.executable, "-m", "bopdist_eval.cli", "score", str(submission),
                               "--bop-path", str(tmp_path / "bop"), "--out", str(locked / "score.json"), "--quiet"],
                              capture_output=True, text=True)
    finally:
        locked.chmod(0o755)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == (f"bopdist: error: --out {locked / 'score.json'}: {locked} is read-only (cannot "
                                   "write into it)")
    assert not list(locked.iterdir())


def test_a_write_the_file_system_refuses_is_one_line(tmp_path, capsys, monkeypatch):
    """What root can test of a read-only output: the OS refusing a write mid-run is one line, exit 2."""
    import bopdist_eval.evaluate.runner as runner

    submission = _kit_submission(tmp_path)

    def refuse(path, content, indent=2):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(runner, "atomic_write_json", refuse)
    assert _kit_score(tmp_path, submission, "--out", tmp_path / "out" / "gt.json") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"bopdist: error: {tmp_path / 'out' / 'gt.json'}: Permission denied"]


def test_rerun_replaces_its_own_outputs_and_lists_them(tmp_path):
    submission = _kit_submission(tmp_path)
    out = tmp_path / "out" / "gt.json"
    assert _kit_score(tmp_path, submission, "--out", out) == 0
    first = out.read_text()
    assert _kit_score(tmp_path, submission, "--out", out) == 0  # its own outputs: replaced, not refused
    assert json.loads(out.read_text())["mssd"] == json.loads(first)["mssd"]
    manifest = json.loads((out.parent / ".bopdist-outputs.json").read_text())
    assert manifest == {"written_by": "bopdist score", "complete": True, "files": ["gt.csv", "gt.json"]}


def test_tables_refuses_an_out_whose_tables_folder_holds_a_run(tmp_path, capsys):
    submission = _kit_submission(tmp_path)
    score_json = tmp_path / "report" / "tables" / "gt_lmo-test.json"
    assert _kit_score(tmp_path, submission, "--out", score_json) == 0
    capsys.readouterr()
    assert main(["tables", str(score_json), "--out", str(tmp_path / "report"), "--bootstrap", "0", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"bopdist: error: --out {tmp_path / 'report'}: would write into {tmp_path / 'report' / 'tables'}, "
                   f"which holds {score_json} (an input of this command)")


def test_explicit_hidden_file_is_scored_and_notes_name_each_skipped_file(tmp_path):
    from bopdist_eval.evaluate.runner import scan_results_paths
    from tests.robustness.kit import write_submission

    hidden = write_submission(tmp_path / "subs" / ".draft_lmo-test.csv")
    write_submission(tmp_path / "subs" / "a_lmo-test.csv")
    (tmp_path / "subs" / "leaderboard.csv").write_text("rank,method,AR\n")
    paths, notes = scan_results_paths([tmp_path / "subs", hidden])
    # leaderboard.csv is not skipped by its name alone: no manifest lists it (a strict run then fails on its header)
    assert paths == [tmp_path / "subs" / "a_lmo-test.csv", tmp_path / "subs" / "leaderboard.csv", hidden]
    assert notes == [f"{tmp_path / 'subs'}: skipped .draft_lmo-test.csv: hidden files (e.g. temporary files left by "
                     "an interrupted run), not results files"]


def test_every_dataset_of_a_folder_is_opened_before_anything_is_scored(tmp_path, capsys, monkeypatch):
    """gt_lmo-test.csv and z_ycbv-test.csv (sorted after it) without a ycbv dataset: refused before lmo's
    file is scored."""
    import bopdist_eval.cli as cli
    from tests.robustness.kit import write_submission

    _kit_submission(tmp_path)
    write_submission(tmp_path / "subs" / "z_ycbv-test.csv")
    scored = []
    real = cli.compare_gt_sources
    monkeypatch.setattr(cli, "compare_gt_sources", lambda paths, *a, **k: scored.append(paths) or real(paths, *a, **k))
    assert _kit_score(tmp_path, tmp_path / "subs") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bopdist: error: ") and "ycbv" in err[0], err
    assert scored == []
    (tmp_path / "subs" / "z_ycbv-test.csv").unlink()
    assert _kit_score(tmp_path, tmp_path / "subs") == 0 and len(scored) == 1  # the spy does call through


def test_target_rows_are_checked_once_per_file_whatever_the_gt_sources(tmp_path, monkeypatch):
    """compare_gt_sources computes target_rows_problem once per file (not once more per GT source),
    and each score still records it."""
    import bopdist_eval.evaluate.targets as targets
    from bopdist_eval.data.datasets import BopDataset
    from bopdist_eval.evaluate.gt import GlobalSymmetryGT
    from bopdist_eval.evaluate.runner import compare_gt_sources
    from tests.robustness.kit import submission_rows, write_submission

    _kit_submission(tmp_path)
    far = write_submission(tmp_path / "subs" / "far_lmo-test.csv",
                           submission_rows(lambda index, row: {**row, "scene_id": "7"}))
    dataset = BopDataset(tmp_path / "bop", "lmo", "test")
    calls = []
    real = targets.target_rows_problem
    monkeypatch.setattr(targets, "target_rows_problem", lambda *a: calls.append(a) or real(*a))
    sources = {"a": GlobalSymmetryGT(dataset), "b": GlobalSymmetryGT(dataset)}
    for protocol in ("bop19", "distribution"):
        calls.clear()
        scores, _ = compare_gt_sources([tmp_path / "subs" / "gt_lmo-test.csv", far], dataset, sources, protocol,
                                       strict=False, progress=False)
        assert len(calls) == 2, protocol
        for label in sources:
            good, bad = scores[label]
            assert not any("target image" in issue for issue in good.issues)
            assert sum("none of its 5 rows is for a target image of lmo/test" in issue for issue in bad.issues) == 1


def test_a_leaderboard_is_recognised_by_the_columns_the_tool_writes(tmp_path):
    from bopdist_eval.evaluate.runner import is_leaderboard_header, replaceable_output

    assert is_leaderboard_header("rank,method,AR,AR_MSSD,AR_MSPD,skipped_rows".split(","))
    assert is_leaderboard_header("rank,dataset,method,P_MPD,R_MPD,P_MSD,R_MSD,rank_score,instances,skipped_rows"
                                 .split(","))
    assert is_leaderboard_header(["method", "rank [bop]", "AR [bop]", "rank [bop-distrib]", "AR [bop-distrib]",
                                  "rank change"])
    assert not is_leaderboard_header(["method", "rank_note"])
    assert not is_leaderboard_header(["rank", "method", "AR", "my notes"])
    board = tmp_path / "leaderboard.csv"
    board.write_text("method,rank_note\nmine,best\n")
    assert not replaceable_output(board)
    board.write_text("rank,method,AR,AR_MSSD,AR_MSPD,skipped_rows\n1,a,1.0,1.0,1.0,0\n")
    assert replaceable_output(board)


def test_version_and_a_light_package_top():
    import tomllib

    from bopdist_eval import __version__

    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert __version__ == pyproject["project"]["version"]
    shown = subprocess.run([sys.executable, "-m", "bopdist_eval.cli", "--version"], capture_output=True, text=True)
    assert shown.returncode == 0 and shown.stdout.strip() == f"bopdist {__version__}"
    # A low layer (or the package top) loads neither pandas nor the evaluation layer; the API still
    # resolves every name it lists.
    probe = ("import sys, bopdist_eval, bopdist_eval.geometry.rotations; "
             "print(sorted(m for m in ('pandas', 'bopdist_eval.evaluate', 'bopdist_eval.data') if m in sys.modules)); "
             "print(all(getattr(bopdist_eval, name) is not None for name in bopdist_eval.__all__)); "
             "print('pandas' in sys.modules)")
    lines = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split()
    assert lines == ["[]", "True", "True"]
