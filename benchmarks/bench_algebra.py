"""Dataset algebra against LeRobot's own tools, measured in one run on this machine.

    python benchmarks/bench_algebra.py [--big-mb 265] [--small-mb 25]

Prints, for merge: Flywheel's `merge_versions` vs `lerobot.datasets.aggregate.aggregate_datasets` on the
same two datasets (library calls, after imports, in this process); for filter and split dropping half
the episodes: Flywheel vs `lerobot.datasets.dataset_tools.delete_episodes`; and the wall time and peak
memory of the `flywheel merge` / `flywheel filter` commands at the small and the big size. Generated
datasets are cached in benchmarks/.cache (delete it to regenerate).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CACHE = Path(__file__).resolve().parent / ".cache"
FRAMES_PER_EPISODE = 60
IMAGE_SIZE = 256


def folder_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def new_dataset(root: Path, *, image_size: int = IMAGE_SIZE, **create_options):
    """An empty LeRobot dataset of the benchmarks' features at `root` (anything there is replaced)."""
    shutil.rmtree(root, ignore_errors=True)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flywheel.samples import contract_features

    features = contract_features(image_size=image_size, cameras=("wrist",))
    # LeRobot 0.4.4's aggregate_datasets fails on 2-D features such as the (5, 3) tactile resultant
    # (ArrowTypeError in append_or_create_parquet_file), so the shared inputs leave it out
    features.pop("observation.tactile.force")
    return LeRobotDataset.create(repo_id=f"bench/{root.name}", fps=30, root=root, use_videos=True, features=features,
                                 **create_options)


def random_frame(rng: np.random.Generator, image: np.ndarray) -> dict:
    return {
        "observation.state": rng.normal(size=18).astype(np.float32),
        "observation.effort": rng.normal(size=12).astype(np.float32),
        "action": rng.normal(size=18).astype(np.float32),
        "intervention": np.array([0], dtype=np.int64),
        "task": "pick up the object on the table and place it in the box",
        "observation.images.wrist": image,
    }


def generate(root: Path, *, video_mb: float, seed: int) -> Path:
    """A real LeRobot v3.0 dataset whose (AV1, noisy 256x256) video adds up to about `video_mb`."""
    if (root / "meta" / "info.json").exists():
        return root
    from flywheel.samples import quiet_native_stderr

    rng = np.random.default_rng(seed)
    print(f"  generating {root.name} (~{video_mb:g} MB of video)...", flush=True)
    with quiet_native_stderr():
        dataset = new_dataset(root, streaming_encoding=True)
        while not (root / "videos").exists() or folder_mb(root / "videos") < video_mb:
            base = rng.integers(0, 256, (IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
            for _ in range(FRAMES_PER_EPISODE):
                noise = rng.integers(0, 64, (IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
                dataset.add_frame(random_frame(rng, base + noise))
            dataset.save_episode()
        dataset.finalize()
    return root


def timed(function, *args, **kwargs) -> tuple[float, object]:
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return time.perf_counter() - start, result


def command(args: list[str]) -> tuple[float, float]:
    """Wall seconds and peak resident MB of one `flywheel` command."""
    done = subprocess.run(["/usr/bin/time", "-f", "%e %M", sys.executable, "-m", "flywheel", "--quiet", *args],
                          capture_output=True, text=True, check=True)
    seconds, kilobytes = done.stderr.strip().splitlines()[-1].split()
    return float(seconds), float(kilobytes) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--big-mb", type=float, default=265.0, help="video MB per big dataset (two are merged)")
    parser.add_argument("--small-mb", type=float, default=25.0, help="video MB per small dataset")
    args = parser.parse_args()

    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.merge import merge_versions
    from flywheel.algebra.split import Part, split_version
    from flywheel.store.add import add_dataset
    from flywheel.store.store import Store

    CACHE.mkdir(exist_ok=True)
    sizes = {"big": args.big_mb, "small": args.small_mb}
    sources = {f"{size}_{side}": generate(CACHE / f"{size}_{side}_{mb:g}", video_mb=mb, seed=hash((size, side)) % 2**32)
               for size, mb in sizes.items() for side in ("a", "b")}
    with tempfile.TemporaryDirectory(prefix="flywheel-bench-") as scratch:
        scratch = Path(scratch)
        store_root = scratch / "store"
        with Store.open(store_root) as store:
            for label, path in sources.items():
                add_dataset(store, label, path)
            total_big = folder_mb(sources["big_a"] / "videos") + folder_mb(sources["big_b"] / "videos")
            print(f"\nmerge of two datasets holding {total_big:.0f} MB of video")
            fly, _ = timed(merge_versions, store, ["big_a", "big_b"], into="merged")
            lerobot, _ = timed(aggregate_datasets, repo_ids=["bench/a", "bench/b"], aggr_repo_id="bench/aggr",
                               roots=[sources["big_a"], sources["big_b"]], aggr_root=scratch / "aggr")
            print(f"  flywheel merge_versions   {fly:8.3f} s")
            print(f"  lerobot aggregate_datasets {lerobot:7.3f} s   ratio {lerobot / fly:6.1f}x")

            episodes = store.resolve("big_a").summary.episodes
            half = episodes // 2
            print(f"\ndropping half of {episodes} episodes of a dataset holding "
                  f"{folder_mb(sources['big_a'] / 'videos'):.0f} MB of video")
            fly_filter, _ = timed(filter_version, store, "big_a", where=f"episode_index < {half}", into="filtered")
            fly_split, _ = timed(split_version, store, "big_a", parts=[Part("half", 0.5)], seed=0)
            original = LeRobotDataset("bench/big_a", root=sources["big_a"], video_backend="pyav")
            lerobot, _ = timed(delete_episodes, original, episode_indices=list(range(half, episodes)),
                               output_dir=scratch / "deleted", repo_id="bench/deleted")
            print(f"  flywheel filter_version   {fly_filter:8.3f} s   ratio {lerobot / fly_filter:6.1f}x")
            print(f"  flywheel split_version    {fly_split:8.3f} s   ratio {lerobot / fly_split:6.1f}x")
            print(f"  lerobot delete_episodes   {lerobot:8.3f} s")

        print("\ncommands (wall time incl. start-up, peak resident memory)")
        for size in ("small", "big"):
            mb = folder_mb(sources[f"{size}_a"] / "videos") + folder_mb(sources[f"{size}_b"] / "videos")
            merge_s, merge_mb = command(["--store", str(store_root), "merge", f"{size}_a", f"{size}_b", "--into", f"cmd_{size}"])
            half = Store.open(store_root).resolve(f"{size}_a").summary.episodes // 2
            filt_s, filt_mb = command(["--store", str(store_root), "filter", f"{size}_a", "--where",
                                       f"episode_index < {half}", "--into", f"cmdf_{size}"])
            print(f"  {size:5s} ({mb:5.0f} MB merged): merge {merge_s:6.2f} s {merge_mb:6.0f} MB peak | "
                  f"filter {filt_s:6.2f} s {filt_mb:6.0f} MB peak")


if __name__ == "__main__":
    main()
