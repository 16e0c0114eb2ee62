"""A dataset's global statistics of numeric features over every frame, in bounded memory.

LeRobot computes them over all frames in one pass (`get_feature_stats` on one array): min, max, mean, std
and quantiles read from 5000-bin histograms between the frames' min and max. A month of taxel grids does
not fit in memory, so past a budget the values go to a scratch file per feature, and the statistics come
from two passes over it: the first finds each channel's min and max and float64 sums, the second fills the
histograms over the very bins one pass would have used. Min, max, count and every histogram count are
then one pass's exactly (quantiles with them); mean and std agree to float precision.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flywheel.algebra import stats as S
from flywheel.lerobot_stats import compute_stats

MEMORY_BUDGET_BYTES = 256 * 2**20  # values held before they go to disk (all features together)
CHUNK_BYTES = 32 * 2**20  # what one step of a pass over a scratch file reads


@dataclass
class _Spilled:
    path: Path
    dtype: np.dtype
    frame_shape: tuple[int, ...]

    def frames(self) -> np.ndarray:
        values = np.memmap(self.path, dtype=self.dtype, mode="r")
        return values.reshape(-1, *self.frame_shape)


class FrameValues:
    """Each numeric feature's values, frame by frame in dataset order, for `statistics()`; `scratch` is the
    folder under which values past the memory budget are spilled (removed by `close`)."""

    def __init__(self, scratch: Path, *, budget_bytes: int | None = None, chunk_bytes: int | None = None) -> None:
        self._scratch_parent = scratch
        self._budget = MEMORY_BUDGET_BYTES if budget_bytes is None else budget_bytes
        self._chunk_bytes = CHUNK_BYTES if chunk_bytes is None else chunk_bytes
        self._held: dict[str, list[np.ndarray]] = {}
        self._held_bytes = 0
        self._spilled: dict[str, _Spilled] = {}
        self._folder: Path | None = None

    def add(self, key: str, values: np.ndarray) -> None:
        """The next frames of feature `key` (frames first)."""
        values = np.asarray(values)
        if self._folder is None:
            self._held.setdefault(key, []).append(values)
            self._held_bytes += values.nbytes
            if self._held_bytes > self._budget:
                self._spill_held()
            return
        self._append(key, values)

    def statistics(self) -> dict[str, dict[str, np.ndarray]]:
        """LeRobot's statistics of each feature over all its frames."""
        found = {key: S.numeric_stats(np.concatenate(parts)) for key, parts in self._held.items()}
        found.update({key: _two_pass_stats(spilled, self._chunk_bytes) for key, spilled in self._spilled.items()})
        return found

    def keys(self) -> list[str]:
        return [*self._held, *(key for key in self._spilled if key not in self._held)]

    @property
    def spilled(self) -> bool:
        return self._folder is not None

    def close(self) -> None:
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)

    def __enter__(self) -> FrameValues:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _spill_held(self) -> None:
        self._scratch_parent.mkdir(parents=True, exist_ok=True)
        self._folder = Path(tempfile.mkdtemp(prefix=".frame-values-", dir=self._scratch_parent))
        held, self._held, self._held_bytes = self._held, {}, 0
        for key, parts in held.items():
            for values in parts:
                self._append(key, values)

    def _append(self, key: str, values: np.ndarray) -> None:
        spilled = self._spilled.get(key)
        if spilled is None:
            spilled = self._spilled[key] = _Spilled(self._folder / f"{len(self._spilled):04d}.values", values.dtype,
                                                    values.shape[1:])
        if values.shape[1:] != spilled.frame_shape or not np.can_cast(values.dtype, spilled.dtype, "same_kind"):
            raise ValueError(f"{key}: frames of {values.dtype} {values.shape[1:]} after {spilled.dtype} "
                             f"{spilled.frame_shape}")
        values = values.astype(spilled.dtype, copy=False)
        with open(spilled.path, "ab") as stream:
            np.ascontiguousarray(values).tofile(stream)


def _two_pass_stats(spilled: _Spilled, chunk_bytes: int) -> dict[str, np.ndarray]:
    """`numeric_stats` of the whole file's frames, read a chunk at a time."""
    frames = spilled.frames()
    rows_per_frame = int(np.prod(frames.shape[1:-1])) if frames.ndim > 2 else 1
    if len(frames) < 2:  # LeRobot reduces a single frame its own way
        return S.numeric_stats(np.array(frames))
    channels = frames.shape[-1] if frames.ndim > 1 else 1
    step = max(1, chunk_bytes // max(1, frames[0].nbytes))
    chunks = [slice(start, start + step) for start in range(0, len(frames), step)]

    def rows(chunk: slice) -> np.ndarray:
        return np.asarray(frames[chunk]).reshape(-1, channels)

    low = high = None
    total = np.zeros(channels)
    squares = np.zeros(channels)
    for chunk in chunks:
        part = rows(chunk)
        low = part.min(axis=0) if low is None else np.minimum(low, part.min(axis=0))
        high = part.max(axis=0) if high is None else np.maximum(high, part.max(axis=0))
        wide = part.astype(np.float64)
        total += wide.sum(axis=0)
        squares += (wide * wide).sum(axis=0)
    module = compute_stats()
    tracker = module.RunningQuantileStats()
    bins = tracker._num_quantile_bins
    # the edges one pass computes from the same min and max, in the same dtype
    edges = [np.linspace(low[i] - 1e-10, high[i] + 1e-10, bins + 1) for i in range(channels)]
    histograms = [np.zeros(bins) for _ in range(channels)]
    for chunk in chunks:
        part = rows(chunk)
        for i in range(channels):
            histograms[i] += np.histogram(part[:, i], bins=edges[i])[0]
    count = len(frames) * rows_per_frame
    tracker._count = count
    tracker._mean = total / count
    tracker._mean_of_squares = squares / count
    tracker._min, tracker._max = low, high
    tracker._bin_edges, tracker._histograms = edges, histograms
    stats = tracker.get_statistics()
    stats["count"] = np.array([len(frames)])
    return module._reshape_stats_by_axis(stats, 0, frames.ndim == 1, frames.shape)
