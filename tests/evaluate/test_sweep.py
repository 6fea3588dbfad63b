"""Parameter sweeps: grids, one run per configuration, the stage-1 cache reused, executors agree."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bopdist_eval.data.datasets import BopDataset
from bopdist_eval.evaluate.sweep import DEFAULTS, configuration_name, grid_configurations, run_sweep
from bopdist_eval.io import DataFileError, read_json


def test_paper_grid_is_one_parameter_at_a_time_around_the_defaults():
    configs = grid_configurations("paper")
    assert len(configs) == 14 and configs[0] == DEFAULTS
    for config in configs[1:]:
        assert sum(config[key] != DEFAULTS[key] for key in DEFAULTS) == 1
    assert {c["k"] for c in configs} == {3, 4, 5, 6}
    assert sorted({c["tau_corr"] for c in configs}) == [0.60, 0.65, 0.70, 0.75, 0.80]
    full = grid_configurations("full")
    assert len(full) == 4 * 5 * 4 * 4 and full[0] == DEFAULTS
    assert len({configuration_name(c) for c in full}) == len(full)
    assert configuration_name(DEFAULTS) == "k=4_tau_corr=0.65_tau_dens=10_tau_score=0.9"
    with pytest.raises(ValueError, match="unknown grid"):
        grid_configurations("tiny")


SMALL = {"k": [3, 4], "tau_corr": [0.65, 0.8], "tau_dens": [10], "tau_score": [0.9]}


@pytest.fixture(scope="module")
def test_split(tiny_synth_root):
    return BopDataset(tiny_synth_root, "synth", "test")


def _params(trained, cache):
    _, model = trained
    return {"weights": str(model), "cache_dir": str(cache), "max_groups": 8}


def test_sweep_reuses_stage1_and_executors_agree(trained, test_split, tmp_path):
    serial = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "serial",
                       values=SMALL, executor="serial", progress=False)
    assert [r["name"] for r in serial] == ["k=4_tau_corr=0.65_tau_dens=10_tau_score=0.9",
                                           "k=3_tau_corr=0.65_tau_dens=10_tau_score=0.9",
                                           "k=4_tau_corr=0.8_tau_dens=10_tau_score=0.9"]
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
                       values=SMALL, executor="process", workers=2, progress=False)
    for a, b in zip(serial, pooled):
        assert a["name"] == b["name"]
        np.testing.assert_allclose([a[k] for k in ("P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSSD")],
                                   [b[k] for k in ("P_MPD", "R_MPD", "P_MSD", "R_MSD", "AR_MSSD")])
    summary = read_json(tmp_path / "serial" / "sweep.json")
    assert len(summary["configurations"]) == 3
    assert (tmp_path / "serial" / "sweep.csv").read_text().splitlines()[0].startswith("name,k,tau_corr")
    with pytest.raises(DataFileError, match="another sweep"):
        run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "serial",
                  grid="full", values=SMALL, executor="serial", progress=False)
    with pytest.raises(DataFileError, match="swept by the grid"):
        run_sweep("corr2distrib", {**_params(trained, tmp_path / "cache"), "k": 3}, test_split, tmp_path / "x",
                  values=SMALL, progress=False)


# Ray's start-up alone is ~20 s: the optional cluster executor runs with the slow checks (`make test-slow`);
# the process and serial executors are compared in `make test` (test_sweep_reuses_stage1_and_executors_agree).
@pytest.mark.slow
def test_ray_executor_in_local_mode(trained, test_split, tmp_path):
    pytest.importorskip("ray")
    serial = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "serial",
                       values=SMALL, executor="serial", progress=False)
    distributed = run_sweep("corr2distrib", _params(trained, tmp_path / "cache"), test_split, tmp_path / "ray",
                            values=SMALL, executor="ray", workers=2, progress=False)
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
