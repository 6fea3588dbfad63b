import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    import bopdist_eval.cli.score as cli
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
    from bopdist_eval.gt import GlobalSymmetryGT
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


# -- one package, one spelling of each option (issue 14) ---------------------------------------------

SUBCOMMANDS = ("score", "score-distrib", "eval", "sweep", "methods", "train", "tables", "synth", "gt-info",
               "symmetries", "annotate", "symmetry-figures", "sensitivity")


def _subparsers():
    import argparse

    from bopdist_eval.cli import build_parser

    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_every_subcommand_dispatches_its_help_and_its_run(capsys):
    parsers = _subparsers()
    assert set(parsers) == set(SUBCOMMANDS)
    for command in SUBCOMMANDS:
        with pytest.raises(SystemExit) as done:
            main([command, "--help"])
        assert done.value.code == 0, command
        assert capsys.readouterr().out.startswith(f"usage: bopdist {command} "), command
        run = parsers[command].get_default("run")
        assert callable(run) and run.__module__.startswith("bopdist_eval.cli."), command
    assert parsers["score"].get_default("run") is parsers["score-distrib"].get_default("run")


def test_every_help_string_shows_its_default():
    """Each option with a value says its default in its help (the value itself when it has one)."""
    import argparse

    for command, parser in _subparsers().items():
        formatter = parser._get_formatter()
        for action in parser._actions:
            if action.help in (None, argparse.SUPPRESS) or isinstance(action, argparse._HelpAction) \
                    or not action.option_strings or action.required or action.nargs == 0:
                continue
            text = " ".join(formatter._expand_help(action).split())
            assert "default" in text, (command, action.dest, text)
            default = action.default
            if default in (None, []):
                continue
            shown = " ".join(map(str, default)) if isinstance(default, list) else str(default)
            assert shown in text or (isinstance(default, float) and f"{default:g}" in text), \
                (command, action.dest, text)


def test_gt_is_one_option_with_one_default_for_score_score_distrib_eval_and_sweep():
    from bopdist_eval.gt import GT_CHOICES

    parsers = _subparsers()
    minimal = {"score": ["x.csv"], "score-distrib": ["x.csv"], "eval": ["--method", "gt-oracle"],
               "sweep": ["--method", "gt-oracle"]}
    helps = set()
    for command, rest in minimal.items():
        parser = parsers[command]
        assert parser.parse_args(rest).gt == "auto"
        for gt in GT_CHOICES:
            assert parser.parse_args([*rest, "--gt", gt]).gt == gt
        with pytest.raises(SystemExit):
            parser.parse_args([*rest, "--gt", "bop19"])
        helps.add(next(a.help for a in parser._actions if a.dest == "gt"))
    assert len(helps) == 1 and "auto" in next(iter(helps))


def test_eval_help_lists_the_registered_methods(capsys):
    from bopdist_eval import api

    for command in ("eval", "sweep"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        shown = " ".join(capsys.readouterr().out.split()).replace("- ", "-")
        assert api.method_names() and all(name in shown for name in api.method_names()), command


def test_eval_with_an_unknown_method_is_one_line_listing_them(tmp_path, capsys):
    from bopdist_eval import api
    from tests.robustness.kit import make_dataset

    make_dataset(tmp_path / "bop")
    assert main(["eval", "--method", "no-such", "--dataset", "lmo", "--bop-path", str(tmp_path / "bop"),
                 "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bopdist: error: unknown method 'no-such' (available: ")
    assert all(name in err[0] for name in api.method_names())


class _NeedsOne:
    """A test method with one required parameter.

    Not shown: only the first line describes it."""

    name = "test-needs-one"
    sweep_grid = {"b": [1, 2]}

    def __init__(self, a, b=1, label="x", path=None):
        pass


def test_methods_lists_each_method_with_its_parameters_grid_and_training(capsys):
    from bopdist_eval import api

    api.register(_NeedsOne.name, _NeedsOne)
    try:
        assert main(["methods"]) == 0
        out = capsys.readouterr().out
        for name in api.method_names():
            assert f"\n{name}: " in f"\n{out}", name
        assert all(len(line) <= 100 for line in out.splitlines())
        assert main(["methods", _NeedsOne.name]) == 0
        assert capsys.readouterr().out.splitlines() == [
            "test-needs-one: A test method with one required parameter.",
            "  parameters: a=required, b=1, label=x, path=null", "  sweep grid: b=1,2", "  training: none"]
    finally:
        api.unregister(_NeedsOne.name)
    assert main(["methods", "bop-csv", "corr2distrib"]) == 0
    out = capsys.readouterr().out
    assert "  sweep grid: top=1,5,10,all" in out and "  training: presets cpu, cpu-v1, paper" in out
    assert "\ncorr2distrib: " in out and "tau_corr=0.65" in out
    assert main(["methods", "no-such"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bopdist: error: unknown method 'no-such'")


class _Trains:
    """A test method that trains."""

    name = "test-trains"
    train_presets = ("small", "big")
    requests: list = []

    @classmethod
    def train(cls, request):
        cls.requests.append(request)
        print(f"trained {request.preset}")


def test_train_takes_the_method_by_option_and_hands_it_a_request(tmp_path, capsys):
    from bopdist_eval import api
    from tests.robustness.kit import make_dataset

    make_dataset(tmp_path / "bop")
    common = ["--dataset", "lmo", "--split", "test", "--bop-path", str(tmp_path / "bop")]
    api.register(_Trains.name, _Trains)
    try:
        assert main(["train", "--method", _Trains.name, *common, "--param", "steps=3", "--out", str(tmp_path / "r"),
                     "--quiet"]) == 0
        assert capsys.readouterr().out == "trained small\n"
        request, = _Trains.requests
        assert (request.preset, request.params, request.out, request.crops, request.install, request.progress) == \
            ("small", {"steps": 3}, tmp_path / "r", None, None, False)
        assert (request.dataset.name, request.dataset.split) == ("lmo", "test")
        assert main(["train", "--method", _Trains.name, *common, "--preset", "huge"]) == 2
        assert capsys.readouterr().err.strip() == ("bopdist: error: --preset huge: not a preset of test-trains (its "
                                                   "presets: small, big)")
    finally:
        api.unregister(_Trains.name)
    assert main(["train", "--method", "no-such", *common]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bopdist: error: unknown method 'no-such' (available: ")
    assert main(["train", "--method", "gt-oracle", *common]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no training (methods that train: corr2distrib)" in err[0]
    with pytest.raises(SystemExit) as done:  # the old positional form: --method is required
        main(["train", "corr2distrib", *common])
    assert done.value.code == 2


def test_quiet_folder_run_prints_the_leaderboard_only(tmp_path, capsys):
    from tests.robustness.kit import write_submission

    _kit_submission(tmp_path)
    write_submission(tmp_path / "subs" / "b_lmo-test.csv")
    assert main(["score", str(tmp_path / "subs"), "--bop-path", str(tmp_path / "bop")]) == 0
    loud = capsys.readouterr()
    assert "leaderboard:" in loud.out and loud.out.count("recall_MSSD") == 2 and "scoring" in loud.err
    assert _kit_score(tmp_path, tmp_path / "subs") == 0
    quiet = capsys.readouterr()
    assert "leaderboard:" in quiet.out and "recall_MSSD" not in quiet.out and quiet.err == ""


def test_old_spellings_still_work_with_a_warning(tmp_path, capsys):
    submission = _kit_submission(tmp_path)
    # --protocol bop19 is a protocol now; given explicitly it still means the bop GT, without a warning.
    assert _kit_score(tmp_path, submission, "--protocol", "bop19", "--out", tmp_path / "old.json") == 0
    assert capsys.readouterr().err.strip() == ""
    assert _kit_score(tmp_path, submission, "--gt", "bop", "--out", tmp_path / "new.json") == 0
    old, new = (json.loads((tmp_path / name).read_text()) for name in ("old.json", "new.json"))
    assert old["gt"] == new["gt"] == "bop" and old["mssd"] == new["mssd"]
    assert _kit_score(tmp_path, submission, "--compare", "--gt", "bop") == 2
    assert "--compare reports bop and bop-distrib side by side" in capsys.readouterr().err


def test_the_split_folder_helpers_fit_tables_into_100_columns():
    from bopdist_eval.cli.common import markdown_lines, rows_table_lines, table_lines, text_table_lines

    frame = pd.DataFrame({"method": ["a" * 70, "b"], **{f"column_{i}": [0.5, 1.0] for i in range(12)}})
    lines = table_lines(frame, float_format=lambda v: f"{v:.4f}")
    assert max(map(len, lines)) <= 100 and sum("column_" in line for line in lines) > 1
    assert all(f"column_{i}" in "\n".join(lines) for i in range(12))  # every column kept
    assert table_lines(frame.iloc[:, :3]) == frame.iloc[:, :3].to_string(index=False).splitlines()  # fits as it is
    rows = [["key", *(f"header {i}" for i in range(15))], ["k1", *(str(i) for i in range(15))]]
    wrapped = rows_table_lines(rows)
    assert max(map(len, wrapped)) <= 100 and [line.split()[0] for line in wrapped if line] == ["key", "k1"] * 2
    text = "\n".join("  ".join(cell.ljust(9) for cell in row).rstrip() for row in rows)
    assert text_table_lines(text) == wrapped
    markdown = "# title\n\n| " + " | ".join(rows[0]) + " |\n|" + "---|" * 16 + "\n| " + " | ".join(rows[1]) + " |\n"
    assert markdown_lines(markdown) == ["# title", "", *wrapped]


# -- every printing command on the tiny synthetic split fits 100 columns ------------------------------

@pytest.fixture(scope="module")
def annotated_tiny(tmp_path_factory, tiny_synth_root):
    """The tiny synthetic test split annotated in its own folder (so --gt auto is bop-distrib), the
    GT written as results files, and the output of that annotate run."""
    import contextlib
    import io

    import shutil

    from bopdist_eval.data.datasets import BopDataset
    from tests.conftest import write_gt_results

    root = tmp_path_factory.mktemp("tiny")  # the session's tiny split, copied: this test annotates it
    shutil.copytree(tiny_synth_root / "synth", root / "bop" / "synth", ignore=shutil.ignore_patterns("train_pbr"))
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["annotate", "--dataset", "synth", "--bop-path", str(root / "bop"), "--candidates",
                     "models_info"]) == 0  # its statistics table is printed
    dataset = BopDataset(root / "bop", "synth", "test")
    for name in ("gt", "a_method_with_a_name_long_enough_to_need_shortening_in_a_table_of_scores"):
        write_gt_results(dataset, root / "subs" / f"{name}_synth-test.csv")
    return root, printed.getvalue()


@pytest.mark.slow  # about 1 min: every command end to end (test_score_and_eval_take_the_same_gt_default runs three)
def test_every_printing_command_fits_100_columns(annotated_tiny, capsys):
    root, annotate_output = annotated_tiny
    bop = ["--bop-path", str(root / "bop")]
    submission = str(root / "subs" / "gt_synth-test.csv")
    commands = [
        ["score", submission, *bop, "--per-object", "--compare"],
        ["score", str(root / "subs"), *bop, "--per-object"],
        ["score-distrib", submission, *bop, "--per-object", "--compare"],
        ["score-distrib", str(root / "subs"), *bop, "--per-object"],
        ["eval", "--method", "gt-oracle", "--dataset", "synth", *bop, "--out", str(root / "run"), "--quiet"],
        ["sweep", "--method", "bop-csv", "--dataset", "synth", *bop, "--grid", "top=1,all", "--param",
         f"results={submission}", "--executor", "serial", "--out", str(root / "sweep"), "--quiet"],
        ["symmetries", "--dataset", "synth", *bop, "--objects", "2", "--sample-points", "2000", "--out",
         str(root / "candidates")],
        ["methods"],
    ]
    outputs = {"annotate": annotate_output}
    for argv in commands:
        code = main(argv)
        captured = capsys.readouterr()
        assert code == 0, (argv, captured.err)
        outputs[" ".join(argv[:2])] = captured.out
    assert "BOP GT (global symmetries) vs BOP-Distrib GT" in outputs[f"score {submission}"]
    assert "most common |S_k|" in annotate_output and "leaderboard" in outputs[f"score {root / 'subs'}"]
    for command, out in outputs.items():
        wide = [line for line in out.replace(str(root), "TMP").splitlines() if len(line) > 100]
        assert not wide, (command, wide)


def test_score_and_eval_take_the_same_gt_default(annotated_tiny, tmp_path, capsys):
    """--gt auto: bop-distrib on the annotated split, for score, score-distrib and eval alike."""
    root, _ = annotated_tiny
    bop = ["--bop-path", str(root / "bop"), "--quiet"]
    submission = str(root / "subs" / "gt_synth-test.csv")
    for gt, expected in (([], "bop-distrib"), (["--gt", "bop"], "bop"), (["--gt", "bop-distrib"], "bop-distrib")):
        for command in ("score", "score-distrib"):
            out = tmp_path / f"{command}{len(gt)}{expected}.json"
            assert main([command, submission, *bop, *gt, "--out", str(out)]) == 0
            assert json.loads(out.read_text())["gt"] == expected, (command, gt)
        run = tmp_path / f"run{len(gt)}{expected}"
        assert main(["eval", "--method", "gt-single", "--dataset", "synth", *bop, *gt, "--out", str(run)]) == 0
        assert f"GT: {expected}\n" in capsys.readouterr().out
        assert json.loads((run / "distrib.json").read_text())["gt"] == expected
    # --found-symmetries changes the bop GT: refused where the run scores bop-distrib only
    assert main(["score", submission, *bop, "--found-symmetries", str(tmp_path)]) == 2
    assert "add --gt bop or --compare" in capsys.readouterr().err
    # the old --gt bopdistrib is --compare, with a warning
    assert main(["score-distrib", submission, *bop, "--gt", "bopdistrib", "--out", str(tmp_path / "old.json")]) == 0
    assert "--gt bopdistrib is deprecated: use --compare" in capsys.readouterr().err
    old = json.loads((tmp_path / "old.json").read_text())
    assert old["gt"] == "bop-distrib" and old["bop_gt"]["gt"] == "bop"


def test_annotate_without_candidates_names_the_command_that_writes_them(tmp_path, capsys):
    from tests.robustness.kit import make_dataset

    make_dataset(tmp_path / "bop")
    assert main(["annotate", "--dataset", "lmo", "--bop-path", str(tmp_path / "bop"), "--out", str(tmp_path / "d"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"`bopdist symmetries --dataset lmo --bop-path {tmp_path / 'bop'}`" in err[0]
    assert "bopdist_eval." not in err[0]


# -- BOP'24 6D detection (--protocol bop24) -----------------------------------------------------------

def test_score_bop24_writes_the_reference_keys_the_leaderboard_and_the_figures(tmp_path, capsys):
    require_shared()
    reference = json.loads((SHARED_DATA / "reference" / "bop24_mssd_mspd_nosym_cad.json").read_text())
    names = ["zteppf_tless-test", "gdrnpppbrrealrgbdmmodel_tless-test"]
    out = tmp_path / "board"
    assert main(["score", *(str(SLICE_RESULTS / f"{name}.csv") for name in names), *bop("--protocol", "bop24"),
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "leaderboard:" in printed
    assert max(len(line) for line in printed.splitlines() if not line.startswith("wrote ")) <= 100
    board = pd.read_csv(out / "leaderboard.csv")
    assert list(board["method"]) == ["gdrnpppbrrealrgbdmmodel_tless-test", "zteppf_tless-test"]  # by bop24_mAP
    keys = ["bop24_mAP", "bop24_mAP_mssd", "bop24_mAP_mspd", "bop24_mAP_mssd_mm", "bop24_average_time_per_image",
            "bop25_mAP", "bop25_mAP_mm"]
    for row in board.itertuples():
        written = json.loads((out / f"{row.method}.json").read_text())
        for key in keys:
            assert abs(getattr(row, key) - reference[row.method][key]) <= 1e-9, (row.method, key)
            assert written[key] == getattr(row, key)
        assert set(written["mssd"]["obj_APs"]) == {"2", "25", "29", "30"}
        assert (out / f"{row.method}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        table = pd.read_csv(out / f"{row.method}.csv")
        assert set(table["metric"]) == {"MSSD", "MSSD_mm", "MSPD"} and len(table) == 3 * 4 * 10
    manifest = json.loads((out / ".bopdist-outputs.json").read_text())
    assert manifest["complete"] and f"{names[0]}.png" in manifest["files"]


def test_score_bop24_one_file_and_its_refusals(tmp_path, capsys):
    submission = _kit_submission(tmp_path)
    # The kit's dataset has BOP'19 targets only: name them (their images are the BOP'24 targets).
    args = ["--protocol", "bop24", "--targets", "test_targets_bop19.json"]
    assert _kit_score(tmp_path, submission, *args, "--per-object", "--out", tmp_path / "one.json") == 0
    printed = capsys.readouterr().out
    assert "bop24_mAP 1.0000" in printed and "AP_MSSD" in printed
    assert max(len(line) for line in printed.splitlines() if not line.startswith("wrote ")) <= 100
    assert json.loads((tmp_path / "one.json").read_text())["bop24_mAP"] == 1.0  # the GT as a submission
    assert (tmp_path / "one.csv").exists() and (tmp_path / "one.png").exists()
    assert _kit_score(tmp_path, submission, *args, "--out", tmp_path / "one.json") == 0  # its own outputs: replaced
    capsys.readouterr()
    for extra, message in ((["--gt", "bop-distrib"], "--protocol bop24 scores under the bop GT (global symmetries) "
                                                     "only, not --gt bop-distrib"),
                           (["--compare"], "--protocol bop24 scores under the bop GT only")):
        assert _kit_score(tmp_path, submission, *args, *extra) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("bopdist: error: ") and message in err[0]
    # Without --targets the protocol reads test_targets_bop24.json, absent here: one line, exit 2.
    assert _kit_score(tmp_path, submission, "--protocol", "bop24") == 2
    assert capsys.readouterr().err.strip().endswith("test_targets_bop24.json: file not found")


def test_score_vsd_off_leaves_vsd_out(annotated_tiny, capsys):
    """On a split with depth `bopdist score` adds VSD (auto); --vsd off scores MSSD and MSPD only."""
    root, _ = annotated_tiny
    submission = str(root / "subs" / "gt_synth-test.csv")
    bop = ["--bop-path", str(root / "bop"), "--gt", "bop", "--quiet"]
    assert main(["score", submission, *bop, "--vsd", "off", "--out", str(root / "novsd.json")]) == 0
    assert "VSD" not in capsys.readouterr().out
    written = json.loads((root / "novsd.json").read_text())
    assert "vsd" not in written and written["AR"] == pytest.approx(1.0)


def test_a_closed_pipe_ends_quietly():
    # `bopdist methods | head -1` with more output than the pipe holds: exit 141 without a message.
    script = ("import sys; from bopdist_eval import cli\n"
              "cli.run = lambda argv: [print('x' * 1000) for _ in range(10000)]\n"
              "sys.exit(cli.main([]))")
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.read(10)
    process.stdout.close()
    assert process.wait(timeout=60) == 141
    assert process.stderr.read() == b""
