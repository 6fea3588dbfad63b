"""Parameter sweeps: grids from the method, one run per configuration, the stage-1 cache reused, executors agree."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.evaluate.sweep import (configuration_name, grid_configurations, named_grid, parse_grid,
                                        parse_value, run_sweep)
from bopdist_eval.io import DataFileError, read_json

#: InferenceParams' defaults of the four swept symbols (the method's; sweep.py repeats none of them).
DEFAULTS = {"k": 2, "tau_corr": 0.65, "tau_dens": 10, "tau_score": 0.9}


def test_paper_grid_is_one_parameter_at_a_time_around_the_methods_defaults():
    from dataclasses import fields

    from methods.corr2distrib.inference import InferenceParams

    assert {f.name: f.default for f in fields(InferenceParams) if f.name in DEFAULTS} == DEFAULTS
    grid = parse_grid("corr2distrib")  # the default: paper
    assert grid.spec == "paper" and grid.defaults == DEFAULTS and grid.parameters == list(DEFAULTS)
    configs = list(grid.configurations)
    assert len(configs) == 15 and configs[0] == DEFAULTS
    for config in configs[1:]:
        assert sum(config[key] != DEFAULTS[key] for key in DEFAULTS) == 1
    assert {c["k"] for c in configs} == {2, 3, 4, 5, 6}
    assert sorted({c["tau_corr"] for c in configs}) == [0.60, 0.65, 0.70, 0.75, 0.80]
    full = parse_grid("corr2distrib", ["full"]).configurations
    assert len(full) == 5 * 5 * 4 * 4 and full[0] == DEFAULTS
    assert len({configuration_name(c) for c in full}) == len(full)
    # The folder names of the sweeps run before the grids moved to the method: they resume.
    assert grid.names()[0] == "k=2_tau_corr=0.65_tau_dens=10_tau_score=0.9"
    assert grid.names()[1:3] == ["k=3_tau_corr=0.65_tau_dens=10_tau_score=0.9",
                                 "k=4_tau_corr=0.65_tau_dens=10_tau_score=0.9"]
    with pytest.raises(ValueError, match="unknown grid"):
        grid_configurations("tiny", {}, {})


def test_explicit_grids_are_parsed_as_json_and_checked_against_the_methods_parameters():
    assert [parse_value(text) for text in ("1", "0.65", "all", "true", "null")] == [1, 0.65, "all", True, None]
    grid = parse_grid("bop-csv", ["top=1,5,10,all"])
    assert grid.values == {"top": [1, 5, 10, "all"]} and grid.defaults == {"top": 1}
    assert grid.names() == ["top=1", "top=5", "top=10", "top=all"] and grid.label == "top=1,5,10,all"
    assert parse_grid("bop-csv").names() == grid.names()  # bop-csv's declared grid, around top=1
    two = parse_grid("corr2distrib", ["k=3,4", "tau_corr=0.7,0.8"])
    assert two.names() == ["k=3_tau_corr=0.7", "k=3_tau_corr=0.8", "k=4_tau_corr=0.7", "k=4_tau_corr=0.8"]
    with pytest.raises(DataFileError, match=r"^--grid tops=1,2: bop-csv has no parameter tops \(its parameters: "
                                            r"results, top, strict\)$"):
        parse_grid("bop-csv", ["tops=1,2"])
    with pytest.raises(DataFileError, match=r"^gt-single declares no sweep grid; give --grid KEY=V1,V2,\.\.\.$"):
        parse_grid("gt-single", ["paper"])
    for bad, problem in ((["top="], "expected paper or full or KEY=V1,V2"), (["paper", "top=1"], "not both"),
                         (["top=1", "top=5"], "top is given twice"), (["top=1,1"], "appears more than once"),
                         (["top=a/b"], "cannot be a folder name")):
        with pytest.raises(DataFileError, match=problem):
            parse_grid("bop-csv", bad)
    with pytest.raises(DataFileError, match="unknown method 'nope'"):
        parse_grid("nope")


SMALL = {"k": [2, 3], "tau_corr": [0.65, 0.8], "tau_dens": [10], "tau_score": [0.9]}


@pytest.fixture(scope="module")
def test_split(tiny_synth_root):
    return BopDataset(tiny_synth_root, "synth", "test")


def _params(trained, cache):
    _, model = trained
    return {"weights": str(model), "cache_dir": str(cache), "max_groups": 8}


@pytest.mark.slow  # 18 s: a process pool of spawned workers (make test-slow); cache reuse per stage is
# also tested in tests/methods/test_corr2distrib_method.py
def test_sweep_reuses_stage1_and_executors_agree(trained, test_split, tmp_path):
    serial = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "serial",
                       named_grid("corr2distrib", "paper", SMALL), executor="serial", progress=False)
    assert [r["name"] for r in serial] == ["k=2_tau_corr=0.65_tau_dens=10_tau_score=0.9",
                                           "k=3_tau_corr=0.65_tau_dens=10_tau_score=0.9",
                                           "k=2_tau_corr=0.8_tau_dens=10_tau_score=0.9"]
    assert "network" in serial[0]["stages_per_crop"]
    for row in serial[1:]:  # the network ran once per crop, for the first configuration
        assert "stage1_cached" in row["stages_per_crop"] and "network" not in row["stages_per_crop"]
    # Stage 2 is reused where only k changed, and recomputed for the other τ_corr.
    assert "correspondences_cached" in serial[1]["stages_per_crop"]
    assert "correspondences" not in serial[1]["stages_per_crop"]
    assert "correspondences" in serial[2]["stages_per_crop"]
    for row in serial:
        assert (tmp_path / "serial" / row["name"] / "predictions.csv").exists()
    pooled = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "pool",
                       named_grid("corr2distrib", "paper", SMALL), executor="process", workers=2, progress=False)
    for a, b in zip(serial, pooled):
        assert a["name"] == b["name"]
        np.testing.assert_allclose([a[k] for k in ("P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSSD")],
                                   [b[k] for k in ("P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSSD")])
    summary = read_json(tmp_path / "serial" / "sweep.json")
    assert len(summary["configurations"]) == 3
    assert summary["grid"] == "paper" and summary["values"] == SMALL and summary["defaults"] == DEFAULTS
    assert summary["parameters"] == list(DEFAULTS) and summary["method"] == "corr2distrib"
    assert (tmp_path / "serial" / "sweep.csv").read_text().splitlines()[0].startswith("name,k,tau_corr")
    with pytest.raises(DataFileError, match="another sweep"):
        run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "serial",
                  named_grid("corr2distrib", "full", SMALL), executor="serial", progress=False)
    with pytest.raises(DataFileError, match="swept by the grid"):
        run_sweep("corr2distrib", {**_params(trained, tmp_path / "cache"), "k": 3}, test_split, tmp_path / "x",
                  named_grid("corr2distrib", "paper", SMALL), progress=False)


# Ray's start-up alone is ~20 s: the optional cluster executor runs with the slow checks (`make test-slow`);
# the process and serial executors are compared in `make test` (test_sweep_reuses_stage1_and_executors_agree).
@pytest.mark.slow
def test_ray_executor_in_local_mode(trained, test_split, tmp_path):
    pytest.importorskip("ray")
    serial = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "serial",
                       named_grid("corr2distrib", "paper", SMALL), executor="serial", progress=False)
    distributed = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "ray",
                            named_grid("corr2distrib", "paper", SMALL), executor="ray", workers=2,
                            progress=False)
    assert [r["name"] for r in distributed] == [r["name"] for r in serial]
    for a, b in zip(serial, distributed):
        assert a["R_MSD"] == pytest.approx(b["R_MSD"]) and a["P_MPD"] == pytest.approx(b["P_MPD"])


def test_an_unreadable_sweep_json_is_rewritten_with_a_warning_another_sweep_refused(tmp_path):
    from bopdist_eval.evaluate.sweep import check_sweep_folder
    from bopdist_eval.io import DataFileError, DataFileWarning

    path = tmp_path / "sweep.json"
    header = {"method": "m", "grid": "paper"}
    check_sweep_folder(path, header)  # none yet
    for content in ('{"method": "m", "gr', "[1, 2]", "\xff"):
        path.write_bytes(content.encode("latin-1"))
        with pytest.warns(DataFileWarning, match=r"sweep\.json.*unusable, rewritten"):
            check_sweep_folder(path, header)  # AttributeError for the list, before
    path.write_text(json.dumps({**header, "configurations": []}))
    check_sweep_folder(path, header)
    path.write_text(json.dumps({**header, "grid": "full"}))
    with pytest.raises(DataFileError, match="another sweep"):
        check_sweep_folder(path, header)
    # A sweep.json from before the grids moved to the methods (no defaults, no parameters) still resumes.
    path.write_text(json.dumps({**header, "configurations": []}))
    check_sweep_folder(path, {**header, "defaults": {"k": 4}, "parameters": ["k"]})
    path.write_text(json.dumps({**header, "defaults": {"k": 3}, "configurations": []}))
    with pytest.raises(DataFileError, match="another sweep"):
        check_sweep_folder(path, {**header, "defaults": {"k": 4}, "parameters": ["k"]})


def test_a_bop_csv_sweep_over_top_k_raises_the_recall(tiny_synth_root, tmp_path, capsys):
    """`bopdist sweep --method bop-csv --grid top=1,5,10,all` over gt-oracle's predictions (G_k per
    instance, every score 1, kept in file order): P = 1 throughout, R grows with K up to 1."""
    from bopdist_eval import api
    from bopdist_eval.cli import main
    from bopdist_eval.evaluate.harness import run_evaluation

    dataset = BopDataset(tiny_synth_root, "synth", "test")
    run_evaluation(api.build_method("gt-oracle"), dataset, tmp_path / "oracle", progress=False)
    results = str(tmp_path / "oracle" / "predictions.csv")
    grid = parse_grid("bop-csv", ["top=1,5,10,all"])
    rows = run_sweep("bop-csv", {"results": results}, dataset, tmp_path / "sweep", grid, executor="serial",
                     progress=False)
    assert [row["name"] for row in rows] == ["top=1", "top=5", "top=10", "top=all"]
    assert [row["top"] for row in rows] == [1, 5, 10, "all"]
    for metric in ("MPD", "MSD"):
        recalls = [row[f"R_{metric}"] for row in rows]
        assert recalls == sorted(recalls) and recalls[0] < recalls[-1] == 1.0, recalls
        assert all(row[f"P_{metric}"] == 1.0 for row in rows)
    assert [row["hypotheses"] for row in rows] == sorted(row["hypotheses"] for row in rows)
    assert (tmp_path / "sweep" / "sweep.csv").read_text().splitlines()[0] == (
        "name,top,P_MPD,R_MPD,P_MSD,R_MSD,AR_MSPD,AR_MSSD,rank_score,hypotheses,seconds_per_crop")
    summary = read_json(tmp_path / "sweep" / "sweep.json")
    assert summary["grid"] == ["top=1,5,10,all"] and summary["defaults"] == {"top": 1}
    assert summary["values"] == {"top": [1, 5, 10, "all"]} and summary["parameters"] == ["top"]
    # The command line: the same sweep, resumed from the configurations' caches.
    assert main(["sweep", "--method", "bop-csv", "--grid", "top=1,5,10,all", "--bop-path", str(tiny_synth_root),
                 "--dataset", "synth", "--split", "test", "--param", f"results={results}", "--out",
                 str(tmp_path / "sweep"), "--executor", "serial", "--quiet"]) == 0
    assert "4 configurations of bop-csv" in capsys.readouterr().out
    again = read_json(tmp_path / "sweep" / "sweep.json")["configurations"]
    key = lambda row: (row["name"], row["top"], row["P_MPD"], row["R_MPD"], row["R_MSD"])  # noqa: E731
    assert [key(row) for row in again] == [key(row) for row in summary["configurations"]]
    with pytest.raises(DataFileError, match="swept by the grid"):
        run_sweep("bop-csv", {"results": results, "top": 2}, dataset, tmp_path / "other", grid, progress=False)
    with pytest.raises(DataFileError, match=r"bop-csv: unknown parameter\(s\) bop_path"):
        run_sweep("bop-csv", {"results": results, "bop_path": "x"}, dataset, tmp_path / "other", grid,
                  progress=False)


def test_configuration_names_spell_values_as_on_the_command_line():
    from bopdist_eval.evaluate.sweep import configuration_name

    assert configuration_name({"k": 4, "tau_corr": 0.65}) == "k=4_tau_corr=0.65"
    assert configuration_name({"top": "all", "strict": True, "seed": None}) == "top=all_strict=true_seed=null"
