"""Writing a new LeRobot v3.0 dataset from picked episodes of stored versions, without re-encoding video.

Data rows are re-indexed and rewritten (they are small); a video file whose episodes are all kept,
untrimmed, is linked from the object store (no bytes copied); otherwise the kept spans are
stream-copied into a new file. Statistics are recomputed from the output (see `stats`).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.carried import CarriedVersion, carried_version, carry_rows
from flywheel.algebra.compat import check_compatible
from flywheel.algebra.frame_stats import FeatureSummary, FrameValues
from flywheel.algebra.source import DatasetSource, FolderSource
from flywheel.algebra.video import Span, remux_spans
from flywheel.episode_meta import remap_frame_ranges
from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.store.staging import StagingArea
from flywheel.dataset_files import (encoded_images, episode_cell, fill_files, image_features, source_stamps_path,
                                    stored_columns, video_features, write_episode_files, write_table)
from flywheel.tables import column_values, dense, read_arrow_backed, read_parquet



@dataclass(frozen=True)
class EpisodePick:
    """One output episode: a source episode, optionally cut to frames [start, end), with its metadata; with
    `restat`, its numeric statistics are computed from its frames even where it is unchanged (`restat`)."""

    source: DatasetSource
    episode: int
    frames: tuple[int, int] | None = None
    metadata: dict[str, Any] | None = None
    restat: bool = False

    @property
    def length(self) -> int:
        full = self.source.records[self.episode].length
        return full if self.frames is None else self.frames[1] - self.frames[0]

    @property
    def unchanged(self) -> bool:
        return self.frames is None

    def kept_frames(self, frame_step: int = 1) -> np.ndarray:
        """The source frames that become this output episode's frames, in order."""
        start, end = self.frames or (0, self.source.records[self.episode].length)
        return np.arange(start, end)[::frame_step]

    def output_metadata(self, frame_step: int = 1) -> dict[str, Any]:
        """The episode's metadata, its frame ranges moved onto the output's frames where those changed."""
        metadata = dict(self.metadata if self.metadata is not None else self.source.records[self.episode].metadata)
        if self.unchanged and frame_step == 1:
            return metadata
        return remap_frame_ranges(metadata, self.kept_frames(frame_step))


@dataclass
class _Output:
    """What is known about each output episode while the dataset is written.

    `rows` hold the episode columns written for each output episode (its positions, and statistics that
    changed); an episode marked `carried` takes every other statistics column from its source row as stored.
    """

    rows: list[dict[str, Any]]
    carried: list[bool]
    numeric: FrameValues
    linked_rows: dict[str, int] = field(default_factory=dict)  # output data files linked as stored: their rows


@dataclass(frozen=True)
class WrittenDataset:
    """The new episodes' metadata and content hashes (None where the content changed), and the summaries of
    the numeric features' values (for `summary_cache`)."""

    metadata: list[dict[str, Any]]
    content_hashes: list[str | None]
    summaries: dict[str, FeatureSummary]
    linked_rows: dict[str, int]  # data files linked as stored (unread, or read and found so), and their rows


def write_dataset(area: StagingArea, picks: Sequence[EpisodePick], *, fps: float | None = None,
                  frame_step: int = 1) -> WrittenDataset:
    """Write the picked episodes, in order, as a complete dataset into the staging area."""
    if not picks:
        raise UsageError("the result would hold no episodes; nothing was created")
    sources = list({id(p.source): p.source for p in picks}.values())
    check_compatible(sources)
    info = copy.deepcopy(sources[0].info)
    out_fps = info["fps"] if fps is None else (int(fps) if float(fps).is_integer() else fps)
    tasks = _task_table(picks)
    carried = carried_version(picks, info, out_fps=out_fps, frame_step=frame_step,
                              output_path=lambda index: _output_data_path(info, index))
    # values past the memory budget spill beside the staged version (recovery removes a crash's leftovers)
    with FrameValues(area.layout.staging, base=carried.summaries if carried else None,
                     base_values=carried.values if carried else None) as numeric:
        output = _Output(rows=[{} for _ in picks], carried=[False] * len(picks), numeric=numeric)
        _write_data(area, picks, info, tasks, output, out_fps=out_fps, frame_step=frame_step, carried=carried)
        for key in sources[0].video_keys:
            _write_video(area, picks, info, key, output, frame_step=frame_step)
        _write_meta(area, picks, info, tasks, output, out_fps=out_fps)
    return WrittenDataset(
        metadata=[p.output_metadata(frame_step) for p in picks],
        content_hashes=[p.source.records[p.episode].content_hash if p.unchanged and frame_step == 1 else None
                        for p in picks],
        summaries=dict(numeric.summaries),
        linked_rows=dict(output.linked_rows),
    )


def _task_table(picks: Sequence[EpisodePick]) -> list[str]:
    tasks: list[str] = []
    for pick in picks:
        for task in pick.source.tasks:
            if task not in tasks:
                tasks.append(task)
    return tasks


def _runs(picks: Sequence[EpisodePick], locate) -> list[list[int]]:
    """Indices of consecutive picks that read the same source file (`locate` names it)."""
    runs: list[list[int]] = []
    previous = None
    for index, pick in enumerate(picks):
        here = (id(pick.source), locate(pick))
        if here != previous:
            runs.append([])
            previous = here
        runs[-1].append(index)
    return runs


def _write_data(area, picks, info, tasks, output: _Output, *, out_fps: float, frame_step: int,
                carried: CarriedVersion | None) -> None:
    """Rewrite the data rows, one output file per run of picks from one source file (or per group of fresh
    parts' runs, `_file_groups`); columns stay Arrow arrays.

    A file whose rows would come out exactly as stored (all kept, in order, nothing renumbered) is linked;
    a `carried` version's files are linked without being read.
    """
    next_index = first_file = first_pick = 0
    if carried is not None:
        for relative in carried.files:
            _link_data(area, carried.source, relative, relative)
        carry_rows(carried, output.rows, output.carried)
        output.linked_rows.update(carried.file_rows)
        next_index, first_file, first_pick = carried.frames, len(carried.files), carried.episodes
    runs = [[first_pick + i for i in run] for run in _runs(picks[first_pick:], lambda p: p.source.data_path(p.episode))]
    groups = _file_groups(picks, runs, lambda p: p.source.data_path(p.episode),
                          limit=info.get("data_files_size_in_mb", 100) * 2**20, compatible=_same_stamps,
                          rewritten=lambda run: _renumbered_run(picks, run, frame_step))
    for file_index, group in enumerate(groups, start=first_file):
        relative = _output_data_path(info, file_index)
        taken = []
        for run in group:
            taken.append(_take_rows(picks, run, info, tasks, output, file_index=file_index, first_index=next_index,
                                    out_fps=out_fps, frame_step=frame_step))
            next_index += len(taken[-1].frame)
        if len(taken) == 1 and _as_stored(taken[0].table, taken[0].chosen, taken[0].renumbered, info):
            _link_data(area, taken[0].source, taken[0].source_relative, relative)
            output.linked_rows[relative] = len(taken[0].table)
            continue
        frames = []
        for part in taken:
            for name, column in part.renumbered.items():
                part.frame[name] = column
            frames.append(part.frame)
        _flush_data(area, info, frames[0] if len(frames) == 1 else _concat(frames), relative)
        _carry_source_stamps(area, taken, relative, features=info["features"])


@dataclass
class _Taken:
    """One run's rows as they go out: the chosen rows of its source file, and their renumbered columns."""

    source: DatasetSource
    source_relative: str
    table: Any
    chosen: np.ndarray
    frame: Any
    renumbered: dict[str, np.ndarray]
    first_index: int


def _take_rows(picks, run: list[int], info, tasks, output: _Output, *, file_index: int, first_index: int,
               out_fps: float, frame_step: int) -> _Taken:
    """Read one run's source file, pick and renumber its rows, and fill its episodes' rows and statistics."""
    numeric = S.numeric_features(info["features"])
    image_keys = image_features(info)
    source = picks[run[0]].source
    source_relative = source.data_path(picks[run[0]].episode)
    table = read_arrow_backed(source.root / source_relative)
    codes = column_values(table["episode_index"])
    selections = [_positions(codes, picks[i], frame_step) for i in run]
    lengths = np.array([len(s) for s in selections])
    chosen = np.concatenate(selections)
    frame = table.iloc[chosen].reset_index(drop=True)
    task_of = np.array([tasks.index(t) for t in source.tasks], dtype=np.int64)
    renumbered = _renumbered(frame, run, lengths, task_of, first_index=first_index, out_fps=out_fps)
    # in the feature's own dtype, as LeRobot loads it: n-d cells are stored widened to float64 (see
    # dataset_files.nested_cell), and LeRobot's quantiles come from histograms that bin float64 differently
    values = {key: (renumbered[key] if key in renumbered else column_values(frame[key]))
              .astype(info["features"][key]["dtype"], copy=False) for key in numeric}
    for key in numeric:
        output.numeric.add(key, values[key])
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    identity_tasks = bool(np.array_equal(task_of, np.arange(len(task_of))))
    for slot, i in enumerate(run):
        row = output.rows[i]
        row.update({"data/chunk_index": file_index // info["chunks_size"],
                    "data/file_index": file_index % info["chunks_size"],
                    "dataset_from_index": first_index + int(offsets[slot]),
                    "dataset_to_index": first_index + int(offsets[slot + 1]), "length": int(lengths[slot])})
        part = {key: values[key][offsets[slot]:offsets[slot + 1]] for key in numeric}
        stats, output.carried[i] = _episode_stats(picks[i], i, row, part, frame_step, identity_tasks)
        if not output.carried[i]:  # its frames changed: so did its tasks and its images' statistics
            kept = renumbered["task_index"][offsets[slot]:offsets[slot + 1]].tolist()
            row["tasks"] = [tasks[task] for task in dict.fromkeys(kept)]
            for key in image_keys:
                stats[key] = S.image_stats_from_encoded(
                    encoded_images(frame[key].iloc[offsets[slot]:offsets[slot + 1]], label=source.label, key=key))
        for key, found in stats.items():
            row.update({f"stats/{key}/{stat}": value for stat, value in found.items()})
    return _Taken(source, source_relative, table, chosen, frame, renumbered, first_index)


def _file_groups(picks, runs: list[list[int]], locate, *, limit: float, compatible=None,
                 rewritten=None) -> list[list[list[int]]]:
    """The output files, each a list of runs: a run of its own, except that consecutive runs of fresh parts
    (a session's one-episode datasets, not yet stored), or of stored files that are rewritten anyway
    (`rewritten(run)`), share a file until their source files pass `limit` bytes, as LeRobot fills its
    files (and where `compatible` says two sources may); a stored version's other files stay one each
    (linked where kept whole)."""
    sources = [picks[run[0]].source for run in runs]
    fresh = [isinstance(source, FolderSource) or (rewritten is not None and rewritten(run))
             for source, run in zip(sources, runs)]
    paths = [picks[run[0]].source.root / locate(picks[run[0]]) for run in runs]
    sizes = [path.stat().st_size if is_fresh and path.exists() else 0  # a missing file is named where it is read
             for path, is_fresh in zip(paths, fresh)]
    joins = [position > 0 and fresh[position] and fresh[position - 1]
             and (compatible is None or compatible(sources[position - 1], sources[position]))
             for position in range(len(runs))]
    return [[runs[position] for position in members] for members in fill_files(sizes, limit, joins=joins)]


def _renumbered_run(picks, run: list[int], frame_step: int) -> bool:
    """Whether a run's rows certainly come out rewritten: cut, or renumbered (its episodes move), so never
    linked; a merge of many small versions then writes their rows into shared files, not one file each."""
    return frame_step != 1 or picks[run[0]].episode != run[0] or not all(picks[i].unchanged for i in run)


def _same_stamps(first: DatasetSource, second: DatasetSource) -> bool:
    """Whether two sources' rows can share a file: both with original stamps beside their data, or neither."""
    def stamped(source: DatasetSource) -> bool:
        data = source.info["data_path"].format(chunk_index=0, file_index=0)
        return (source.root / source_stamps_path(data)).exists()

    return stamped(first) == stamped(second)


def _concat(frames):
    import pandas as pd

    return pd.concat(frames, ignore_index=True)


def _renumbered(frame, run: list[int], lengths: np.ndarray, task_of: np.ndarray, *, first_index: int,
                out_fps: float) -> dict[str, np.ndarray]:
    """The output rows' positional columns: output task, episode, frame and global indices, and times."""
    frame_index = np.concatenate([np.arange(n, dtype=np.int64) for n in lengths])
    return {
        "task_index": task_of[column_values(frame["task_index"])],
        "episode_index": np.repeat(np.array(run, dtype=np.int64), lengths),
        "frame_index": frame_index,
        "timestamp": (frame_index / out_fps).astype(np.float32),
        "index": np.arange(first_index, first_index + len(frame), dtype=np.int64),
    }


def _as_stored(table, chosen: np.ndarray, renumbered: dict[str, np.ndarray], info) -> bool:
    """Whether the output rows are the stored file's rows unchanged: every row, in order, same positions."""
    if set(table.columns) != set(stored_columns(info)):
        return False
    if len(chosen) != len(table) or not np.array_equal(chosen, np.arange(len(table))):
        return False
    return all(np.array_equal(column, column_values(table[name])) for name, column in renumbered.items())


def _link_data(area: StagingArea, source: DatasetSource, source_relative: str, relative: str) -> None:
    area.link_file(source.root / source_relative, relative, source.files.get(source_relative))
    stamps = source_stamps_path(source_relative)
    if (source.root / stamps).exists():
        area.link_file(source.root / stamps, source_stamps_path(relative), source.files.get(stamps))


def _output_data_path(info, file_index: int) -> str:
    chunk, number = divmod(file_index, info["chunks_size"])
    return info["data_path"].format(chunk_index=chunk, file_index=number)


def _carry_source_stamps(area: StagingArea, taken: list[_Taken], data_relative: str, *, features) -> None:
    """The original sample times of the chosen rows (imports have them), beside the output data file; the
    columns of features the output keeps (`FEATURE#I@TOPIC`)."""
    tables = []
    for part in taken:
        stamps_file = part.source.root / source_stamps_path(part.source_relative)
        if not stamps_file.exists():
            continue
        table = read_parquet(stamps_file).iloc[part.chosen].reset_index(drop=True)
        table = table[[c for c in table.columns if c == "index" or c.partition("#")[0] in features]]
        table["index"] = np.arange(part.first_index, part.first_index + len(table), dtype=np.int64)
        tables.append(table)
    if not tables:
        return
    target = area.path / source_stamps_path(data_relative)
    target.parent.mkdir(parents=True, exist_ok=True)
    write_table(tables[0] if len(tables) == 1 else _concat(tables), target)


def _positions(codes: np.ndarray, pick: EpisodePick, frame_step: int) -> np.ndarray:
    """The rows of the pick's kept frames in its source data file (an episode's rows are stored in frame order)."""
    return np.flatnonzero(codes == pick.episode)[pick.kept_frames(frame_step)]


def _episode_stats(pick: EpisodePick, new_index: int, row, part, frame_step: int,
                   identity_tasks: bool) -> tuple[dict[str, dict[str, Any]], bool]:
    """Per-episode statistics to write, and whether the episode's other statistics are carried as stored.

    An unchanged episode keeps its own: renumbered columns are shifted, which moves every location statistic by
    the same amount and leaves the spread. Anything else is computed from its frames, and so is a single frame
    of an n-d feature, whose statistics LeRobot stores in another shape than every other episode's
    (`stats.numeric_stats`).
    """
    if not (pick.unchanged and frame_step == 1):
        return {key: S.numeric_stats(values) for key, values in part.items()}, False
    if pick.restat:  # its frames as they are: its images' statistics are carried
        return {key: S.numeric_stats(values) for key, values in part.items()}, True
    source = pick.source
    position = source.episode_positions[pick.episode]
    source_row = source.episodes[pick.episode]
    shifts = {"index": row["dataset_from_index"] - int(source_row["dataset_from_index"]),
              "episode_index": new_index - pick.episode, "task_index": 0 if identity_tasks else None}
    found = {}
    for key, values in part.items():
        stored = source.stats_columns.get(key)
        shift = shifts.get(key, 0)
        single_nd_frame = values.ndim > 2 and len(values) == 1
        if stored and shift == 0 and not single_nd_frame:
            continue
        if not stored or shift is None or single_nd_frame:
            found[key] = S.numeric_stats(values)
            continue
        found[key] = {stat: source.column_values(column)[position] + (0 if stat in ("std", "count") else shift)
                      for stat, column in stored.items()}
    return found, True


def _flush_data(area: StagingArea, info, frame, relative: str) -> None:
    path = area.path / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    write_table(frame[stored_columns(info)], path)


def _write_video(area: StagingArea, picks, info, key: str, output: _Output, *, frame_step: int) -> None:
    fps = float(info["fps"])
    locate = lambda p: p.source.video_path(key, p.episode)  # noqa: E731
    groups = _file_groups(picks, _runs(picks, locate), locate, limit=info.get("video_files_size_in_mb", 200) * 2**20)
    for file_index, group in enumerate(groups):
        chunk, number = divmod(file_index, info["chunks_size"])
        relative = info["video_path"].format(video_key=key, chunk_index=chunk, file_index=number)
        run = [i for part in group for i in part]
        first = picks[run[0]]
        source_relative = locate(first)
        in_file = first.source.video_file_episodes(key)[source_relative]
        whole = (len(group) == 1 and {picks[i].episode for i in run} == in_file
                 and all(picks[i].unchanged for i in run) and len(run) == len(in_file))
        if whole:
            # every episode kept: share the bytes (a stored version's file is a link to its object)
            area.link_file(first.source.root / source_relative, relative, first.source.files.get(source_relative))
            placed = [first.source.video_span(key, picks[i].episode) for i in run]
        else:
            spans = []
            for i in run:
                start, end = picks[i].source.video_span(key, picks[i].episode)
                if picks[i].frames is not None:
                    start, end = start + picks[i].frames[0] / fps, start + picks[i].frames[1] / fps
                spans.append(Span(picks[i].source.root / locate(picks[i]), start, end))
            placed = [(p.start, p.end) for p in remux_spans(spans, area.path / relative)]
            area.hash_beside(relative)
        for i, (start, end) in zip(run, placed):
            output.rows[i].update({
                f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": number,
                f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": end,
            })
            if picks[i].unchanged and frame_step == 1 and key in picks[i].source.stats_columns:
                if not output.carried[i]:  # the frames are the stored ones, its other statistics are not
                    output.rows[i].update(_stored_stats(picks[i], key))
            else:
                written = first.source.root / source_relative if whole else area.path / relative  # a link: its source
                decoded = _video_episode_stats(picks[i], start, written, frame_step=frame_step)
                output.rows[i].update({f"stats/{key}/{k}": v for k, v in decoded.items()})


def _stored_stats(pick: EpisodePick, key: str) -> dict[str, np.ndarray]:
    source = pick.source
    position = source.episode_positions[pick.episode]
    return {column: source.column_values(column)[position] for column in source.stats_columns[key].values()}


def _video_episode_stats(pick: EpisodePick, start: float, path: Path, *, frame_step: int) -> dict[str, Any]:
    """LeRobot's statistics of a changed episode's frames (every `frame_step`-th), decoded from the output file."""
    from flywheel.algebra.decode import decode_range

    fps = float(pick.source.info["fps"]) / frame_step
    return S.video_stats_from_frames(decode_range(path, start, len(pick.kept_frames(frame_step)), fps=fps))


def _write_meta(area: StagingArea, picks, info, tasks, output: _Output, *, out_fps: float) -> None:
    import pandas as pd

    for index, (pick, row) in enumerate(zip(picks, output.rows)):
        row["episode_index"] = index
        row.setdefault("tasks", list(pick.source.records[pick.episode].tasks))
    stored = _stored_rows(picks) if all(output.carried) else []
    columns = {name: _episode_column(name, picks, output, stored) for name in _episode_column_names(picks, output)}
    video_stats = {}
    for key in video_features(info) + image_features(info):
        values = {name.rpartition("/")[2]: _episode_values(name, picks, output)
                  for name in columns if name.startswith(f"stats/{key}/")}
        video_stats[key] = [S.as_image_stats({stat: found[i] for stat, found in values.items()}) for i in range(len(picks))]
    write_episode_files(area.path, info=info, tasks=tasks, episodes=pd.DataFrame(columns), numeric=output.numeric,
                        video_stats=video_stats, fps=out_fps)


def _episode_column_names(picks, output: _Output) -> list[str]:
    names = {name for row in output.rows for name in row}
    for pick, carried in zip(picks, output.carried):
        if carried:
            names.update(column for stored in pick.source.stats_columns.values() for column in stored.values())
    return sorted(names)


def _stored_rows(picks) -> list[tuple[DatasetSource, Any]]:
    """The picks' stored episode rows, one Arrow-backed frame per run of picks from one source (taken at once)."""
    stored = []
    for run in _runs(picks, lambda _pick: None):
        source = picks[run[0]].source
        stored.append((source, source.episode_table.iloc[[source.episode_positions[picks[i].episode] for i in run]]))
    return stored


def _episode_column(name: str, picks, output: _Output, stored: list[tuple[DatasetSource, Any]]):
    """One column of the output episodes table: the written values, or the stored cells as stored.

    A column no output episode rewrites is taken from the sources' rows without converting a cell; one that
    some rewrite, or that the sources store in different types, is written cell by cell.
    """
    import pandas as pd

    if all(name in row for row in output.rows):
        return [episode_cell(name, row[name]) for row in output.rows]
    if any(name in row for row in output.rows) or not stored:
        return [episode_cell(name, value) for value in _episode_values(name, picks, output)]
    for source, frame in stored:
        if name not in frame.columns:
            raise _missing(source, name)
    parts = [frame[name] for _, frame in stored]
    if len({str(part.dtype) for part in parts}) != 1:
        return [episode_cell(name, value) for value in _episode_values(name, picks, output)]
    return pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0].reset_index(drop=True)


def _episode_values(name: str, picks, output: _Output) -> list[np.ndarray]:
    """Every output episode's value of one statistics column, written or stored, as arrays."""
    values = []
    for pick, row, carried in zip(picks, output.rows, output.carried):
        if name in row:
            values.append(dense(np.asarray(row[name])))
            continue
        stored = pick.source.column_values(name) if carried else None
        if stored is None:
            raise _missing(pick.source, name)
        values.append(stored[pick.source.episode_positions[pick.episode]])
    return values


def _missing(source: DatasetSource, name: str) -> InvalidDatasetError:
    return InvalidDatasetError(f"{source.label}: episode column {name!r} is missing from meta/episodes; "
                               "run `flywheel datasets verify` on it")
