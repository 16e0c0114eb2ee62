"""VLA training input on CPU: Flywheel's decoded-frame cache against LeRobotDataset + DataLoader.

    python benchmarks/bench_train_input.py [--episodes 4] [--resolution 128] [--batches 30]

Records a shared-autonomy session in the rig (three cameras at --resolution, cached in benchmarks/.cache),
then measures on that one dataset, in this process:
  * input only: samples/s of LeRobotDataset(delta_timestamps=action chunk) + DataLoader (0 and 2 workers)
    against `ChunkSamples.batch` (after the one-off cache build, whose time is printed too);
  * training: samples/s of whole uni-ahfe steps (preprocess, forward, backward, AdamW) fed by each.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import torch

CACHE = Path(__file__).resolve().parent / ".cache"


def recorded_session(*, episodes: int, resolution: int):
    from flywheel.rig.session import CollectRequest, collect
    from flywheel.store.store import Store

    store = Store.open(CACHE / f"train-input-{episodes}x{resolution}")
    name = "D_bench"
    if store.catalog.latest(name) is None:
        print(f"  recording {episodes} shared-autonomy episodes at {resolution} px...", flush=True)
        collect(store, CollectRequest(mode="shared-autonomy", episodes=episodes, into=name, resolution=resolution,
                                      record_grid=False, workers=2, seed=7))
    return store, store.resolve(name)


def build_policy(root: Path):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    from flywheel.train.vla import CPU_SIZE

    register_third_party_plugins()
    config = PreTrainedConfig.get_choice_class("flywheel_vla")(device="cpu", push_to_hub=False, ahfe=True,
                                                              **CPU_SIZE)
    meta = LeRobotDatasetMetadata("bench/train", root=root)
    torch.manual_seed(0)
    policy = make_policy(config, ds_meta=meta)
    preprocess, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    return config, policy, preprocess, torch.optim.AdamW(policy.parameters(), lr=config.optimizer_lr)


def lerobot_batches(root: Path, config, *, batch_size: int, workers: int):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("bench/train", root=root, video_backend="pyav",
                             delta_timestamps={"action": [i / 30 for i in range(config.chunk_size)]})
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers,
                                         generator=torch.Generator().manual_seed(0))
    while True:
        yield from loader


def cached_batches(samples, *, batch_size: int):
    generator = torch.Generator().manual_seed(0)
    while True:
        yield samples.batch(torch.randint(len(samples), (batch_size,), generator=generator))


def rate(batches, *, count: int, batch_size: int, step=None) -> float:
    next(batches)  # the first batch starts workers and opens files; not counted
    start = time.perf_counter()
    for _ in range(count):
        batch = next(batches)
        if step is not None:
            step(batch)
    return count * batch_size / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args()

    from flywheel.algebra.source import SourceVersion
    from flywheel.train.chunks import load_chunk_samples

    torch.set_num_threads(2)
    store, version = recorded_session(episodes=args.episodes, resolution=args.resolution)
    root = store.path(version)
    config, policy, preprocess, optimizer = build_policy(root)
    shutil.rmtree(store.layout.cache, ignore_errors=True)
    source = SourceVersion(store, version)
    started = time.perf_counter()
    samples = load_chunk_samples(source, features=[*config.consumed_features, "action"], image_size=config.image_size,
                                 chunk=config.chunk_size, episodes=sorted(source.episodes),
                                 cache_root=store.layout.cache, cache_id=version.id)
    build_s = time.perf_counter() - started
    print(f"dataset: {version.key}, {len(samples)} frames, {len(source.video_keys)} cameras at {args.resolution} px; "
          f"policy images {config.image_size} px; batch {args.batch_size}")
    print(f"  frame cache built in {build_s:.1f} s (once per version and image size)")

    def step(batch) -> None:
        loss, _ = policy.forward(preprocess(batch))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    size = args.batch_size
    results: dict[str, float] = {}
    for label, factory in (("LeRobotDataset+DataLoader, 0 workers", lambda: lerobot_batches(root, config, batch_size=size, workers=0)),
                           ("LeRobotDataset+DataLoader, 2 workers", lambda: lerobot_batches(root, config, batch_size=size, workers=2)),
                           ("Flywheel ChunkSamples (cached)", lambda: cached_batches(samples, batch_size=size))):
        results[f"input {label}"] = rate(factory(), count=args.batches, batch_size=size)
        results[f"train {label}"] = rate(factory(), count=args.batches, batch_size=size, step=step)
    for key, value in results.items():
        print(f"  {key:52s} {value:8.1f} samples/s")
    for kind in ("input", "train"):
        ours = results[f"{kind} Flywheel ChunkSamples (cached)"]
        for workers in (0, 2):
            theirs = results[f"{kind} LeRobotDataset+DataLoader, {workers} workers"]
            print(f"  {kind}: cached / LeRobot ({workers} workers) = {ours / theirs:.1f}x")


if __name__ == "__main__":
    main()
