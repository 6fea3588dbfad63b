"""raw_error_matrices: many (image, object) targets in one batched pass per object, each image with
its own camera, GTs with several poses (symmetric copies), targets without estimates or GTs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from bopdist_eval.evaluate.pose_errors import raw_error_matrices
from bopdist_eval.geometry.model_geometry import ModelGeometry
from bopdist_eval.geometry.rotations import rotation_vector_to_matrix
from bopdist_eval.metrics.pose_distances import PoseDistance, PoseSet

K = np.array([[1075.0, 0.0, 360.0], [0.0, 1073.0, 270.0], [0.0, 0.0, 1.0]])


def test_batched_errors_equal_each_targets_own_exact_minima():
    rng = np.random.default_rng(0)
    geometries = {o: ModelGeometry.from_points(rng.normal(size=(300, 3)) * [30.0, 20.0, 10.0 * o], 80.0 * o)
                  for o in (1, 2)}
    cameras = {im: K * [[1 + 0.01 * im], [1 - 0.02 * im], [1]] for im in range(8)}
    dataset = SimpleNamespace(geometry=geometries.__getitem__, camera_K=lambda scene, im: cameras[im])

    def poses(count, spread=0.2, centre=(0.0, 0.0, 800.0)):
        return PoseSet(rotation_vector_to_matrix(rng.normal(size=(count, 3)) * spread),
                       np.asarray(centre) + rng.normal(size=(count, 3)) * 20.0)

    gt_sets = {}  # gt key -> its pose set (1 to 3 poses)
    rows_R, rows_t, targets = [], [], []
    for im in range(8):
        for obj_id in (1, 2):
            gts = [SimpleNamespace(key=(im, obj_id, g), obj_id=obj_id, t=None) for g in range(int(rng.integers(0, 3)))]
            for g in gts:
                gt_sets[g.key] = poses(int(rng.integers(1, 4)))
                g.t = gt_sets[g.key].t[0]
            count = int(rng.integers(0, 4))
            estimates = poses(count, spread=0.3)
            for e in range(count if gts else 0):  # near one of the GT's poses, some within the cutoffs
                near = gt_sets[gts[int(rng.integers(len(gts)))].key]
                pick = int(rng.integers(len(near)))
                estimates.R[e] = rotation_vector_to_matrix(rng.normal(size=(1, 3)) * 0.03)[0] @ near.R[pick]
                estimates.t[e] = near.t[pick] + rng.normal(size=3) * 4.0
            rows = np.arange(len(rows_R), len(rows_R) + count)
            rows_R.extend(estimates.R)
            rows_t.extend(estimates.t)
            targets.append((1, im, rows, gts))
    results = SimpleNamespace(R=np.array(rows_R), t=np.array(rows_t))
    gt_source = SimpleNamespace(poses=lambda g: gt_sets[g.key])
    cutoffs = {"mssd": 40.0, "mspd": 30.0}
    raw = raw_error_matrices(results, dataset, gt_source, targets, ("mssd", "mspd"), lambda m, d: cutoffs[m])
    assert len(raw) == len(targets)
    checked = 0
    for (_, im, rows, gts), values in zip(targets, raw):
        for metric, distance in (("mssd", "msd"), ("mspd", "mpd")):
            assert values[metric].shape == (len(rows), len(gts))
            if not (len(rows) and len(gts)):
                continue
            exact = PoseDistance(distance, geometries[gts[0].obj_id], cameras[im])
            estimates = PoseSet(results.R[rows], results.t[rows])
            want = np.stack([exact.matrix(estimates, gt_sets[g.key]).min(axis=1) for g in gts], axis=1)
            if metric == "mssd":  # the reference's sphere test
                centre = np.linalg.norm(results.t[rows][:, None] - np.stack([g.t for g in gts])[None], axis=2)
                want = np.where(centre < geometries[gts[0].obj_id].diameter, want, np.inf)
            below = want < cutoffs[metric]
            np.testing.assert_array_equal(values[metric][below], want[below])
            assert np.all(values[metric][~below] >= cutoffs[metric])
            checked += int(below.sum())
    assert checked >= 10
