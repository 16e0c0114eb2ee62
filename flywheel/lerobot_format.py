"""Checking that a folder is a complete LeRobot v3.0 dataset, and summarising it for the catalog.

LeRobot (and through it pandas and PyAV) is imported inside the functions: commands that only read
the catalog never pay for it.
"""

from __future__ import annotations

import bisect
import hashlib
import json
from collections import defaultdict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.episode_meta import default_metadata, read_metadata
from flywheel.errors import InvalidDatasetError
from flywheel.row_checks import EpisodeRows
from flywheel.store.records import DatasetSummary, EpisodeRecord, FeatureInfo
from flywheel.tables import UnreadableTable, column_values, dense, read_arrow_backed, read_parquet

SUPPORTED_CODEBASE_VERSIONS = ("v3.0",)
INFO = "meta/info.json"
TASKS = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
REQUIRED_INFO_FIELDS = ("fps", "features", "total_episodes", "total_frames", "data_path")
POSITIONAL_COLUMNS = {"index", "episode_index", "task_index"}
_TIME_EPSILON = 1e-4
HASH_READ_BYTES = 48 * 2**20  # of a data file read at once to hash its rows
# a stream may end up to one frame short of the last timestamp it holds
_DURATION_SLACK_FRAMES = 1.5


class _Paths:
    """Names files for messages as the user knows them, even while checking a staged copy."""

    def __init__(self, root: Path, shown_as: Path | None) -> None:
        self.root = root
        self.shown = shown_as or root

    def show(self, relative: str) -> str:
        return str(self.shown / relative)

    def reason(self, error: BaseException | str) -> str:
        """The first line of a reader's error, naming the user's path where it names the staged copy."""
        return _first_line(error).replace(str(self.root), str(self.shown))


def read_info(root: Path, *, shown_as: Path | None = None) -> dict[str, Any]:
    """Load and sanity-check `meta/info.json`; cheap, so `add` runs it before copying anything."""
    paths = _Paths(root, shown_as)
    info_path = root / INFO
    recording = root.suffix in (".mcap", ".bag") or (root / "metadata.yaml").is_file()  # a ROS 2 bag folder
    hint = "; robot recordings become datasets with `flywheel import`" if recording else ""
    if not root.is_dir():
        raise InvalidDatasetError(f"{paths.shown}: not a folder; give the root folder of a LeRobot v3.0 dataset{hint}")
    if not info_path.is_file():
        raise InvalidDatasetError(f"{paths.show(INFO)}: missing; is {paths.shown} the root of a LeRobot v3.0 "
                                  f"dataset?{hint}")
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InvalidDatasetError(f"{paths.show(INFO)}: unreadable JSON ({error})") from None
    if not isinstance(info, dict):
        raise InvalidDatasetError(f"{paths.show(INFO)}: expected a JSON object")
    version = info.get("codebase_version")
    if version not in SUPPORTED_CODEBASE_VERSIONS:
        raise InvalidDatasetError(
            f"{paths.show(INFO)}: codebase_version {version!r} is not supported: Flywheel reads v3.0 and converts "
            "v2.1 as it adds it; bring older datasets to v2.1 with the LeRobot release that reads them"
        )
    for field in REQUIRED_INFO_FIELDS:
        if field not in info:
            raise InvalidDatasetError(f"{paths.show(INFO)}: field {field!r} is missing")
    if not isinstance(info["features"], dict) or not info["features"]:
        raise InvalidDatasetError(f"{paths.show(INFO)}: field 'features' must be a non-empty object")
    if not any((root / EPISODES_DIR).glob("*/*.parquet")):
        raise InvalidDatasetError(
            f"{paths.show(EPISODES_DIR)}: no episode metadata; the dataset was not finalized "
            "(call LeRobotDataset.finalize() after the last save_episode())"
        )
    return info


@dataclass(frozen=True)
class DatasetScan:
    """A validated dataset: the catalog's summary and one record per episode."""

    summary: DatasetSummary
    episodes: list[EpisodeRecord]


def inspect_dataset(
    root: Path, *, shown_as: Path | None = None, content_hashes: Mapping[int, str] | None = None,
    linked_rows: Mapping[str, int] | None = None, rows_read: Callable[[RowBatch], None] | None = None,
) -> DatasetScan:
    """Validate every file a LeRobot loader will read; summarise the dataset and its episodes.

    Content hashes (over each episode's data rows and video packets) are computed unless the caller
    already knows them, as dataset operations do for episodes whose bytes they carried over unchanged.
    `linked_rows` gives the rows of data files linked from a stored version, counted when it was
    registered or as the operation read it: such a file is not read again when the episodes expect just
    that many. `rows_read` is given each batch of data rows read for the hashes (a `RowBatch`: every column).
    """
    info = read_info(root, shown_as=shown_as)
    paths = _Paths(root, shown_as)
    tasks = _read_tasks(paths, info)
    episodes = _read_episodes(paths, info)
    digests = {int(e["episode_index"]): hashlib.sha256() for e in episodes}
    hashing = content_hashes is None
    _check_data_files(paths, info, episodes, digests if hashing else None, linked_rows=linked_rows or {},
                      rows_read=rows_read, tasks=tasks)
    for key, feature in info["features"].items():
        if feature.get("dtype") == "video":
            _check_video_files(paths, info, episodes, key, digests if hashing else None)
    metadata = read_metadata(root, shown_as=shown_as)
    records = [
        EpisodeRecord(
            index=int(e["episode_index"]),
            length=int(e["length"]),
            tasks=tuple(str(t) for t in e["tasks"]),
            content_hash=digests[int(e["episode_index"])].hexdigest() if hashing else content_hashes[int(e["episode_index"])],
            metadata=metadata.get(int(e["episode_index"]), default_metadata()),
        )
        for e in episodes
    ]
    summary = DatasetSummary(
        codebase_version=info["codebase_version"],
        fps=info["fps"],
        episodes=int(info["total_episodes"]),
        frames=int(info["total_frames"]),
        features={key: FeatureInfo(f["dtype"], tuple(f["shape"])) for key, f in info["features"].items()},
        tasks=tuple(tasks),
        robot_type=info.get("robot_type"),
    )
    return DatasetScan(summary, records)


def _read_parquet(paths: _Paths, relative: str, columns: list[str] | None = None, *, dense_rows: bool = True,
                  arrow_backed: bool = False, filters: list[tuple] | None = None):
    try:
        if arrow_backed:
            return read_arrow_backed(paths.root / relative, columns=columns, filters=filters)
        return read_parquet(paths.root / relative, columns=columns, dense_rows=dense_rows, filters=filters)
    except UnreadableTable as error:
        raise InvalidDatasetError(f"{paths.show(relative)}: " + ("missing" if error.missing else
                                  f"unreadable parquet ({paths.reason(error.reason)})")) from None
    except Exception as error:  # noqa: BLE001 - any reader failure means the file is unusable
        raise InvalidDatasetError(f"{paths.show(relative)}: unreadable parquet ({paths.reason(error)})") from None


def _read_tasks(paths: _Paths, info: dict[str, Any]) -> list[str]:
    frame = _read_parquet(paths, TASKS)
    if "task_index" not in frame.columns:
        raise InvalidDatasetError(f"{paths.show(TASKS)}: column 'task_index' is missing")
    tasks = [str(task) for task in frame.sort_values("task_index").index]
    expected = info.get("total_tasks")
    if expected is not None and expected != len(tasks):
        raise InvalidDatasetError(
            f"{paths.show(INFO)}: total_tasks is {expected} but {paths.show(TASKS)} holds {len(tasks)} tasks"
        )
    return tasks


def _read_episodes(paths: _Paths, info: dict[str, Any]) -> list[dict[str, Any]]:
    """All episode rows (without their statistics columns), ordered by episode index."""
    import pandas as pd

    frames = []
    for path in sorted((paths.root / EPISODES_DIR).glob("*/*.parquet")):
        relative = path.relative_to(paths.root).as_posix()
        frame = _read_parquet(paths, relative, arrow_backed=True)  # statistics columns stay Arrow, unconverted
        frames.append(frame[[c for c in frame.columns if not c.startswith("stats/")]])
    episodes = pd.concat(frames, ignore_index=True).sort_values("episode_index").to_dict("records")
    for column in ("episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index", "dataset_to_index"):
        if episodes and column not in episodes[0]:
            raise InvalidDatasetError(f"{paths.show(EPISODES_DIR)}: column {column!r} is missing")
    indices = [int(e["episode_index"]) for e in episodes]
    if indices != list(range(len(indices))):
        raise InvalidDatasetError(f"{paths.show(EPISODES_DIR)}: episode indices are not 0..{len(indices) - 1} without gaps")
    if len(episodes) != info["total_episodes"]:
        raise InvalidDatasetError(
            f"{paths.show(INFO)}: total_episodes is {info['total_episodes']} but {paths.show(EPISODES_DIR)} "
            f"lists {len(episodes)} episodes"
        )
    frames_total = sum(int(e["length"]) for e in episodes)
    if frames_total != info["total_frames"]:
        raise InvalidDatasetError(
            f"{paths.show(INFO)}: total_frames is {info['total_frames']} but the episodes hold {frames_total} frames"
        )
    for episode in episodes:
        span = int(episode["dataset_to_index"]) - int(episode["dataset_from_index"])
        if span != int(episode["length"]):
            raise InvalidDatasetError(
                f"{paths.show(EPISODES_DIR)}: episode {episode['episode_index']} has length {episode['length']} "
                f"but spans {span} frames"
            )
    return episodes


def _check_data_files(paths: _Paths, info: dict[str, Any], episodes: list[dict[str, Any]], digests, *,
                      linked_rows: Mapping[str, int], rows_read: Callable[[RowBatch], None] | None,
                      tasks: list[str]) -> None:
    def data_file(episode) -> str:
        return info["data_path"].format(chunk_index=int(episode["data/chunk_index"]),
                                        file_index=int(episode["data/file_index"]))

    expected: dict[str, int] = defaultdict(int)
    for episode in episodes:
        expected[data_file(episode)] += int(episode["length"])
    rows = EpisodeRows(episodes, tasks, data_file=data_file, show=paths.show)
    for relative, frames in sorted(expected.items()):
        path = paths.root / relative
        if not path.is_file():
            raise InvalidDatasetError(f"{paths.show(relative)}: missing (episodes refer to it)")
        if digests is None and linked_rows.get(relative) == frames:
            continue
        # the rows are counted from the table read anyway (LeRobot's get_parquet_num_frames would import torch)
        if digests is not None:  # every row is read for the hashes: each is held to the episode table too
            def read(batch: RowBatch, relative=relative) -> None:
                rows.check(relative, batch)
                if rows_read is not None:
                    rows_read(batch)

            count = _hash_data_rows(paths, relative, digests, read)
        else:
            count = len(_read_parquet(paths, relative, columns=["episode_index"], dense_rows=False))
        if count != frames:
            raise InvalidDatasetError(f"{paths.show(relative)}: holds {count} frames but its episodes add up to {frames}")
    data_dir = paths.root / info["data_path"].split("/", 1)[0]
    for path in sorted(data_dir.glob("**/*.parquet")):
        relative = path.relative_to(paths.root).as_posix()
        if relative not in expected:
            # LeRobot loads every parquet file under data/, so a stray one would corrupt the dataset
            raise InvalidDatasetError(f"{paths.show(relative)}: not referenced by any episode; remove it")


def _hash_data_rows(paths: _Paths, relative: str, digests, rows_read: Callable[[RowBatch], None] | None = None) -> int:
    """Feed each episode's rows into its digest: every column but the positional indices, in a fixed order;
    returns how many rows the file holds.

    From Arrow-backed columns, and a big file a range of episodes at a time (the row groups that hold them):
    the file's nested cells (an import's taxel grids) as pandas objects took ten times the file's size in
    memory. Each episode's digest gets the same bytes in the same order as reading its rows cell by cell gave
    it, except for cells that are not numbers (`_object_cell_bytes`).
    """
    reads = -(-(paths.root / relative).stat().st_size // HASH_READ_BYTES)
    if reads <= 1:
        return _hash_episode_rows(paths, relative, digests, None, rows_read)
    codes = column_values(_read_parquet(paths, relative, columns=["episode_index"], arrow_backed=True)["episode_index"])
    episodes = np.unique(codes)
    for batch in np.array_split(episodes, min(reads, len(episodes))):
        _hash_episode_rows(paths, relative, digests,
                           [("episode_index", ">=", int(batch[0])), ("episode_index", "<=", int(batch[-1]))], rows_read)
    return len(codes)


class RowBatch(Mapping):
    """A batch of a data file's rows (Arrow-backed), each numeric column converted to one dense array once, when
    first asked for, and kept until `take`n."""

    def __init__(self, frame) -> None:
        self._frame = frame
        self._converted: dict[str, np.ndarray] = {}

    def __getitem__(self, column: str) -> np.ndarray:
        values = self._converted.get(column)
        if values is None:
            values = column_values(self._frame[column])
            if values.dtype != object:
                self._converted[column] = values
        return values

    def take(self, column: str) -> np.ndarray:
        """The column's values, forgotten here (the hashing goes a column at a time to bound memory)."""
        values = self[column]
        self._converted.pop(column, None)
        return values

    def __iter__(self):
        return iter(self._frame.columns)

    def __len__(self) -> int:
        return len(self._frame.columns)


def _hash_episode_rows(paths: _Paths, relative: str, digests, filters, rows_read=None) -> int:
    """`_hash_data_rows` over the rows `filters` keep (all: None); how many rows they were."""
    frame = _read_parquet(paths, relative, arrow_backed=True, filters=filters)
    batch = RowBatch(frame)
    if rows_read is not None:
        rows_read(batch)
    codes = batch.take("episode_index")
    order = np.argsort(codes, kind="stable")  # each episode's rows in file order, episodes ascending
    episodes, starts = np.unique(codes[order], return_index=True)
    bounds = list(zip(episodes.tolist(), starts.tolist(), [*starts[1:].tolist(), len(order)]))
    for column in sorted(c for c in frame.columns if c not in POSITIONAL_COLUMNS):
        values = batch.take(column)
        cells = None
        if values.dtype == object:  # strings, image structs: as pandas reads them
            cells = _read_parquet(paths, relative, columns=[column], dense_rows=False, filters=filters)[column]
            cells = cells.to_numpy()
        for episode, start, end in bounds:
            digest = digests.get(int(episode))
            if digest is None:
                continue
            rows = order[start:end]
            digest.update(column.encode())
            digest.update(values[rows].tobytes() if cells is None else _object_cell_bytes(cells[rows]))
        del values, cells
    return len(frame)


def _object_cell_bytes(cells) -> bytes:
    """Cells that are not numbers as bytes of their content: an image struct's encoded bytes and path, a
    string's UTF-8, each length-prefixed (their object arrays' own bytes are memory addresses)."""
    parts = []
    for cell in cells:
        fields = [cell.get("bytes"), cell.get("path")] if isinstance(cell, dict) else [cell]
        for value in fields:
            raw = (value.encode() if isinstance(value, str) else b"" if value is None
                   else value if isinstance(value, bytes) else dense(np.asarray(value)).tobytes())
            parts += [len(raw).to_bytes(8, "little"), raw]
    return b"".join(parts)


def _check_video_files(paths: _Paths, info: dict[str, Any], episodes: list[dict[str, Any]], key: str, digests) -> None:
    if "video_path" not in info or not info["video_path"]:
        raise InvalidDatasetError(f"{paths.show(INFO)}: feature {key!r} is a video but 'video_path' is missing")
    prefix = f"videos/{key}/"
    needed: dict[str, float] = defaultdict(float)
    spans: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    for episode in episodes:
        try:
            chunk, file, end = (episode[prefix + "chunk_index"], episode[prefix + "file_index"], episode[prefix + "to_timestamp"])
        except KeyError:
            raise InvalidDatasetError(f"{paths.show(EPISODES_DIR)}: no video columns for {key!r}") from None
        relative = info["video_path"].format(video_key=key, chunk_index=int(chunk), file_index=int(file))
        needed[relative] = max(needed[relative], float(end))
        spans[relative].append((int(episode["episode_index"]), float(episode[prefix + "from_timestamp"]), float(end)))
    for relative, end in sorted(needed.items()):
        if digests is None:
            if not (paths.root / relative).is_file():
                raise InvalidDatasetError(f"{paths.show(relative)}: missing (episodes refer to it)")
            continue
        duration = _video_duration(paths, relative, spans[relative], digests)
        if duration + _DURATION_SLACK_FRAMES / float(info["fps"]) < end:
            raise InvalidDatasetError(
                f"{paths.show(relative)}: lasts {duration:.3f} s but episodes need it up to {end:.3f} s (truncated?)"
            )


def _video_duration(paths: _Paths, relative: str, spans, digests) -> float:
    """Seconds of video actually present: the end of the last packet, found by demuxing (no decoding),
    so a truncated file whose header still claims the full length is caught. Each packet's bytes also
    go into the digest of the episode whose time span holds it."""
    import av

    path = paths.root / relative
    if not path.is_file():
        raise InvalidDatasetError(f"{paths.show(relative)}: missing (episodes refer to it)")
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise InvalidDatasetError(f"{paths.show(relative)}: holds no video stream")
            stream = container.streams.video[0]
            end = 0.0
            owner = _SpanOwner(spans)
            for packet in container.demux(stream):
                if packet.pts is None or packet.size == 0:
                    continue
                start = float(packet.pts * packet.time_base)
                finish = (packet.pts + (packet.duration or 0)) * packet.time_base
                end = max(end, float(finish))
                episode_index = owner.at(start)
                if episode_index is not None:
                    digests[episode_index].update(bytes(packet))
            return end
    except InvalidDatasetError:
        raise
    except Exception as error:  # noqa: BLE001
        raise InvalidDatasetError(f"{paths.show(relative)}: unreadable video ({paths.reason(error)})") from None


class _SpanOwner:
    """Which episode's time span `[first, last)` of a video file holds a time: the first such span in episode
    order. Spans that follow one another (every file LeRobot or Flywheel writes) are searched by bisection: a
    linear search per packet made checking a file of many short episodes quadratic (in a profile of one file of
    600 episodes of 30 frames, 0.66 s of the check's 1.2 s)."""

    def __init__(self, spans: list[tuple[int, float, float]]) -> None:
        self.spans = spans
        self.ordered = all(earlier[2] <= later[1] for earlier, later in zip(spans, spans[1:]))
        self.firsts = [first - _TIME_EPSILON for _, first, _ in spans]

    def at(self, time: float) -> int | None:
        if not self.ordered:  # overlapping or out of order: the first span in episode order that holds it
            return next((index for index, first, last in self.spans
                         if first - _TIME_EPSILON <= time < last - _TIME_EPSILON), None)
        position = bisect.bisect_right(self.firsts, time) - 1
        # every earlier span ends before this one starts, so none of them can hold the time instead
        if position >= 0 and time < self.spans[position][2] - _TIME_EPSILON:
            return self.spans[position][0]
        return None


def _first_line(error: BaseException | str) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__
