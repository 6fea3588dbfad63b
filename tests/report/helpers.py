"""Fake run and sweep folders with known numbers for the report tests, and a method that makes real ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image

from bopdist_eval.api import Method, PosePrediction
from bopdist_eval.data.instance_records import record_columns, threshold_column, write_records
from tests.conftest import rot_z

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
    # Records that belong to distrib.json (its instance count and means), as the harness writes them.
    instances = [] if distrib is None else [
        {"scene_id": 1, "im_id": i, "gt_id": 0, "obj_id": 1, "visib_fract": 0.5,
         **{f"{kind}_{metric.upper()}": distrib[metric][kind] for metric in ("mpd", "msd") for kind in ("P", "R")}}
        for i in range(distrib.get("instances", 0))]
    write_fake_records(path, instances, gt=(distrib or {}).get("gt", "bop-distrib"))
    return path


def write_fake_records(path: Path, instances: list[dict], dataset: str = "synth", gt: str = "bop-distrib") -> None:
    """instances.csv / instances.npz for instances given as {scene_id, im_id, gt_id, obj_id, visib_fract,
    P_MPD, R_MPD, P_MSD, R_MSD, predictions}: flat curves, one identity GT pose and ``predictions``
    identity hypotheses each."""
    rows, gt_R, prediction_R = [], [], []
    for item in instances:
        row = {key: item[key] for key in ("scene_id", "im_id", "gt_id", "obj_id", "visib_fract")}
        row.update(predictions=item.get("predictions", 1), gt_poses=1)
        for metric, thresholds in (("mpd", MPD_THRESHOLDS), ("msd", MSD_THRESHOLDS)):
            for kind in ("P", "R"):
                row.update({threshold_column(kind, metric, th): item[f"{kind}_{metric.upper()}"] for th in thresholds})
        row.update({m: item[m] for m in ("P_MPD", "R_MPD", "P_MSD", "R_MSD")}, best_MSPD=np.nan, best_MSSD=np.nan)
        rows.append(row)
        gt_R.append(np.eye(3)[None])
        prediction_R.append(np.repeat(np.eye(3)[None], row["predictions"], axis=0))
    table = pd.DataFrame(rows, columns=record_columns(MPD_THRESHOLDS, MSD_THRESHOLDS))

    def offsets(parts):
        return np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)

    write_records(path, table, {
        "scene_id": table["scene_id"].to_numpy(np.int64), "im_id": table["im_id"].to_numpy(np.int64),
        "gt_id": table["gt_id"].to_numpy(np.int64), "gt_offsets": offsets(gt_R),
        "gt_R": np.concatenate(gt_R) if gt_R else np.zeros((0, 3, 3)), "prediction_offsets": offsets(prediction_R),
        "prediction_R": np.concatenate(prediction_R) if prediction_R else np.zeros((0, 3, 3)),
        "prediction_score": np.ones(sum(len(p) for p in prediction_R)),
        "dataset": np.array(dataset), "split": np.array("test"), "gt": np.array(gt)})


def make_sweep(root: Path, rows: list[dict]) -> Path:
    path = root / "sweep"
    path.mkdir(parents=True)
    values = {"k": [3, 4, 5], "tau_corr": [0.65, 0.8], "tau_dens": [10], "tau_score": [0.9]}
    (path / "sweep.json").write_text(json.dumps({"method": "corr2distrib", "grid": "paper", "values": values,
                                                 "configurations": rows}))
    return path


QUARTER = [rot_z(k * np.pi / 2) for k in range(4)]


class FixedPoses(Method):
    """A test double: "distrib" returns the 4-fold set of gt 0, a wrong pose for gt 1 and the GT
    pose of gt 2; "single" the GT pose of each instance."""

    def __init__(self, name: str):
        self.name = name

    def predict(self, request):
        gt = self.dataset.scene_gt(request.scene_id)[request.im_id][request.inst_id]
        if self.name == "single-method":
            return PosePrediction(gt.R[None], gt.t[None], np.ones(1))
        if request.inst_id == 0:
            return PosePrediction(np.stack([gt.R @ q for q in QUARTER]), np.repeat(gt.t[None], 4, axis=0),
                                  np.array([0.9, 0.8, 0.7, 0.6]))
        if request.inst_id == 1:
            return PosePrediction((rot_z(1.0) @ gt.R)[None], (gt.t + 50)[None], np.array([0.5]))
        return PosePrediction(gt.R[None], gt.t[None], np.ones(1))


def with_images(dataset) -> None:
    """The tiny dataset plus what `bopdist eval` crops from: an RGB image and GT boxes."""
    scene = dataset.scene_path(1)
    (scene / "rgb").mkdir()
    Image.fromarray(np.zeros((540, 720, 3), dtype=np.uint8)).save(scene / "rgb" / "000000.png")
    info = json.loads((scene / "scene_gt_info.json").read_text())
    for entry in info["0"]:
        entry["bbox_visib"] = [300, 200, 100, 100]
    (scene / "scene_gt_info.json").write_text(json.dumps(info))
