"""Data rows against the episode table and the tasks, where LeRobot's loader trusts them without looking.

LeRobotDataset finds an episode's frames by `dataset_from_index`/`dataset_to_index`, its video by the
episode row, and a frame's task by `task_index` into meta/tasks.parquet; nothing checks that a data file's
`episode_index`, `index`, `frame_index` and `task_index` columns agree with those. A dataset whose tables
disagree (a merge that did not renumber a column, a task_index left pointing into another dataset's task
table) loads and trains on the wrong frames or instructions. Run on every data row `inspect_dataset` reads
(a folder added, a recording imported), a disagreement is one line naming the file, episode and column.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError

ADVICE = "its data files and meta/ disagree; rebuild it from its source"


class EpisodeRows:
    """What the episode table and the tasks say each data file holds; `check` holds rows to it."""

    def __init__(self, episodes: Sequence[Mapping[str, Any]], tasks: Sequence[str], *,
                 data_file: Callable[[Mapping[str, Any]], str], show: Callable[[str], str]) -> None:
        self.episodes = {int(e["episode_index"]): e for e in episodes}
        self.file_of = {index: data_file(e) for index, e in self.episodes.items()}
        self.tasks = list(tasks)
        self.show = show

    def check(self, relative: str, rows: Mapping[str, np.ndarray]) -> None:
        """Every episode whose rows `rows` (whole episodes of data file `relative`) hold."""
        codes = np.asarray(rows["episode_index"])
        order = np.argsort(codes, kind="stable")  # each episode's rows in file order
        found, starts = np.unique(codes[order], return_index=True)
        ends = [*starts[1:].tolist(), len(order)]
        columns = {name: np.asarray(rows[name]) for name in ("index", "frame_index", "task_index") if name in rows}
        for episode, start, end in zip(found.tolist(), starts.tolist(), ends):
            self._check_episode(relative, int(episode), order[start:end], columns)

    def _check_episode(self, relative: str, episode: int, positions: np.ndarray,
                       columns: Mapping[str, np.ndarray]) -> None:
        where = f"{self.show(relative)}: episode {episode}"
        row = self.episodes.get(episode)
        if row is None or self.file_of[episode] != relative:
            placed = f"in {self.show(self.file_of[episode])}" if row is not None else "nowhere"
            raise InvalidDatasetError(f"{where} has rows here, but meta/episodes places it {placed}; {ADVICE}")
        length, first = int(row["length"]), int(row["dataset_from_index"])
        if len(positions) != length:
            raise InvalidDatasetError(f"{where} has {len(positions)} rows, meta/episodes says length {length}; {ADVICE}")
        for name, expected in (("index", np.arange(first, first + length)), ("frame_index", np.arange(length))):
            if name in columns and not np.array_equal(columns[name][positions], expected):
                at = int(np.flatnonzero(columns[name][positions] != expected)[0])
                raise InvalidDatasetError(f"{where}: column {name} is {int(columns[name][positions][at])} at its frame "
                                          f"{at}, not {int(expected[at])} (meta/episodes: dataset_from_index {first}); "
                                          f"{ADVICE}")
        if "task_index" in columns:
            self._check_tasks(where, episode, columns["task_index"][positions])

    def _check_tasks(self, where: str, episode: int, task_index: np.ndarray) -> None:
        used = sorted(set(task_index.tolist()))
        unknown = [t for t in used if not 0 <= t < len(self.tasks)]
        if unknown:
            raise InvalidDatasetError(f"{where}: task_index {unknown[0]} is not in meta/tasks.parquet (it holds "
                                      f"{len(self.tasks)} tasks); {ADVICE}")
        named = {self.tasks[t] for t in used}
        listed = {str(t) for t in self.episodes[episode]["tasks"]}
        if named != listed:
            raise InvalidDatasetError(f"{where}: its rows' task_index names {sorted(named)}, meta/episodes lists "
                                      f"{sorted(listed)} (a task_index left pointing into another task table?); "
                                      f"{ADVICE}")
