"""Benchmark: rendering the synthetic BOP dataset (bopdist_eval.synth.dataset.generate_dataset).

Renders a preset into a temporary folder (or --out) and prints the wall time per split and per
image. The default is a small preset (1 test scene of 4 images, 2 training scenes of 20 images)
in one process; the full default preset (200 test + 5,000 train_pbr images) is::

    .venv/bin/python bench/bench_synth.py --preset default --workers 2

The last line is the one that counts:
``BENCH synth wall_s=.. images=.. per_image_ms=.. workers=..`` (per_image_ms: wall time per image,
all splits, models written beforehand and not counted). ``--profile`` (one worker) prints the
functions that take the most time.
"""

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    from bopdist_eval.render import egl_unavailable_reason
    from bopdist_eval.synth.dataset import PRESETS, SynthPreset, generate_dataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small",
                        help=f"'small' (1x4 test, 2x20 train) or one of {', '.join(PRESETS)}")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--splits", nargs="+", default=["test", "train_pbr"])
    parser.add_argument("--out", help="BOP root to render into (default: a temporary folder, deleted)")
    parser.add_argument("--profile", action="store_true", help="cProfile the render (workers=1)")
    args = parser.parse_args()

    reason = egl_unavailable_reason()
    if reason is not None:
        print(f"no EGL context: {reason}")
        print("BENCH synth skipped=1")
        return 0
    preset = SynthPreset("small", 1, 4, 2, 20) if args.preset == "small" else PRESETS[args.preset]
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_synth_"))
    try:
        generate_dataset(root, preset, splits=(), progress=False)  # the models first, not timed
        per_split = {}
        profiler = None
        if args.profile:
            import cProfile

            profiler = cProfile.Profile()
        start = time.perf_counter()
        for split in args.splits:
            t0 = time.perf_counter()
            if profiler:
                profiler.enable()
            summary = generate_dataset(root, preset, splits=(split,), workers=1 if profiler else args.workers,
                                       progress=False)
            if profiler:
                profiler.disable()
            per_split[split] = (time.perf_counter() - t0, summary.images.get(split, 0))
        wall = time.perf_counter() - start
        for split, (seconds, images) in per_split.items():
            print(f"{split}: {images} images in {seconds:.1f} s, {1000 * seconds / max(images, 1):.1f} ms per image")
        if profiler:
            import pstats

            pstats.Stats(profiler).sort_stats("tottime").print_stats(20)
        images = sum(n for _, n in per_split.values())
        print(f"BENCH synth wall_s={wall:.1f} images={images} per_image_ms={1000 * wall / max(images, 1):.1f} "
              f"workers={args.workers}")
    finally:
        if not args.out:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
