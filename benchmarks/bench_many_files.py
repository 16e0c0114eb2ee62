"""A version grown session by session: many episodes, each in data and video files of its own.

    python benchmarks/bench_many_files.py [--episodes 1024] [--frames 8]

A month of small appends leaves a version whose every episode has its own data file and video file
(generated here with LeRobot's writer and a file size limit of zero, then given LeRobot's default limits
back, as a version grown by appends has). On it, in one process after imports, this prints:
- merge with itself (`keep_duplicates`): Flywheel's `merge_versions` against LeRobot's `aggregate_datasets`,
  and the data files each writes;
- filter dropping every second episode: Flywheel's `filter_version` against LeRobot's `delete_episodes`;
- appending two episodes: Flywheel's append against committing the same two episodes alone.
The generated dataset is cached in benchmarks/.cache (delete it to regenerate). `--flywheel-only` leaves
LeRobot's tools out (they take minutes here), to compare Flywheel between commits.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from bench_algebra import CACHE, new_dataset, random_frame, timed

IMAGE_SIZE = 32
LEROBOT_DEFAULT_SIZES = {"data_files_size_in_mb": 100, "video_files_size_in_mb": 200}


def generate(root: Path, *, episodes: int, frames: int, seed: int, one_file_each: bool) -> Path:
    """A real LeRobot v3.0 dataset of `episodes` episodes; with `one_file_each`, each in files of its own."""
    if (root / "meta" / "info.json").exists():
        return root
    from flywheel.samples import quiet_native_stderr

    rng = np.random.default_rng(seed)
    print(f"  generating {root.name} ({episodes} episodes)...", flush=True)
    with quiet_native_stderr():
        dataset = new_dataset(root, image_size=IMAGE_SIZE, vcodec="h264")
        if one_file_each:
            dataset.meta.update_chunk_settings(data_files_size_in_mb=1e-9, video_files_size_in_mb=1e-9)
        for _ in range(episodes):
            for _ in range(frames):
                dataset.add_frame(random_frame(rng, rng.integers(0, 256, (IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)))
            dataset.save_episode()
        dataset.finalize()
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info.update(LEROBOT_DEFAULT_SIZES)
    info_path.write_text(json.dumps(info, indent=4))
    return root


def data_files(root: Path) -> int:
    return sum(1 for _ in (root / "data").rglob("*.parquet"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1024, help="episodes of the grown version")
    parser.add_argument("--frames", type=int, default=8, help="frames per episode")
    parser.add_argument("--flywheel-only", action="store_true", help="leave LeRobot's tools out")
    args = parser.parse_args()

    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flywheel.algebra.append import WrittenPart, commit_episodes
    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.merge import merge_versions
    from flywheel.store.add import add_dataset
    from flywheel.store.records import Lineage
    from flywheel.store.staging import staging
    from flywheel.store.store import Store

    CACHE.mkdir(exist_ok=True)
    grown = generate(CACHE / f"grown_{args.episodes}x{args.frames}", episodes=args.episodes, frames=args.frames,
                     seed=0, one_file_each=True)
    added = generate(CACHE / f"added_2x{args.frames}", episodes=2, frames=args.frames, seed=1, one_file_each=False)
    with tempfile.TemporaryDirectory(prefix="flywheel-bench-") as scratch:
        scratch = Path(scratch)
        with Store.open(scratch / "store") as store:
            add_dataset(store, "grown", grown)
            print(f"\na version of {args.episodes} episodes in {data_files(grown)} data files")

            fly, merged = timed(merge_versions, store, ["grown", "grown"], into="merged", keep_duplicates=True)
            print(f"merge with itself: flywheel {fly:.2f} s ({data_files(store.path(merged.commit.version))} data "
                  "files)", end="" if not args.flywheel_only else "\n", flush=True)
            if not args.flywheel_only:
                lerobot, _ = timed(aggregate_datasets, repo_ids=["bench/a", "bench/b"], aggr_repo_id="bench/aggr",
                                   roots=[grown, grown], aggr_root=scratch / "aggr")
                print(f", aggregate_datasets {lerobot:.2f} s ({data_files(scratch / 'aggr')} data files), "
                      f"ratio {lerobot / fly:.1f}x")

            even = ", ".join(str(episode) for episode in range(0, args.episodes, 2))
            fly, filtered = timed(filter_version, store, "grown", where=f"episode_index in [{even}]", into="even")
            print(f"filter dropping every second episode: flywheel {fly:.2f} s "
                  f"({data_files(store.path(filtered.version))} data files)", end="" if not args.flywheel_only
                  else "\n", flush=True)
            if not args.flywheel_only:
                original = LeRobotDataset("bench/grown", root=grown, video_backend="pyav")
                lerobot, _ = timed(delete_episodes, original, episode_indices=list(range(1, args.episodes, 2)),
                                   output_dir=scratch / "deleted", repo_id="bench/deleted")
                print(f", delete_episodes {lerobot:.2f} s ({data_files(scratch / 'deleted')} data files), "
                      f"ratio {lerobot / fly:.1f}x")

            # a version that left statistics summaries (an added one has LeRobot's stats.json, not ours)
            filter_version(store, "grown", where="true", into="month")
            month = store.resolve("month")

            def commit_part(into: str, latest) -> float:
                part = WrittenPart(shutil.copytree(added, scratch / f"part_{into}"), [{}, {}], "two episodes")
                with staging(store) as area:
                    seconds, _ = timed(commit_episodes, store, area, [part], latest=latest, into=into,
                                       lineage=Lineage(operation="collect"))
                return seconds

            appended = commit_part("month", month)
            alone = commit_part("alone", None)
            print(f"appending two episodes: {appended:.2f} s, the same two alone {alone:.2f} s, "
                  f"ratio {appended / alone:.1f}x")


if __name__ == "__main__":
    main()
