"""A dataset's global statistics of numeric features over every frame, in bounded memory.

LeRobot computes them over all frames in one pass (`get_feature_stats` on one array): min, max, mean, std
and quantiles read from 5000-bin histograms between the frames' min and max. A month of taxel grids does
not fit in memory, so past a budget the values go to a scratch file per feature, and the statistics come
from two passes over it: the first finds each channel's min and max and float64 sums, the second fills the
histograms over the very bins one pass would have used. Min, max, count and every histogram count are
then one pass's exactly (quantiles with them). Mean and std come from float64 sums on every path
(`stats.mean_and_std`), not from one pass's float32 ones, which lose a near-constant channel's std.

Each feature's statistics also leave a `FeatureSummary`: where that pass ends (counts, float64 sums, min, max,
histograms). An append keeps the version appended to as it is, so its summary (kept in the store's cache,
`summary_cache`) stands for its frames: the new frames are binned into its histograms, and the version is
not read again. That is exact while the new frames lie within its min and max, which are then the result's,
and with them every histogram edge; otherwise the version's values of that feature are read after all.
"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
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


@dataclass(frozen=True)
class FeatureSummary:
    """The state LeRobot's one pass (`RunningQuantileStats`) ends in over a feature's frames, per channel."""

    frames: int
    frame_shape: tuple[int, ...]
    dtype: str
    rows: int  # values per channel: frames times the cells of a frame
    mean: np.ndarray  # float64
    mean_of_squares: np.ndarray  # float64
    low: np.ndarray  # in the values' dtype, as the histogram edges are computed from them
    high: np.ndarray
    histograms: np.ndarray  # (channels, bins)

    def statistics(self) -> dict[str, np.ndarray]:
        """LeRobot's statistics of the frames summarised."""
        module = compute_stats()
        tracker = module.RunningQuantileStats()
        tracker._count = self.rows
        tracker._mean, tracker._mean_of_squares = self.mean.copy(), self.mean_of_squares.copy()
        tracker._min, tracker._max = self.low.copy(), self.high.copy()
        tracker._bin_edges = _edges(self.low, self.high, len(self.histograms[0]))
        tracker._histograms = [row.copy() for row in self.histograms]
        stats = tracker.get_statistics()
        stats["mean"], stats["std"] = S.mean_and_std(self.mean, self.mean_of_squares, low=self.low, high=self.high)
        stats["count"] = np.array([self.frames])
        return module._reshape_stats_by_axis(stats, 0, not self.frame_shape, (self.frames, *self.frame_shape))

    def extended(self, values: np.ndarray) -> FeatureSummary | None:
        """The summary of these frames followed by `values`; None unless `values` lie within its min and max."""
        values = np.asarray(values)
        if values.shape[1:] != self.frame_shape or values.dtype != np.dtype(self.dtype):
            return None
        if not len(values):
            return self
        channels = values.reshape(-1, len(self.low))
        low, high = channels.min(axis=0), channels.max(axis=0)
        if not (np.all(low >= self.low) and np.all(high <= self.high)):  # NaN fails here too
            return None
        histograms = self.histograms.copy()
        with _bool_histograms_quiet():
            for i, edges in enumerate(_edges(self.low, self.high, histograms.shape[1])):
                histograms[i] += np.histogram(channels[:, i], bins=edges)[0]
        mean, mean_of_squares = S.channel_moments(channels, step=_rows_per_chunk(channels.shape[1]))
        added, rows = len(channels), self.rows + len(channels)
        return dataclasses.replace(
            self, frames=self.frames + len(values), rows=rows, histograms=histograms,
            mean=(self.mean * self.rows + mean * added) / rows,
            mean_of_squares=(self.mean_of_squares * self.rows + mean_of_squares * added) / rows)


def _edges(low: np.ndarray, high: np.ndarray, bins: int) -> list[np.ndarray]:
    """The histogram edges one pass computes from a channel's min and max, in their dtype."""
    return [np.linspace(low[i] - 1e-10, high[i] + 1e-10, bins + 1) for i in range(len(low))]


@contextlib.contextmanager
def _bool_histograms_quiet() -> Iterator[None]:
    """numpy's histogram of a bool feature (next.done) warns on every call."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
        yield


BaseValues = Callable[[list[str]], Iterable[Mapping[str, np.ndarray]]]


class FrameValues:
    """Each numeric feature's values, frame by frame in dataset order, for `statistics()`; `scratch` is the
    folder under which values past the memory budget are spilled (removed by `close`).

    With `base`, the values added follow frames summarised there (a version appended to, not read);
    `base_values(keys)` reads those frames' values of the features the summaries cannot be extended with,
    all in one pass (a part at a time: each part maps some of the keys to their next values).
    `statistics()` leaves each feature's summary in `summaries`.
    """

    def __init__(self, scratch: Path, *, budget_bytes: int | None = None, chunk_bytes: int | None = None,
                 base: Mapping[str, FeatureSummary] | None = None, base_values: BaseValues | None = None) -> None:
        self._scratch_parent = scratch
        self._budget = MEMORY_BUDGET_BYTES if budget_bytes is None else budget_bytes
        self._chunk_bytes = CHUNK_BYTES if chunk_bytes is None else chunk_bytes
        self._held: dict[str, list[np.ndarray]] = {}
        self._held_bytes = 0
        self._spilled: dict[str, _Spilled] = {}
        self._folder: Path | None = None
        self._base = dict(base or {})
        self._base_values = base_values
        self.summaries: dict[str, FeatureSummary] = {}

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
        found: dict[str, tuple[dict[str, np.ndarray], FeatureSummary | None]] = {}
        read_again = []
        for key in self.keys():
            if key in self._base:
                summary = self._extend_base(key)
                if summary is None:
                    read_again.append(key)
                    continue
                found[key] = summary.statistics(), summary
            elif key in self._spilled:
                found[key] = _two_pass_stats(self._spilled[key], self._chunk_bytes)
            else:
                found[key] = _one_pass_stats(np.concatenate(self._held[key]))
        if read_again:
            found.update(self._with_base_values(read_again))
        self.summaries.update({key: summary for key, (_, summary) in found.items() if summary is not None})
        return {key: found[key][0] for key in self.keys()}

    def keys(self) -> list[str]:
        keys = [*self._base, *self._held]
        return list(dict.fromkeys([*keys, *self._spilled]))

    def _added(self, key: str) -> Iterable[np.ndarray]:
        """The values added of one feature, a part or a chunk at a time."""
        if key in self._spilled:
            frames = self._spilled[key].frames()
            step = max(1, self._chunk_bytes // max(1, frames[0].nbytes)) if len(frames) else 1
            return (np.asarray(frames[start:start + step]) for start in range(0, len(frames), step))
        parts = self._held.get(key, [])
        return iter([np.concatenate(parts)] if len(parts) > 1 else parts)  # one histogram pass, not one per part

    def _extend_base(self, key: str) -> FeatureSummary | None:
        summary = self._base[key]
        for values in self._added(key):
            summary = summary.extended(values)
            if summary is None:
                return None
        return summary

    def _with_base_values(self, keys: list[str]) -> dict[str, tuple[dict[str, np.ndarray], FeatureSummary | None]]:
        """The statistics of `keys` over the base's values, read again in one pass, and the values added."""
        if self._base_values is None:
            raise ValueError(f"{', '.join(keys)}: the frames summarised cannot be read again")
        with FrameValues(self._scratch_parent, budget_bytes=self._budget, chunk_bytes=self._chunk_bytes) as again:
            for part in self._base_values(keys):
                for key, values in part.items():
                    again.add(key, values)
            for key in keys:
                for values in self._added(key):
                    again.add(key, values)
            stats = again.statistics()
            return {key: (stats[key], again.summaries.get(key)) for key in keys}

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


def _one_pass_stats(values: np.ndarray) -> tuple[dict[str, np.ndarray], FeatureSummary | None]:
    """`numeric_stats` of the frames, as LeRobot's `get_feature_stats` computes them, and where its pass ended."""
    if len(values) < 2:  # LeRobot reduces a single frame its own way
        return S.numeric_stats(values), None
    module = compute_stats()
    tracker = module.RunningQuantileStats()
    with _bool_histograms_quiet():
        tracker.update(values.reshape(-1, 1) if values.ndim == 1 else values)
    summary = _summary(tracker, values)
    stats = tracker.get_statistics()
    stats["mean"], stats["std"] = S.mean_and_std(summary.mean, summary.mean_of_squares, low=summary.low, high=summary.high)
    stats["count"] = np.array([len(values)])
    return module._reshape_stats_by_axis(stats, 0, values.ndim == 1, values.shape), summary


def _summary(tracker, values: np.ndarray, moments: tuple[np.ndarray, np.ndarray] | None = None) -> FeatureSummary:
    """Where `tracker`'s pass over `values` ended; its sums in float64 (`moments`, or summed here), because
    one pass accumulates float32 data in float32 and an append would carry that error on."""
    channels = len(tracker._min)
    mean, mean_of_squares = moments if moments is not None else S.channel_moments(
        values.reshape(-1, channels), step=_rows_per_chunk(channels))
    return FeatureSummary(
        frames=len(values), frame_shape=tuple(values.shape[1:]), dtype=values.dtype.str, rows=int(tracker._count),
        mean=mean, mean_of_squares=mean_of_squares, low=np.asarray(tracker._min), high=np.asarray(tracker._max),
        histograms=np.array(tracker._histograms, dtype=np.float64))


def _rows_per_chunk(channels: int) -> int:
    """Rows widened to float64 at a time: a chunk's worth, not a second copy of the whole feature."""
    return max(1, CHUNK_BYTES // (8 * channels))


def _two_pass_stats(spilled: _Spilled, chunk_bytes: int) -> tuple[dict[str, np.ndarray], FeatureSummary | None]:
    """`numeric_stats` of the whole file's frames, read a chunk at a time, and the summary."""
    frames = spilled.frames()
    rows_per_frame = int(np.prod(frames.shape[1:-1])) if frames.ndim > 2 else 1
    if len(frames) < 2:  # LeRobot reduces a single frame its own way
        return S.numeric_stats(np.array(frames)), None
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
    edges = _edges(low, high, bins)
    histograms = [np.zeros(bins) for _ in range(channels)]
    for chunk in chunks:
        part = rows(chunk)
        with _bool_histograms_quiet():
            for i in range(channels):
                histograms[i] += np.histogram(part[:, i], bins=edges[i])[0]
    count = len(frames) * rows_per_frame
    tracker._count = count
    tracker._mean = total / count
    tracker._mean_of_squares = squares / count
    tracker._min, tracker._max = low, high
    tracker._bin_edges, tracker._histograms = edges, histograms
    stats = tracker.get_statistics()
    stats["mean"], stats["std"] = S.mean_and_std(tracker._mean, tracker._mean_of_squares, low=low, high=high)
    stats["count"] = np.array([len(frames)])
    summary = _summary(tracker, frames, moments=(tracker._mean, tracker._mean_of_squares))
    return module._reshape_stats_by_axis(stats, 0, frames.ndim == 1, frames.shape), summary
