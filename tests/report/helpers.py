"""Fake run and sweep folders with known numbers for the report tests."""

from __future__ import annotations

import json
from pathlib import Path

MSD_THRESHOLDS = [0.05 * i for i in range(1, 11)]
MPD_THRESHOLDS = [5.0 * i for i in range(1, 11)]


def distrib_json(P_MPD, R_MPD, P_MSD, R_MSD, per_object=None, instances=10) -> dict:
    def entry(thresholds, P, R):
        return {"thresholds": thresholds, "precision": [P] * 10, "recall": [R] * 10, "P": P, "R": R}

    return {"mpd": entry(MPD_THRESHOLDS, P_MPD, R_MPD), "msd": entry(MSD_THRESHOLDS, P_MSD, R_MSD),
            "instances": instances, "rank_score": (P_MPD + R_MPD + P_MSD + R_MSD) / 4, "rank_rule": "mean4",
            "gt": "bop-distrib", "per_object": per_object or {}}


def single_json(mspd, mssd, obj_recalls=None) -> dict:
    obj_recalls = obj_recalls or {}
    return {"mspd": {"AR": mspd, "obj_recalls": {k: v[0] for k, v in obj_recalls.items()}},
            "mssd": {"AR": mssd, "obj_recalls": {k: v[1] for k, v in obj_recalls.items()}},
            "AR": (mspd + mssd) / 2, "gt": "bop-distrib"}


def make_run(root: Path, folder: str, method: str, distrib: dict | None, single: dict | None,
             box_source: str | None = None) -> Path:
    path = root / folder
    path.mkdir(parents=True)
    method_config = {"box_source": box_source} if box_source else {}
    (path / "config.json").write_text(json.dumps({
        "method": method, "method_config": method_config, "dataset": "synth", "split": "test",
        "bop_path": str(root / "bop"), "model_type": "eval",
        "harness": {"box": "bbox_visib", "distrib_root": None, "distribution": {}}}))
    if distrib is not None:
        (path / "distrib.json").write_text(json.dumps(distrib))
    if single is not None:
        (path / "single.json").write_text(json.dumps(single))
    (path / "timing.json").write_text(json.dumps({"crops": 1, "seconds_per_crop": 0.5}))
    return path


def make_sweep(root: Path, rows: list[dict]) -> Path:
    path = root / "sweep"
    path.mkdir(parents=True)
    values = {"k": [3, 4, 5], "tau_corr": [0.65, 0.8], "tau_dens": [10], "tau_score": [0.9]}
    (path / "sweep.json").write_text(json.dumps({"method": "corr2distrib", "grid": "paper", "values": values,
                                                 "configurations": rows}))
    return path
