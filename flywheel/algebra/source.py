"""A stored version opened for reading by dataset operations: its info, episodes, tasks and manifest."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.store.manifest import FileEntry
from flywheel.store.records import EpisodeRecord, Version
from flywheel.store.store import Store


class DatasetSource:
    """One input of an operation, read lazily so that metadata-only work stays cheap.

    Subclasses say where the dataset lives (`root`), what its episodes are (`records`), which of its
    files are already in the object store (`files`) and how to name it in messages (`label`).
    """

    root: Path
    label: str
    records: dict[int, EpisodeRecord]
    files: dict[str, FileEntry]

    @cached_property
    def info(self) -> dict[str, Any]:
        return json.loads((self.root / "meta" / "info.json").read_text(encoding="utf-8"))

    @cached_property
    def episode_table(self):
        """LeRobot's episode rows, statistics columns included, Arrow-backed, in episode order (row i is episode i's
        position in `episode_positions`)."""
        import pandas as pd

        from flywheel.tables import read_arrow_backed

        frames = [read_arrow_backed(path) for path in sorted((self.root / "meta" / "episodes").glob("*/*.parquet"))]
        table = pd.concat(frames, ignore_index=True) if len(frames) != 1 else frames[0]
        return table.sort_values("episode_index", kind="stable").reset_index(drop=True)

    @cached_property
    def episode_positions(self) -> dict[int, int]:
        return {int(episode): position for position, episode in enumerate(self.episode_table["episode_index"].to_numpy())}

    @cached_property
    def episodes(self) -> dict[int, dict[str, Any]]:
        """LeRobot's episode rows without their statistics columns, by episode index."""
        table = self.episode_table
        rows = table[[c for c in table.columns if not c.startswith("stats/")]].to_dict("records")
        return {int(row["episode_index"]): row for row in rows}

    @cached_property
    def tasks(self) -> list[str]:
        from flywheel.tables import read_parquet

        frame = read_parquet(self.root / "meta" / "tasks.parquet")
        return [str(task) for task in frame.sort_values("task_index").index]

    @property
    def video_keys(self) -> list[str]:
        return [key for key, f in self.info["features"].items() if f["dtype"] == "video"]

    @property
    def camera_keys(self) -> list[str]:
        """Every camera, stored as video or as images in the data files."""
        from flywheel.dataset_files import CAMERA_DTYPES

        return [key for key, f in self.info["features"].items() if f["dtype"] in CAMERA_DTYPES]

    def data_path(self, episode: int) -> str:
        row = self.episodes[episode]
        return self.info["data_path"].format(chunk_index=int(row["data/chunk_index"]), file_index=int(row["data/file_index"]))

    def video_path(self, key: str, episode: int) -> str:
        row = self.episodes[episode]
        return self.info["video_path"].format(
            video_key=key, chunk_index=int(row[f"videos/{key}/chunk_index"]), file_index=int(row[f"videos/{key}/file_index"])
        )

    def video_file_episodes(self, key: str) -> dict[str, set[int]]:
        """Each video file of camera `key` and the episodes it holds (found once: a month of sessions holds
        thousands of episodes in hundreds of files)."""
        if key not in self._video_files:
            found: dict[str, set[int]] = {}
            for episode in self.episodes:
                found.setdefault(self.video_path(key, episode), set()).add(episode)
            self._video_files[key] = found
        return self._video_files[key]

    def video_span(self, key: str, episode: int) -> tuple[float, float]:
        row = self.episodes[episode]
        return float(row[f"videos/{key}/from_timestamp"]), float(row[f"videos/{key}/to_timestamp"])

    def column_values(self, column: str):
        """One episode column (e.g. `stats/action/mean`) as a dense array in `episode_table` order; None if absent."""
        if column not in self._column_cache:
            from flywheel.tables import column_values

            table = self.episode_table
            self._column_cache[column] = column_values(table[column]) if column in table.columns else None
        return self._column_cache[column]

    def file_values(self, relatives: Iterable[str], keys: list[str]) -> Iterator[dict[str, np.ndarray]]:
        """The values of numeric features `keys` in these data files, a file at a time, each in its dtype."""
        from flywheel.tables import column_values, read_arrow_backed

        features = self.info["features"]
        for relative in relatives:
            table = read_arrow_backed(self.root / relative, columns=keys)
            yield {key: column_values(table[key]).astype(features[key]["dtype"], copy=False) for key in keys}

    @cached_property
    def stats_columns(self) -> dict[str, dict[str, str]]:
        """The stored per-episode statistics columns, as {feature: {stat: column}}."""
        found: dict[str, dict[str, str]] = {}
        for column in self.episode_table.columns:
            if column.startswith("stats/"):
                feature, _, stat = column[len("stats/"):].rpartition("/")
                found.setdefault(feature, {})[stat] = column
        return found

    @cached_property
    def _column_cache(self) -> dict[str, Any]:
        return {}

    @cached_property
    def _video_files(self) -> dict[str, dict[str, set[int]]]:
        return {}


@dataclass
class SourceVersion(DatasetSource):
    """A registered version."""

    store: Store
    version: Version

    @cached_property
    def root(self) -> Path:  # asked for every file an operation links (thousands in a long-grown version)
        return self.store.path(self.version)

    @property
    def label(self) -> str:
        return str(self.version.key)

    @cached_property
    def tasks(self) -> list[str]:
        return list(self.version.summary.tasks)

    @cached_property
    def records(self) -> dict[int, EpisodeRecord]:
        return {record.index: record for record in self.store.catalog.episodes(self.version.key)}

    @cached_property
    def files(self) -> dict[str, FileEntry]:
        return {entry.path: entry for entry in self.store.catalog.files(self.version.key)}


@dataclass
class FolderSource(DatasetSource):
    """A complete dataset folder not (yet) registered, e.g. freshly imported episodes in a staging area."""

    root: Path
    label: str
    records: dict[int, EpisodeRecord]
    files: dict[str, FileEntry] = field(default_factory=dict)
