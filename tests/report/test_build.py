"""``bopdist tables`` end to end on ``bopdist eval`` run folders of the tiny dataset: the records the
harness writes, tables and figures read from them only, the CLI."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from bopdist_eval.data.instance_records import read_instance_records
from bopdist_eval.data.results import read_results
from bopdist_eval.evaluate.harness import EvalParams, run_evaluation
from bopdist_eval.io import DataFileError
from bopdist_eval.report.build import ReportParams, write_report
from bopdist_eval.report.runs import load_runs
from tests.report.helpers import FixedPoses, with_images as _with_images

@pytest.fixture
def run_folders(tiny_dataset, tmp_path):
    _with_images(tiny_dataset)
    summaries = [run_evaluation(FixedPoses(name), tiny_dataset, tmp_path / "runs" / folder, EvalParams(),
                                progress=False)
                 for folder, name in (("a", "distrib-method"), ("b", "single-method"))]
    return [s.out_dir for s in summaries], summaries


def test_eval_writes_the_records_once_and_they_read_back(run_folders, tiny_dataset):
    (a, _), (summary, _) = run_folders
    records = read_instance_records(a)
    table = records.table
    assert table[["scene_id", "im_id", "gt_id", "obj_id"]].values.tolist() == [[1, 0, 0, 1], [1, 0, 1, 1],
                                                                                [1, 0, 2, 2]]
    assert table["visib_fract"].tolist() == [0.9, 0.8, 1.0]
    assert table["predictions"].tolist() == [4, 1, 1] and table["gt_poses"].tolist() == [4, 4, 1]
    # Per threshold and their means: the terms of distrib.json's pooled numbers.
    for metric in ("mpd", "msd"):
        thresholds = summary.distrib[metric]["thresholds"]
        for kind, curve in (("P", "precision"), ("R", "recall")):
            columns = [f"{kind}_{metric.upper()}@{th:g}" for th in thresholds]
            assert table[columns].mean(axis=0).tolist() == pytest.approx(summary.distrib[metric][curve])
            assert table[columns].mean(axis=1).tolist() == pytest.approx(table[f"{kind}_{metric.upper()}"].tolist())
            assert table[f"{kind}_{metric.upper()}"].mean() == pytest.approx(summary.distrib[metric][kind])
    assert table.loc[0, ["P_MSD", "R_MSD"]].tolist() == [1.0, 1.0] and table.loc[1, "P_MSD"] == 0.0
    # Best pose: the annotated pose (errors 0) for gt 0 and gt 2; gt 1's pose is off (above 0, or inf:
    # not below the largest threshold).
    assert table.loc[0, "best_MSSD"] == 0.0 and table.loc[2, "best_MSPD"] == 0.0
    assert table.loc[1, "best_MSSD"] > 0.1 and table.loc[1, "best_MSPD"] > 5
    assert records.prediction_type == "distrib" and (records.dataset, records.split, records.gt) == ("tless", "test",
                                                                                                      "bop")
    # The rotations the SO(3) plots draw: the GT set (4-fold) and the hypotheses in file order.
    gt_R, R, scores = records.rotations(0)
    gt = tiny_dataset.scene_gt(1)[0][0]
    assert len(gt_R) == 4 and np.allclose(gt_R[0], gt.R)
    predictions = read_results(a / "predictions.csv")
    mine = predictions.inst_id == 0
    np.testing.assert_array_equal(R, predictions.R[mine])
    np.testing.assert_array_equal(scores, predictions.score[mine])
    assert read_instance_records(run_folders[0][1]).prediction_type == "single"


def test_a_resumed_run_writes_the_same_records(run_folders, tiny_dataset):
    (a, _), _ = run_folders
    before = {name: (a / name).read_bytes() for name in ("instances.csv", "instances.npz")}
    for name in before:
        (a / name).unlink()
    resumed = run_evaluation(FixedPoses("distrib-method"), tiny_dataset, a, EvalParams(), progress=False)
    assert resumed.images_cached == resumed.images
    assert {name: (a / name).read_bytes() for name in before} == before


def test_write_report_end_to_end(run_folders, tmp_path):
    paths, (a, b) = run_folders
    summary = write_report(load_runs(paths), tmp_path / "out", None,
                           ReportParams(bootstrap=200, seed=1, reported=True, so3_instances=2))
    tables = tmp_path / "out" / "tables"
    for name in ("distribution", "best_pose", "ablation", "per_object", "per_visibility"):
        for suffix in ("csv", "md", "tex"):
            assert (tables / f"{name}.{suffix}").stat().st_size > 0
    assert r"\input{per_visibility}" in (tables / "tables.tex").read_text()
    distribution = pd.read_csv(tables / "distribution.csv").set_index("method")
    assert distribution.loc["distrib-method", "P_MSD"] == pytest.approx(a.distrib["msd"]["P"])
    assert distribution.loc["single-method", "type"] == "single"
    assert distribution.loc["distrib-method", "type"] == "distrib"
    low, high = distribution.loc["distrib-method", ["P_MSD_ci_low", "P_MSD_ci_high"]]
    assert low <= a.distrib["msd"]["P"] <= high
    best = pd.read_csv(tables / "best_pose.csv")
    assert best[best["source"] == "measured"]["AVG"].tolist() == pytest.approx(
        [(s.single["mspd"]["AR"] + s.single["mssd"]["AR"]) / 2 for s in (a, b)])
    visibility = pd.read_csv(tables / "per_visibility.csv")
    assert visibility["visib_fract"].unique().tolist() == ["[0.7, 0.9)", "[0.9, 1]"]
    instances = pd.read_csv(tables / "instances" / "distrib-method.csv")
    assert list(instances.columns) == ["scene_id", "im_id", "gt_id", "obj_id", "predictions", "gt_poses", "P_MPD",
                                       "R_MPD", "P_MSD", "R_MSD", "visib_fract"]
    assert not (tables / "instances" / "cache").exists()
    figures = tmp_path / "out" / "figures"
    pngs = sorted(p.name for p in figures.glob("*.png"))
    # gt 0 (4 GT poses, obj 1) first, then gt 2 (obj 2, the other object) before gt 1.
    assert pngs == ["ablation.png", "pr_curves.png", "so3_000001_000000_0.png", "so3_000001_000000_2.png"]
    assert all((figures / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for name in pngs)
    assert not summary.notes


def test_the_report_reads_run_folders_only(run_folders, tiny_dataset, tmp_path):
    """Tables and figures are the same with the dataset and predictions.csv gone: never opened."""
    paths, _ = run_folders
    params = ReportParams(bootstrap=50, so3_instances=2)
    write_report(load_runs(paths), tmp_path / "first", None, params)
    shutil.rmtree(tiny_dataset.root)
    for path in paths:
        (path / "predictions.csv").unlink()
    write_report(load_runs(paths), tmp_path / "again", None, params)
    files = sorted(p.relative_to(tmp_path / "first") for p in (tmp_path / "first").rglob("*") if p.is_file())
    assert any(p.suffix == ".png" and p.name.startswith("so3_") for p in files)
    for relative in files:
        if relative.name != ".bopdist-outputs.json":
            assert (tmp_path / "again" / relative).read_bytes() == (tmp_path / "first" / relative).read_bytes()


def test_a_run_without_records_is_refused_in_one_line(run_folders):
    paths, _ = run_folders
    (paths[0] / "instances.csv").unlink()
    with pytest.raises(DataFileError) as caught:
        load_runs(paths)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{paths[0]}: ")
    assert "no instances.csv" in message and "rerun `bopdist eval`" in message and "same --method, --dataset and --out" in message


def test_damaged_records_are_refused_naming_the_file(run_folders, tmp_path):
    (a, b), _ = run_folders
    good = (a / "instances.csv").read_bytes()
    for damage, problem in ((good[: len(good) // 2].rsplit(b"\n", 1)[0], "cut short"),
                            (good.replace(b"P_MPD,", b"P_XYZ,", 1), "columns"),
                            (good.replace(b"\n1,0,1,1,", b"\none,0,1,1,", 1), "whole numbers"),
                            (b"", "unreadable")):
        (a / "instances.csv").write_bytes(damage)
        with pytest.raises(DataFileError, match=rf"^{a / 'instances.csv'}: .*{problem}"):
            read_instance_records(a)
    (a / "instances.csv").write_bytes(good)
    shutil.copy(b / "instances.npz", tmp_path / "b.npz")
    (a / "instances.npz").write_bytes(b"not a zip")
    with pytest.raises(DataFileError, match=rf"^{a / 'instances.npz'}: unreadable"):
        read_instance_records(a)
    (a / "instances.npz").unlink()
    with pytest.raises(DataFileError, match=rf"^{a / 'instances.npz'}: file not found.*same --out"):
        read_instance_records(a)


def test_cli_tables(run_folders, tmp_path, capsys):
    from bopdist_eval.cli import main

    paths, _ = run_folders
    assert main(["tables", *map(str, paths), "--out", str(tmp_path / "out"), "--bootstrap", "0",
                 "--so3-instances", "1", "--label", f"{paths[1]}=GT single", "--quiet"]) == 0
    board = pd.read_csv(tmp_path / "out" / "tables" / "distribution.csv")
    assert set(board["method"]) == {"GT single", "distrib-method"}
    assert "P_MPD_ci_low" not in board.columns
    assert "tables: 2 runs" in capsys.readouterr().out
    assert main(["tables", str(paths[0]), "--label", "nothing", "--out", str(tmp_path / "out")]) == 2
    capsys.readouterr()
    (paths[0] / "instances.csv").unlink()
    assert main(["tables", str(paths[0]), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and error.startswith(f"bopdist: error: {paths[0]}: ") and "bopdist eval" in error


def test_records_of_another_run_are_refused(run_folders, tmp_path):
    """A run folder whose instances files are not those of its distrib.json (files of two runs mixed,
    or a run stopped between them) is refused in one line, never tabled."""
    (a, b), _ = run_folders
    mixed = tmp_path / "mixed"
    shutil.copytree(a, mixed)
    for name in ("instances.csv", "instances.npz"):
        shutil.copy(b / name, mixed / name)
    with pytest.raises(DataFileError, match=rf"^{mixed}: instances.csv does not belong to distrib.json \(mean P_MPD"):
        load_runs([mixed])
    load_runs([a, b])  # each folder's own records are accepted


def test_eval_with_bop_distrib_gt_and_no_annotation_is_refused_before_predicting(tiny_dataset, tmp_path):
    _with_images(tiny_dataset)
    calls = []

    class Counting(FixedPoses):
        def predict(self, request):
            calls.append(request)
            return super().predict(request)

    with pytest.raises(DataFileError, match=r"no scene_gt_distrib.json for scene\(s\) 1 .*`bopdist annotate --dataset "
                                            r"tless --split test --bop-path "):
        run_evaluation(Counting("distrib-method"), tiny_dataset, tmp_path / "run", EvalParams(gt="bop-distrib"),
                       progress=False)
    assert calls == [] and not (tmp_path / "run" / "config.json").exists()
