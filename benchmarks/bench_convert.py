"""Adding a LeRobot v2.1 dataset (converted on the way in) against LeRobot's converter alone, in one run.

    python benchmarks/bench_convert.py [--episodes 200] [--frames 60] [--image-size 96]

Generates a v2.1 folder as LeRobot 0.3 wrote one (a parquet file and an mp4 per episode, two cameras;
`flywheel/sample_legacy.py`), cached in benchmarks/.cache. Then, in this process after imports, alternating
three times: Flywheel's `add_dataset` of it (checking the layout, LeRobot's conversion into the staging area,
validation, hashing, registration) and LeRobot's `convert_dataset(..., push_to_hub=False)` on a copy (the
conversion alone; the copy is made before the clock starts). Prints each and the ratio.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from bench_algebra import CACHE, folder_mb, timed


def generate(*, episodes: int, frames: int, image_size: int) -> Path:
    from flywheel.sample_legacy import create_v21_sample
    from flywheel.samples import SampleSpec

    root = CACHE / f"v21_{episodes}x{frames}_{image_size}"
    if (root / "meta" / "info.json").exists():
        return root
    print(f"  generating {root.name}...", flush=True)
    partial = root.with_name(root.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    create_v21_sample(partial, SampleSpec(episodes=episodes, frames_per_episode=frames, image_size=image_size,
                                          cameras=("wrist", "scene"), seed=0), repo_id="bench/v21")
    partial.rename(root)
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--frames", type=int, default=60, help="frames per episode")
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()

    from lerobot.datasets.v30.convert_dataset_v21_to_v30 import convert_dataset

    from flywheel.samples import quiet_native_stderr
    from flywheel.store.add import add_dataset
    from flywheel.store.store import Store

    CACHE.mkdir(exist_ok=True)
    legacy = generate(episodes=args.episodes, frames=args.frames, image_size=args.image_size)
    print(f"\nv2.1 dataset: {args.episodes} episodes of {args.frames} frames, two {args.image_size} px cameras, "
          f"{folder_mb(legacy):.0f} MB in {sum(1 for p in legacy.rglob('*') if p.is_file())} files")
    for round_number in range(1, args.rounds + 1):
        with tempfile.TemporaryDirectory(prefix="flywheel-bench-") as scratch:
            scratch = Path(scratch)
            copy = scratch / "lerobot" / "bench" / "v21"
            shutil.copytree(legacy, copy)
            with Store.open(scratch / "store") as store, quiet_native_stderr():
                fly, _ = timed(add_dataset, store, "D_old", legacy)
                lerobot, _ = timed(convert_dataset, "bench/v21", root=scratch / "lerobot", push_to_hub=False)
        print(f"  round {round_number}: flywheel add {fly:7.2f} s   lerobot convert_dataset {lerobot:7.2f} s   "
              f"add / convert {fly / lerobot:5.2f}x")


if __name__ == "__main__":
    main()
