"""A stored version that starts an output whole and unchanged (the version an append adds to, the first input
of a merge, a metadata edit): its data files come out as stored, so they are linked without being read, and
its frames enter the global statistics through the summaries its writing left (`summary_cache`)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.frame_stats import FeatureSummary
from flywheel.algebra.source import SourceVersion


@dataclass(frozen=True)
class CarriedVersion:
    """The output's first `episodes` episodes: all of `source`'s, in its data files (output file i is files[i])."""

    source: SourceVersion
    episodes: int
    files: list[str]
    frames: int
    summaries: dict[str, FeatureSummary]
    file_rows: dict[str, int]  # the rows each of its data files holds, as its registration counted them

    def values(self, keys: list[str]) -> Iterator[dict[str, np.ndarray]]:
        """The version's values of some numeric features, each in its dtype: positions from its episode table
        (they grow with every append, so they are what most often needs them), the rest read together, a data
        file at a time."""
        features = self.source.info["features"]
        stored = []
        for key in keys:
            positional = self._positional(key)
            if positional is None:
                stored.append(key)
            else:
                yield {key: positional.astype(features[key]["dtype"], copy=False)}
        if stored:
            yield from self.source.file_values(self.files, stored)

    def _positional(self, key: str) -> np.ndarray | None:
        """A positional column as the version's episodes determine it; None for any other (or a task_index
        that episodes with several tasks leave to the rows)."""
        if key == "index":
            return np.arange(self.frames, dtype=np.int64)
        if key == "episode_index":
            return np.repeat(np.arange(self.episodes, dtype=np.int64), self._lengths)
        if key == "frame_index":
            return self._frame_index
        if key == "timestamp":  # as the writer renumbers them; a linked file's were checked equal to these
            return (self._frame_index / float(self.source.info["fps"])).astype(np.float32)
        if key == "task_index" and all(len(row["tasks"]) == 1 for row in self._rows):
            tasks = self.source.tasks
            return np.repeat(np.array([tasks.index(str(row["tasks"][0])) for row in self._rows], dtype=np.int64),
                             self._lengths)
        return None

    @cached_property
    def _rows(self) -> list[Any]:
        return [self.source.episodes[episode] for episode in range(self.episodes)]

    @cached_property
    def _lengths(self) -> np.ndarray:
        return np.array([int(row["length"]) for row in self._rows], dtype=np.int64)

    @cached_property
    def _frame_index(self) -> np.ndarray:
        starts = np.cumsum(self._lengths) - self._lengths
        return np.arange(int(self._lengths.sum()), dtype=np.int64) - np.repeat(starts, self._lengths)


def carried_version(picks: Sequence[Any], info: dict[str, Any], *, out_fps: float, frame_step: int,
                    output_path) -> CarriedVersion | None:
    """The stored version the picks start with, when they keep all of it as stored and its summaries are kept;
    `output_path(i)` names output data file i."""
    from flywheel.algebra.summary_cache import load_summaries

    source = picks[0].source if picks else None
    if not isinstance(source, SourceVersion) or frame_step != 1 or float(out_fps) != float(source.info["fps"]):
        return None
    if set(source.info["features"]) != set(source.version.summary.features):  # seen with fewer (a select)
        return None
    count = len(source.records)
    if len(picks) < count or any(p.source is not source or p.episode != k or not p.unchanged or p.restat
                                 for k, p in enumerate(picks[:count])):
        return None
    numeric = S.numeric_features(info["features"])
    if not set(numeric) <= set(source.stats_columns):  # every episode's statistics are carried as stored
        return None
    files = _data_files(source, count)
    if files is None or any(relative != output_path(i) for i, relative in enumerate(files)):
        return None
    if not all(_as_registered(source, relative) for relative in files):  # read, and named, as before
        return None
    summaries = load_summaries(source.store, source.version, numeric)
    if summaries is None:
        return None
    file_rows: dict[str, int] = {}
    for episode in range(count):
        relative = source.data_path(episode)
        file_rows[relative] = file_rows.get(relative, 0) + int(source.episodes[episode]["length"])
    return CarriedVersion(source=source, episodes=count, files=files, file_rows=file_rows,
                          frames=int(source.episodes[count - 1]["dataset_to_index"]), summaries=summaries)


def _as_registered(source: SourceVersion, relative: str) -> bool:
    """Whether the file is there at the size its registration recorded: a missing, truncated or replaced file
    is not linked into another version unread."""
    entry = source.files.get(relative)
    try:
        return entry is not None and (source.root / relative).stat().st_size == entry.size
    except OSError:
        return False


def _data_files(source: SourceVersion, count: int) -> list[str] | None:
    """The version's data files in episode order, if its episodes fill them one after another from frame 0."""
    files: list[str] = []
    next_index = 0
    for episode in range(count):
        row = source.episodes[episode]
        if int(row["dataset_from_index"]) != next_index:
            return None
        next_index = int(row["dataset_to_index"])
        relative = source.data_path(episode)
        if not files or files[-1] != relative:
            if relative in files:
                return None
            files.append(relative)
    return files


def carry_rows(carried: CarriedVersion, rows: list[dict[str, Any]], marks: list[bool]) -> None:
    """The carried episodes' positional columns as stored; every other column is carried from their rows."""
    for episode in range(carried.episodes):
        stored = carried.source.episodes[episode]
        rows[episode].update({name: int(stored[name]) for name in (
            "data/chunk_index", "data/file_index", "dataset_from_index", "dataset_to_index", "length")})
        marks[episode] = True
