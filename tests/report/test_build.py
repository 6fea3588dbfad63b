"""``bopdist tables`` end to end on run folders of the tiny dataset: re-scoring, tables, figures, CLI."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd
import pytest

from bopdist_eval.cli_tables import add_tables_parser, run_tables
from bopdist_eval.data.results import PoseResults, write_results
from bopdist_eval.evaluate.distribution import score_distribution
from bopdist_eval.evaluate.gt import GlobalSymmetryGT
from bopdist_eval.report.build import ReportParams, write_report
from bopdist_eval.report.runs import InstanceScorer, load_runs
from tests.conftest import rot_z


def _run_folder(path, dataset, method, poses):
    """A `bopdist eval`-like folder: predictions (scene 1, image 0) -> config, distrib.json, single.json."""
    rows = [(obj_id, inst_id, R, t, score) for obj_id, inst_id, R, t, score in poses]
    n = len(rows)
    results = PoseResults.from_arrays(
        np.ones(n, int), np.zeros(n, int), np.array([r[0] for r in rows]), np.array([r[4] for r in rows]),
        np.array([r[2] for r in rows]), np.array([r[3] for r in rows]), np.full(n, 0.1),
        inst_id=np.array([r[1] for r in rows]), weight=np.ones(n), name=method)
    path.mkdir(parents=True)
    write_results(path / "predictions.csv", results, distribution=True)
    score = score_distribution(results, dataset, GlobalSymmetryGT(dataset))
    (path / "distrib.json").write_text(json.dumps(score.to_dict()))
    single = {"mspd": {"AR": 0.5, "obj_recalls": {"1": 0.5}}, "mssd": {"AR": 0.7, "obj_recalls": {"1": 0.6}},
              "AR": 0.6, "gt": "bop"}
    (path / "single.json").write_text(json.dumps(single))
    (path / "config.json").write_text(json.dumps({
        "method": method, "method_config": {}, "dataset": dataset.name, "split": dataset.split,
        "bop_path": str(dataset.root), "model_type": dataset.model_type,
        "harness": {"box": "bbox_visib", "distrib_root": None, "distribution": {"visib_gt_min": -1.0}}}))
    return path, score


@pytest.fixture
def run_folders(tiny_dataset, tmp_path):
    gts = tiny_dataset.scene_gt(1)[0]
    quarter = [rot_z(k * np.pi / 2) for k in range(4)]
    # "distrib": the 4-fold set of gt 0, a wrong pose for gt 1, the GT pose of gt 2.
    distrib = [(1, 0, gts[0].R @ q, gts[0].t, 0.9 - 0.1 * k) for k, q in enumerate(quarter)]
    distrib += [(1, 1, rot_z(1.0) @ gts[1].R, gts[1].t + 50, 0.5), (2, 2, gts[2].R, gts[2].t, 1.0)]
    single = [(g.obj_id, g.gt_id, g.R, g.t, 1.0) for g in gts]
    a, score_a = _run_folder(tmp_path / "runs" / "a", tiny_dataset, "distrib-method", distrib)
    b, score_b = _run_folder(tmp_path / "runs" / "b", tiny_dataset, "single-method", single)
    return [a, b], [score_a, score_b]


def test_instance_table_matches_the_run_and_adds_visibility(run_folders, tmp_path):
    (a, _), (score_a, _) = run_folders
    run = load_runs([a])[0]
    scorer = InstanceScorer(tmp_path / "cache")
    table = scorer.instance_table(run)
    expected = score_a.per_instance()
    assert table["gt_id"].tolist() == [0, 1, 2]
    assert table["visib_fract"].tolist() == [0.9, 0.8, 1.0]
    for column in ("P_MPD", "R_MPD", "P_MSD", "R_MSD"):
        assert table[column].tolist() == pytest.approx(expected[column].tolist())
    assert table.loc[0, ["P_MSD", "R_MSD"]].tolist() == [1.0, 1.0] and table.loc[1, "P_MSD"] == 0.0
    assert table.loc[0, "predictions"] == 4 and table.loc[0, "gt_poses"] == 4
    assert scorer.prediction_type(run) == "distrib"
    cached = list((tmp_path / "cache").glob("instances_*.csv"))
    assert len(cached) == 1
    assert InstanceScorer(tmp_path / "cache").instance_table(run)["R_MPD"].tolist() == \
        pytest.approx(table["R_MPD"].tolist())


def test_write_report_end_to_end(run_folders, tmp_path):
    paths, (score_a, score_b) = run_folders
    summary = write_report(load_runs(paths), tmp_path / "out", None,
                           ReportParams(bootstrap=200, seed=1, reported=True, so3_instances=2))
    tables = tmp_path / "out" / "tables"
    for name in ("distribution", "best_pose", "ablation", "per_object", "per_visibility"):
        for suffix in ("csv", "md", "tex"):
            assert (tables / f"{name}.{suffix}").stat().st_size > 0
    assert r"\input{per_visibility}" in (tables / "tables.tex").read_text()
    distribution = pd.read_csv(tables / "distribution.csv").set_index("method")
    assert distribution.loc["distrib-method", "P_MSD"] == pytest.approx(score_a.P("msd"))
    assert distribution.loc["single-method", "type"] == "single"
    assert distribution.loc["distrib-method", "type"] == "distrib"
    low, high = distribution.loc["distrib-method", ["P_MSD_ci_low", "P_MSD_ci_high"]]
    assert low <= score_a.P("msd") <= high
    best = pd.read_csv(tables / "best_pose.csv")
    assert best[best["source"] == "measured"]["AVG"].tolist() == pytest.approx([0.6, 0.6])
    visibility = pd.read_csv(tables / "per_visibility.csv")
    assert visibility["visib_fract"].unique().tolist() == ["[0.7, 0.9)", "[0.9, 1]"]
    figures = tmp_path / "out" / "figures"
    pngs = sorted(p.name for p in figures.glob("*.png"))
    # gt 0 (4 GT poses, obj 1) first, then gt 2 (obj 2, the other object) before gt 1.
    assert pngs == ["ablation.png", "pr_curves.png", "so3_000001_000000_0.png", "so3_000001_000000_2.png"]
    assert all((figures / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for name in pngs)
    assert not summary.notes


def test_cli_tables(run_folders, tmp_path, capsys):
    paths, _ = run_folders
    parser = argparse.ArgumentParser(prog="bopdist")
    add_tables_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["tables", *map(str, paths), "--out", str(tmp_path / "out"), "--bootstrap", "0",
                              "--so3-instances", "1", "--label", f"{paths[1]}=GT single", "--quiet"])
    assert run_tables(args) == 0
    board = pd.read_csv(tmp_path / "out" / "tables" / "distribution.csv")
    assert set(board["method"]) == {"GT single", "distrib-method"}
    assert "P_MPD_ci_low" not in board.columns
    assert "tables: 2 runs" in capsys.readouterr().out
    bad = parser.parse_args(["tables", str(paths[0]), "--label", "nothing"])
    assert run_tables(bad) == 2


def test_an_unusable_instance_table_cache_is_scored_again_with_a_warning(run_folders, tmp_path):
    from bopdist_eval.io import DataFileWarning

    (a, _), _ = run_folders
    run = load_runs([a])[0]
    table = InstanceScorer(tmp_path / "cache").instance_table(run)
    cached, = (tmp_path / "cache").glob("instances_*.csv")
    good = cached.read_bytes()
    for damage in (good[: len(good) // 3], b"", b"\xff\xfe\x00", good.replace(b"R_MPD", b"R_XYZ", 1),
                   good.replace(b"\n1,0,0,", b"\none,0,0,", 1)):
        cached.write_bytes(damage)
        with pytest.warns(DataFileWarning, match=r"instances_.*\.csv: unusable cache entry.*scored again"):
            again = InstanceScorer(tmp_path / "cache").instance_table(run)
        assert again["R_MPD"].tolist() == pytest.approx(table["R_MPD"].tolist()) and cached.read_bytes() == good
