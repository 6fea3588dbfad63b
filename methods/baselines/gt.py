"""GT baselines: ``gt-oracle`` (the GT distribution) and ``gt-single`` (the GT pose).

Input: the evaluated dataset itself (no file of their own). Parameters (``--param KEY=VALUE``):

- ``bop_path`` (default: $BOP_PATH), ``dataset`` ("tless"), ``split`` ("test"), ``model_type``
  (None: eval models, else cad): the dataset whose GT is returned; pass the same as ``bopdist
  eval``'s ``--bop-path/--dataset/--split``.
- gt-oracle only: ``gt`` = "auto" (default: the harness's rule: BOP-Distrib GT when every target
  scene has its scene_gt_distrib.json, in ``distrib_root`` when given, else the global
  symmetries of models_info), "bop" (global symmetries) or "bop-distrib"; ``distrib_root``
  (folder of the scene folders holding scene_gt_distrib.json, as ``bopdist eval --distrib-root``).

Predictions: gt-oracle returns G_k, the GT pose set of the instance under the chosen GT (index 0
= the annotated pose; every score 1, so its best pose is the annotated one): scored against the
same GT, its precision and recall are 1 at every threshold, which checks the whole chain
(crops, association by inst_id, predictions file, distances, pooling). gt-single returns the
annotated pose alone (score 1): P = 1 and R = 1 / |G_k|.
"""

from __future__ import annotations

import numpy as np

from bopdist_eval.evaluate.harness import CropRequest, PosePrediction
from methods import register
from methods.baselines.common import choice, gt_instance, open_dataset

GT_CHOICES = ("auto", "bop", "bop-distrib")


def gt_source(dataset, gt: str = "auto", distrib_root: str | None = None):
    """The GT source the harness scores against ("auto"), or the one named."""
    from bopdist_eval.evaluate.gt import GlobalSymmetryGT

    if gt == "bop":
        return GlobalSymmetryGT(dataset)
    if gt == "bop-distrib":
        from bopdist_eval.distrib.annotate import DistribGT

        return DistribGT(dataset, root=distrib_root)
    # The harness's rule, taken from the harness so that the two can never disagree.
    from bopdist_eval.evaluate.harness import default_gt_source

    return default_gt_source(dataset, distrib_root)


@register("gt-single")
class GTSingle:
    """The annotated GT pose of each instance (score 1). Parameters: see the module docstring."""

    name = "gt-single"

    def __init__(self, bop_path: str | None = None, dataset: str = "tless", split: str = "test",
                 model_type: str | None = None):
        self.dataset = open_dataset(self.name, bop_path, dataset, split, model_type)

    def config(self) -> dict:
        return {"bop_path": str(self.dataset.root), "dataset": self.dataset.name, "split": self.dataset.split,
                "model_type": self.dataset.model_type}

    def predict(self, request: CropRequest) -> PosePrediction:
        instance = gt_instance(self.name, self.dataset, request)
        return PosePrediction(R=instance.R[None].copy(), t=instance.t[None].copy(), scores=np.ones(1))


@register("gt-oracle")
class GTOracle(GTSingle):
    """The GT distribution G_k of each instance (scores 1). Parameters: see the module docstring."""

    name = "gt-oracle"

    def __init__(self, bop_path: str | None = None, dataset: str = "tless", split: str = "test",
                 model_type: str | None = None, gt: str = "auto", distrib_root: str | None = None):
        super().__init__(bop_path, dataset, split, model_type)
        self.gt = choice(self.name, "gt", gt, GT_CHOICES)
        self.distrib_root = str(distrib_root) if distrib_root else None
        self.source = gt_source(self.dataset, self.gt, self.distrib_root)

    def config(self) -> dict:
        return {**super().config(), "gt": self.gt, "gt_source": self.source.name, "distrib_root": self.distrib_root}

    def predict(self, request: CropRequest) -> PosePrediction:
        poses = self.source.poses(gt_instance(self.name, self.dataset, request))
        return PosePrediction(R=np.array(poses.R, dtype=np.float64), t=np.array(poses.t, dtype=np.float64),
                              scores=np.ones(len(poses.R)))
