"""Benchmark (a): score all 14 real T-LESS slice submissions under the BOP'19 and BOP'24 protocols.

Reads ../shared/data (skips with a BENCH line when absent), checks every number against the
reference toolkit's files (BOP'19 recalls and AR; BOP'24 mAPs and time per image), and prints the
wall time of each protocol (model loading included in the first, as a user sees it) and its ratio
to the reference toolkit's time on the same slice, one process: 178.6 s (BOP'19 MSSD+MSPD) and
458 s (BOP'24, eval_bop24_pose.py).
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def main() -> int:
    if not (SHARED / "bop" / "tless").is_dir():
        print("../shared/data not present: nothing to benchmark")
        print("BENCH score_slice skipped=1")
        return 0
    from bopdist_eval import BopDataset, score_files

    reference = json.loads((SHARED / "reference" / "bop19_mssd_mspd_nosym_cad.json").read_text())
    reference24 = json.loads((SHARED / "reference" / "bop24_mssd_mspd_nosym_cad.json").read_text())
    paths = sorted((SHARED / "results" / "tless").glob("*.csv"))
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dataset = BopDataset(SHARED / "bop", "tless", "test")
        scores, board = score_files(paths, dataset, "bop19", strict=False, progress=False)
        wall = time.perf_counter() - start
        start = time.perf_counter()
        dataset24 = BopDataset(SHARED / "bop", "tless", "test", targets_filename="test_targets_bop24.json")
        scores24, _ = score_files(paths, dataset24, "bop24", strict=False, progress=False)
        wall24 = time.perf_counter() - start
    worst = 0.0
    for score in scores:
        for metric in ("mssd", "mspd"):
            expected = reference[score.name][metric]
            worst = max(worst, float(np.max(np.abs(np.array(score.metrics[metric].recalls) - expected["recalls"]))),
                        abs(score.metrics[metric].AR - expected["AR"]))
    worst24 = 0.0
    for score in scores24:
        got = score.to_dict()
        for key, value in reference24[score.name].items():
            if key != "dropped_rows":
                worst24 = max(worst24, abs(got[key] - value))
    estimates = sum(len(s.metrics["mssd"].per_object) for s in scores)
    print(board.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    print(f"\nBOP'19: {len(scores)} files scored in {wall:.2f} s ({wall / len(scores):.3f} s per file, "
          f"{178.6 / wall:.0f}x the reference toolkit's 178.6 s); max |difference| to the reference: {worst:.1e}")
    print(f"BOP'24: {len(scores24)} files scored in {wall24:.2f} s ({458.0 / wall24:.0f}x the reference's 458 s); "
          f"max |difference| to the reference: {worst24:.1e}")
    print(f"BENCH score_slice wall_s={wall:.3f} files={len(scores)} max_abs_diff={worst:.1e} "
          f"per_file_s={wall / len(scores):.3f} objects={estimates} bop24_wall_s={wall24:.3f} "
          f"bop24_max_abs_diff={worst24:.1e}")
    return 0 if worst <= 1e-9 and worst24 <= 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
