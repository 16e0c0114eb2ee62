"""Writing the files of a LeRobot v3.0 dataset that are not video: data tables and the meta/ folder.

Shared by every path that builds a dataset itself (dataset operations, imports, rig sessions). Tables of
numeric columns go through HF datasets' parquet writer from whole arrays (`write_columns`), others through
pandas; LeRobot casts them to its features when it loads them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.frame_stats import FrameValues
from flywheel.errors import InvalidDatasetError
from flywheel.tables import collector_paused, dense


SOURCE_STAMPS = "meta/source_stamps"
BATCH_BYTES = 16 * 2**20  # rows `write_columns` converts at once, counted as float64


def fill_files(sizes: list[int], limit: float, *, joins: list[bool] | None = None) -> list[list[int]]:
    """Consecutive items (by position) grouped into files as LeRobot fills them: the next item starts a new
    file when it would take the file past `limit` bytes, or where `joins` says it may not share one."""
    files: list[list[int]] = []
    size = 0
    for position, bytes_ in enumerate(sizes):
        if not files or size + bytes_ > limit or (joins is not None and not joins[position]):
            files.append([])
            size = 0
        files[-1].append(position)
        size += bytes_
    return files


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
    """Write a frame LeRobot reads back (it casts to its features on load); n-d arrays become nested lists.

    Arrow-backed columns (see `tables.read_arrow_backed`) are never written as pandas' Arrow dtypes: pandas would
    record them in the file's pandas metadata, and cannot parse nested ones back, so any plain
    `pandas.read_parquet` of the file (LeRobot's `aggregate_datasets` does one) would fail. A frame of numeric
    Arrow-backed columns, and plain numeric ones beside them (what dataset operations pass through: the
    renumbered index columns of a merge or a session's registration), goes to `write_columns` as arrays of
    the stored types; others become plain numpy and object columns.
    """
    import pandas as pd

    if len(table) and all(isinstance(dtype, pd.ArrowDtype) or _plain_number(table[name])
                          for name, dtype in table.dtypes.items()):
        dense_columns = _dense_numeric(table)
        if dense_columns is not None:  # what dataset operations pass through: written from the arrays themselves
            write_columns(dense_columns, path, widen=False)
            return
    write_cells(table, path)


def write_cells(table, path: Path) -> None:
    """`write_table` through pandas, cell by cell: what any frame can take, and the types the other path keeps."""
    import pandas as pd

    with collector_paused():
        columns = {}
        for name in table.columns:
            column = table[name]
            if isinstance(column.dtype, pd.ArrowDtype):
                columns[name] = column.to_numpy()  # list cells become arrays at Arrow's speed, nested ones too
            elif column.dtype == object and len(column) and getattr(column.iloc[0], "ndim", 1) > 1:
                columns[name] = [nested_cell(value) for value in column]
            else:
                columns[name] = column
        # dictionary encoding first tries every column as a dictionary: most of the write time for float rows
        # (0.15 s instead of 0.03 s for 7 k rows of three 12 to 18 float vectors), for nothing, as they rarely repeat
        pd.DataFrame(columns).to_parquet(path, index=False, use_dictionary=False)


def _plain_number(column) -> bool:
    """A numpy column `write_columns` stores as pandas would: integers, booleans, floats without NaN (pandas
    stores a NaN as a null)."""
    kind = column.dtype.kind
    return kind in "biu" or (kind == "f" and not np.isnan(column.to_numpy()).any())


def _dense_numeric(table) -> dict[str, np.ndarray] | None:
    """Each Arrow-backed column as one array of its stored leaf type; None when one is not numeric or ragged."""
    from flywheel.tables import column_values

    columns = {}
    for name in table.columns:
        try:
            values = column_values(table[name])
        except ValueError:
            return None
        if values.dtype.kind not in "biuf":
            return None
        columns[name] = values
    return columns


def write_columns(columns: dict[str, np.ndarray], path: Path, *, widen: bool = True) -> None:
    """Write whole numeric columns (frames first) as `write_table` writes a frame of their cells, types included.

    Through HF datasets' parquet writer, which builds list columns from the arrays themselves: a rig episode's
    300 tactile grids (5 x 10 x 12 x 3) took 0.36 s as pandas object cells and take 0.05 s so. With `widen`,
    n-d cells are widened as `nested_cell` widens them, so the stored types and the rows' content hashes stay
    what a frame of array cells would give; without, the arrays' own types are stored (columns read back).
    A NaN is stored as that NaN (pandas stores a scalar column's NaN as a null).
    """
    from datasets.arrow_writer import ParquetWriter

    columns = {name: np.asarray(values) for name, values in columns.items()}
    rows = len(next(iter(columns.values()))) if columns else 0
    # Arrow's nested lists take several times the arrays' bytes while a batch is converted: a big table (an
    # import's taxel grids) goes in row groups of about BATCH_BYTES, a small one in one group as before
    row_bytes = sum(8 * int(np.prod(values.shape[1:], dtype=np.int64)) for values in columns.values())
    step = max(1, min(rows, BATCH_BYTES // max(row_bytes, 1)))
    with collector_paused(), ParquetWriter(path=str(path), writer_batch_size=step) as writer:
        for start in range(0, max(rows, 1), step):
            writer.write_batch({name: _widened(values[start:start + step]) if widen and values.ndim > 2
                                else values[start:start + step] for name, values in columns.items()})
        writer.finalize()


def nested_cell(value: np.ndarray) -> list:
    """An n-d array as parquet's nested lists, down to 1-D arrays (far fewer objects than `tolist()`'s scalars).

    The leaves are widened as `tolist()`'s Python numbers would be (float64, int64), so the stored types, and
    with them the content hashes of the rows, stay what they were.
    """
    return _down_to_rows(_widened(value))


def _widened(values: np.ndarray) -> np.ndarray:
    """Numbers as `tolist()`'s Python numbers are stored: floats as float64, integers as int64."""
    values = np.asarray(values)
    kind = values.dtype.kind
    return values.astype(np.float64 if kind == "f" else np.int64 if kind in "iu" else values.dtype, copy=False)


def _down_to_rows(value: np.ndarray) -> list:
    return list(value) if value.ndim == 2 else [_down_to_rows(part) for part in value]


def write_meta_files(root: Path, *, info: dict[str, Any], tasks: list[str], rows: list[dict[str, Any]],
                     numeric: FrameValues, fps: float) -> None:
    """meta/ from the episodes' LeRobot columns (`rows`, statistics included) and each numeric feature's values.

    `numeric` holds each numeric feature's values, in frame order, for the global statistics.
    """
    import pandas as pd

    video_stats = {key: [S.as_image_stats({s.split("/")[-1]: v for s, v in row.items() if s.startswith(f"stats/{key}/")})
                         for row in rows] for key in video_features(info)}
    known = None
    if len(rows) == 1:  # one episode (a rig session writes each as a dataset): its statistics are the dataset's
        known = {key: {s.rpartition("/")[2]: v for s, v in rows[0].items() if s.startswith(f"stats/{key}/")}
                 for key in numeric.keys()}
        if not all(known.values()):
            known = None
    write_episode_files(root, info=info, tasks=tasks, episodes=pd.DataFrame(_episode_columns(rows)), numeric=numeric,
                        video_stats=video_stats, fps=fps, numeric_stats=known)


def write_episode_files(root: Path, *, info: dict[str, Any], tasks: list[str], episodes, numeric: FrameValues,
                        video_stats: dict[str, list[dict[str, np.ndarray]]], fps: float,
                        numeric_stats: dict[str, dict[str, np.ndarray]] | None = None) -> None:
    """meta/episodes, tasks, stats (numeric from scratch, video pooled per episode) and info.

    `episodes` is the episodes table (pandas, one row per episode, LeRobot's columns); `video_stats` each video
    feature's per-episode statistics in LeRobot's (C, 1, 1) shapes; `numeric_stats`, when the caller already
    computed them over exactly these frames, the numeric features' global statistics.
    """
    import pandas as pd

    episodes["meta/episodes/chunk_index"] = 0
    episodes["meta/episodes/file_index"] = 0
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_table(episodes[episode_column_order(episodes.columns)], path)
    # LeRobot's write_tasks, write_stats and write_info do just this, but importing their module costs 4 s
    # (torch, torchvision, HF datasets: see flywheel.lerobot_stats)
    pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")).to_parquet(
        root / "meta" / "tasks.parquet")
    global_stats = dict(numeric_stats) if numeric_stats is not None else numeric.statistics()
    global_stats.update({key: S.pooled(stats) for key, stats in video_stats.items()})
    write_json(S.to_jsonable(global_stats), root / "meta" / "stats.json")
    total_frames = int(np.asarray(episodes["length"]).sum())
    info.update({"fps": fps, "total_episodes": len(episodes), "total_frames": total_frames,
                 "total_tasks": len(tasks), "splits": {"train": f"0:{len(episodes)}"}})
    write_json(info, root / "meta" / "info.json")


def write_json(data: dict[str, Any], path: Path) -> None:
    """As LeRobot writes its metadata: four-space indents, non-ASCII kept as is (here always as UTF-8)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as stream:
        json.dump(data, stream, indent=4, ensure_ascii=False)


CAMERA_DTYPES = ("video", "image")  # a camera as video files, or as encoded images in the data files
LEROBOT_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")  # in every dataset, LeRobot's own


def video_features(info: dict[str, Any]) -> list[str]:
    return [key for key, feature in info["features"].items() if feature["dtype"] == "video"]


def image_features(info: dict[str, Any]) -> list[str]:
    """Cameras stored as encoded images in the data files (`use_videos=False`) rather than as video."""
    return [key for key, feature in info["features"].items() if feature["dtype"] == "image"]


def encoded_images(column, *, label: str, key: str) -> list[bytes]:
    """The encoded bytes of an image feature's cells (`{"bytes": ..., "path": ...}`), as its data file holds them."""
    import pandas as pd

    if isinstance(column.dtype, pd.ArrowDtype):
        found = column.struct.field("bytes").tolist()
    else:
        found = [cell.get("bytes") if isinstance(cell, dict) else None for cell in column.tolist()]
    if any(not isinstance(cell, bytes) for cell in found):
        raise InvalidDatasetError(f"{label}: {key} holds images by path rather than embedded in its data files; "
                                  "re-save the dataset with LeRobot (it embeds them) and add it again")
    return found


def episode_column_order(names) -> list[str]:
    """LeRobot's leading episode columns, then the rest by name."""
    first = ["episode_index", "tasks", "length"]
    return first + sorted(set(names) - set(first))


def _episode_columns(rows: list[dict[str, Any]]) -> dict[str, list[Any]]:
    names = episode_column_order({k for row in rows for k in row})
    return {name: [episode_cell(name, row[name]) for row in rows] for name in names}


def episode_cell(name: str, value: Any) -> Any:
    """Statistics in one dtype per column (carried and recomputed ones differ in precision)."""
    if name.startswith("stats/"):
        dtype = np.int64 if name.endswith("/count") else np.float64
        array = np.asarray(value)
        return (dense(array) if array.dtype == object else array).astype(dtype, copy=False)
    return dense(value) if isinstance(value, np.ndarray) else value
