"""Training batches of action chunks, as LeRobotDataset(delta_timestamps={"action": ...}) yields them.

Numbers are read once from the parquet files into tensors; camera frames come from the decoded-frame cache
at the policy's image size. A batch is then a handful of tensor gathers instead of one video seek and
decode per sampled frame, which is what keeps CPU training from being bound by its input.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from flywheel.algebra.source import DatasetSource
from flywheel.tables import dense, read_parquet
from flywheel.train.frames import cached_frames


@dataclass(frozen=True)
class ChunkSamples:
    """Every frame of the chosen episodes as a sample: its observation and the next `chunk` actions."""

    numeric: dict[str, torch.Tensor]  # per feature, (total frames, ...) in global frame order
    images: dict[str, np.ndarray]  # per camera, uint8 (total frames, 3, size, size), memory-mapped
    episode_start: torch.Tensor  # per frame: the first frame of its episode
    episode_end: torch.Tensor  # per frame: one past the last frame of its episode
    task_index: torch.Tensor
    tasks: tuple[str, ...]
    frames: torch.Tensor  # the global indices that are samples
    chunk: int
    spans: dict[int, tuple[int, int]]  # episode index -> its global frames [start, stop)
    # feature -> N: the feature's value at the episode's first frame, and `<feature>_is_pad` for frames from N on
    first_frames: dict[str, int] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    def of_episodes(self, episodes: Sequence[int]) -> ChunkSamples:
        """The samples of `episodes` only, sharing every array (train and held-out sets read the data once)."""
        ranges = [np.arange(*self.spans[e]) for e in sorted(set(episodes))]
        frames = torch.from_numpy(np.concatenate(ranges) if ranges else np.zeros(0, dtype=np.int64))
        return dataclasses.replace(self, frames=frames)

    def batch(self, picks: torch.Tensor) -> dict:
        """Samples `picks` (positions in `frames`) stacked as a LeRobot DataLoader batch."""
        frames = self.frames[picks]
        ahead = frames[:, None] + torch.arange(self.chunk)[None]
        end = self.episode_end[frames][:, None]
        batch: dict = {"action": self.numeric["action"][torch.minimum(ahead, end - 1)], "action_is_pad": ahead >= end}
        for key, values in self.numeric.items():
            if key != "action" and key not in self.first_frames:  # those are read at the episode's start below
                batch[key] = values[frames]
        order = frames.numpy()
        for key, array in self.images.items():
            batch[key] = torch.from_numpy(np.ascontiguousarray(array[order])).float().div_(255.0)
        if self.first_frames:
            starts = self.episode_start[frames]
            for key, supervising in self.first_frames.items():
                batch[key] = self.numeric[key][starts]
                batch[f"{key}_is_pad"] = (frames - starts) >= supervising
        batch["task"] = [self.tasks[i] for i in self.task_index[frames].tolist()]
        return batch

    def median_images(self, *, count: int, seed: int) -> dict[str, torch.Tensor]:
        """Per camera, the per-pixel median of up to `count` sample frames drawn with `seed`, in [0, 1]: where the
        cameras are static, the scene without what moves between or within episodes."""
        rng = np.random.default_rng(seed)
        frames = self.frames.numpy()
        order = np.sort(rng.choice(frames, size=min(count, len(frames)), replace=False))
        return {key: torch.from_numpy(np.median(array[order], axis=0).astype(np.float32) / 255.0)
                for key, array in self.images.items()}


def load_chunk_samples(source: DatasetSource, *, features: Sequence[str], image_size: int, chunk: int,
                       episodes: Sequence[int], cache_root: Path, cache_id: str, cache_limit: int | None = None,
                       first_frames: dict[str, int] | None = None) -> ChunkSamples:
    """Samples of `episodes`; `features` are the numeric observation features and the action to read
    (`first_frames`: see ChunkSamples)."""
    camera_keys = list(source.camera_keys)
    numeric_keys = [key for key in features if key not in camera_keys]
    columns = ["index", "episode_index", "task_index", *numeric_keys]
    tables = [read_parquet(path, columns=columns) for path in sorted((source.root / "data").glob("*/*.parquet"))]
    values: dict[str, list[np.ndarray]] = {key: [] for key in columns}
    for table in tables:
        for key in columns:
            values[key].append(dense(table[key].to_numpy()))
    joined = {key: np.concatenate(parts) for key, parts in values.items()}
    if not np.array_equal(joined["index"], np.arange(len(joined["index"]))):
        order = np.argsort(joined["index"], kind="stable")
        joined = {key: value[order] for key, value in joined.items()}
    spans = {episode: (int(row["dataset_from_index"]), int(row["dataset_to_index"]))
             for episode, row in source.episodes.items()}
    episode_start = np.zeros(len(joined["index"]), dtype=np.int64)
    episode_end = np.zeros(len(joined["index"]), dtype=np.int64)
    for start, stop in spans.values():
        episode_start[start:stop], episode_end[start:stop] = start, stop
    images = {key: cached_frames(source, key, size=image_size, cache_root=cache_root, cache_id=cache_id,
                                 limit=cache_limit)
              for key in camera_keys if key in features}
    return ChunkSamples(
        numeric={key: torch.from_numpy(joined[key].astype(np.float32)) for key in numeric_keys},
        images=images, episode_end=torch.from_numpy(episode_end), episode_start=torch.from_numpy(episode_start),
        first_frames=dict(first_frames or {}),
        task_index=torch.from_numpy(joined["task_index"].astype(np.int64)), tasks=tuple(source.tasks),
        frames=torch.zeros(0, dtype=torch.int64), chunk=chunk, spans=spans).of_episodes(episodes)
