"""Writing the files of a LeRobot v3.0 dataset that are not video: data tables and the meta/ folder.

Shared by every path that builds a dataset itself (dataset operations, imports). Tables go through
pandas, as LeRobot's own writers do; LeRobot casts them to its features when it loads them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flywheel.algebra import stats as S
from flywheel.tables import collector_paused, dense


SOURCE_STAMPS = "meta/source_stamps"


def source_stamps_path(data_path: str) -> str:
    """Where the original sample times of a data file's frames live (imports): outside `data/`, which LeRobot loads.

    Same chunk/file layout as the data file, one row per frame in the same order: `index` and one int64 column
    of nanoseconds per mapped source (see `flywheel.importers.run.source_stamp_columns`).
    """
    return data_path.replace("data/", f"{SOURCE_STAMPS}/", 1)


def stored_columns(info) -> list[str]:
    """Data-file columns in LeRobot's order (video frames live in the video files)."""
    return [key for key, feature in info["features"].items() if feature["dtype"] != "video"]


def write_table(table, path: Path) -> None:
    """Write a frame LeRobot reads back (it casts to its features on load); n-d arrays become nested lists."""
    with collector_paused():
        for name in table.columns:
            column = table[name]
            if column.dtype == object and len(column) and getattr(column.iloc[0], "ndim", 1) > 1:
                table[name] = [nested_cell(value) for value in column]
        table.to_parquet(path, index=False)


def nested_cell(value: np.ndarray) -> list:
    """An n-d array as parquet's nested lists, down to 1-D arrays (far fewer objects than `tolist()`'s scalars).

    The leaves are widened as `tolist()`'s Python numbers would be (float64, int64), so the stored types, and
    with them the content hashes of the rows, stay what they were.
    """
    kind = value.dtype.kind
    wide = value.astype(np.float64 if kind == "f" else np.int64 if kind in "iu" else value.dtype, copy=False)
    return _down_to_rows(wide)


def _down_to_rows(value: np.ndarray) -> list:
    return list(value) if value.ndim == 2 else [_down_to_rows(part) for part in value]


def write_meta_files(root: Path, *, info: dict[str, Any], tasks: list[str], rows: list[dict[str, Any]],
                     numeric: dict[str, list[np.ndarray]], fps: float) -> None:
    """meta/episodes, tasks, stats (numeric from scratch, video pooled per episode) and info.

    `rows` are the episodes' LeRobot columns (statistics included); `numeric` holds each numeric
    feature's values, in frame order, for the global statistics.
    """
    import pandas as pd
    from lerobot.datasets.utils import write_info, write_stats, write_tasks

    for row in rows:
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_table(pd.DataFrame(_episode_columns(rows)), path)
    write_tasks(pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")), root)
    global_stats = {key: S.numeric_stats(np.concatenate(parts)) for key, parts in numeric.items()}
    for key in (k for k, f in info["features"].items() if f["dtype"] == "video"):
        global_stats[key] = S.pooled([S.as_image_stats({s.split("/")[-1]: v for s, v in row.items()
                                                        if s.startswith(f"stats/{key}/")}) for row in rows])
    write_stats(global_stats, root)
    info.update({"fps": fps, "total_episodes": len(rows), "total_frames": sum(r["length"] for r in rows),
                 "total_tasks": len(tasks), "splits": {"train": f"0:{len(rows)}"}})
    write_info(info, root)


def _episode_columns(rows: list[dict[str, Any]]) -> dict[str, list[Any]]:
    order = ["episode_index", "tasks", "length"]
    names = order + sorted({k for row in rows for k in row} - set(order))
    return {name: [_cell(name, row[name]) for row in rows] for name in names}


def _cell(name: str, value: Any) -> Any:
    """Statistics in one dtype per column (carried and recomputed ones differ in precision)."""
    if name.startswith("stats/"):
        dtype = np.int64 if name.endswith("/count") else np.float64
        array = np.asarray(value)
        return (dense(array) if array.dtype == object else array).astype(dtype, copy=False)
    return dense(value) if isinstance(value, np.ndarray) else value
