"""Writing frames as they arrive into a LeRobot v3.0 dataset (imports and rig sessions).

Rows are buffered per episode and go to a data file once the held ones pass LeRobot's data file size
(`write_held`: an import of a month of recordings holds about that much, not the month); each camera is
encoded in a process of its own (`flywheel.video_encoder`; LeRobot's AV1 options unless the writer names
another codec), fed through a
pipe that blocks when full, so nothing is ever dropped (LeRobot's recording-time encoder drops frames when its queue is full, which suits a live
robot, not an import or a simulation that can wait) and the recorder keeps its core. At the end the
episode videos are joined by stream copy and the tables written as the dataset operations write them.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.frame_stats import FeatureSummary, FrameValues
from flywheel.dataset_files import (SOURCE_STAMPS, fill_files, source_stamps_path, stored_columns, write_columns, write_meta_files,
                                    write_table)
from flywheel.errors import InvalidDatasetError
from flywheel.lerobot_info import DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB
from flywheel.video_codecs import video_codec
from flywheel.video_encoder import EncodedVideo, EncoderProcess, PendingVideo, idle_encoder

MIN_VIDEO_SIDE = 32
SCRATCH = ".episode-videos"
DATA_FILE_BYTES = DATA_FILES_SIZE_IN_MB * 2**20  # LeRobot's default data file size, before compression
VIDEO_FILE_BYTES = VIDEO_FILES_SIZE_IN_MB * 2**20  # and video file size


@dataclass
class _Episode:
    values: dict[str, list]  # emptied once its rows are in a data file
    pending: dict[str, PendingVideo | EncodedVideo]
    metadata: dict[str, Any]
    length: int
    task: str
    stamps: dict[str, list[int]]
    nbytes: int  # its values' size in a data file, while held

    def video(self, name: str) -> EncodedVideo:
        """Camera `name`'s finished video (waits for its encoder when it is still finishing)."""
        video = self.pending[name]
        if isinstance(video, PendingVideo):
            video = self.pending[name] = video.result()
        return video

    def settle(self) -> None:
        """Wait for every camera; the first encoding error raises once all have answered."""
        failure = None
        for name in self.pending:
            try:
                self.video(name)
            except InvalidDatasetError as error:
                failure = failure or error
        if failure is not None:
            raise failure


@dataclass
class _Written:
    """What is in the data files so far: the episodes' rows (positions, statistics), tasks in order of first
    appearance, and every numeric value for the global statistics."""

    info: dict[str, Any]
    numeric: FrameValues
    rows: list[dict[str, Any]] = field(default_factory=list)
    tasks: list[str] = field(default_factory=list)
    frames: int = 0
    data_files: int = 0


@dataclass
class EpisodeWriter:
    """One dataset being written into `root`; `features` as LeRobot declares them (video for cameras)."""

    root: Path
    fps: int | float
    features: dict[str, dict[str, Any]] | None = None
    codec: str = "av1"  # a name in flywheel.video_codecs.VIDEO_CODECS
    robot_type: str | None = None
    frames: int = 0
    episodes: list[_Episode] = field(default_factory=list)
    data_file_bytes: int | None = None  # held values past this go to a data file (`write_held`); None: DATA_FILE_BYTES
    # False for a part whose rows are written again with others' (an import's workers): its stats.json then
    # holds only the cameras', and no summaries are left
    global_statistics: bool = True
    _values: dict[str, list] = field(default_factory=dict)
    _nbytes: int = 0
    _written: _Written | None = None
    _stamps: dict[str, list[int]] = field(default_factory=dict)
    _cameras: dict[str, EncoderProcess] = field(default_factory=dict)

    @property
    def metadata(self) -> list[dict[str, Any]]:
        return [episode.metadata for episode in self.episodes]

    def __post_init__(self) -> None:
        self.fps = int(self.fps) if float(self.fps).is_integer() else self.fps

    def infer_features(self, values: dict[str, Any], *, where: str) -> dict[str, dict[str, Any]]:
        raise InvalidDatasetError(f"{where}: the dataset's features were not declared")

    def add(self, values: dict[str, Any], *, where: str, stamps: dict[str, int] | None = None) -> None:
        """One frame; `stamps` are the original times (ns) of the samples it was aligned from, by column."""
        if self.features is None:
            self.features = self.infer_features(values, where=where)
        for name, value in values.items():
            if self.features[name]["dtype"] == "video":
                self._feed(name, value, where=where)
            else:
                if self.features[name]["dtype"] != "string" and tuple(np.shape(value)) != self.features[name]["shape"]:
                    raise InvalidDatasetError(f"{where}: feature {name} changed shape to {tuple(np.shape(value))} "
                                              f"from {self.features[name]['shape']}")
                self._values.setdefault(name, []).append(value)
                self._nbytes += _stored_bytes(value)
        for column, stamp in (stamps or {}).items():
            self._stamps.setdefault(column, []).append(stamp)
        self.frames += 1

    def _feed(self, name: str, image: np.ndarray, *, where: str) -> None:
        if tuple(image.shape) != self.features[name]["shape"]:
            raise InvalidDatasetError(f"{where}: camera {name} changed size to {image.shape[:2]}; set resize = [H, W]")
        encoder = self._cameras.get(name) or self._start_camera(name, image)
        try:
            encoder.frame(image)  # blocks while the encoder is behind: nothing is dropped
        except InvalidDatasetError as error:
            raise InvalidDatasetError(f"{where}: {error}") from None

    def _start_camera(self, name: str, image: np.ndarray) -> EncoderProcess:
        if self.episodes:
            self.episodes[-1].settle()  # its encoders answer first, and are then idle for this episode
        codec = video_codec(self.codec)
        codec.check_rate(self.fps, what=f"camera {name}")  # refused in one line, not as the encoder's errno
        encoder = idle_encoder(name)
        encoder.open(self.root / SCRATCH / name / f"episode-{len(self.episodes):06d}.mp4", fps=self.fps,
                     width=image.shape[1], height=image.shape[0], codec=codec)
        self._cameras[name] = encoder
        return encoder

    def end_episode(self, metadata: dict[str, Any], *, task: str, wait: bool = True) -> bool:
        """Keep the episode in progress; False when it holds no frame. Its cameras finish in parallel; with
        `wait`, an encoding error raises here, without, the encoders finish while the caller goes on (a rig
        worker writes the episode's tables meanwhile) and an error raises where the videos are used."""
        if self.frames == 0:
            return False
        pending = {name: encoder.request_close() for name, encoder in self._cameras.items()}
        self._cameras = {}
        episode = _Episode(self._values, pending, metadata, self.frames, task, self._stamps, self._nbytes)
        self._values, self._stamps, self.frames, self._nbytes = {}, {}, 0, 0
        if wait:
            try:
                episode.settle()
            except InvalidDatasetError:
                self._drop_videos(episode)
                raise
        self.episodes.append(episode)
        return True

    @staticmethod
    def _drop_videos(episode: _Episode) -> None:
        for video in episode.pending.values():
            if isinstance(video, EncodedVideo):
                video.path.unlink(missing_ok=True)

    def discard(self) -> None:
        for encoder in self._cameras.values():
            encoder.discard()
        self._cameras, self._values, self._stamps, self.frames, self._nbytes = {}, {}, {}, 0, 0

    def written(self) -> _Written:
        """What the data files hold so far (nothing before the first `write_held` or `finalize`)."""
        if self._written is None:
            self._written = _Written(info=_dataset_info(self), numeric=FrameValues(self.root / SCRATCH))
        return self._written

    def write_held(self) -> None:
        """Write the kept episodes' rows to the next data file once their values pass `data_file_bytes`, so
        that memory holds at most about that much however many episodes follow; episodes written cannot be
        dropped."""
        held = self.episodes[len(self._written.rows) if self._written else 0:]
        limit = DATA_FILE_BYTES if self.data_file_bytes is None else self.data_file_bytes
        if held and sum(episode.nbytes for episode in held) >= limit:
            _write_tables(self, self.written())

    def _forget_written(self) -> None:
        self._written.numeric.close()
        for folder in (self.root / "data", self.root / SOURCE_STAMPS):
            shutil.rmtree(folder, ignore_errors=True)
        self._written = None

    def drop_since(self, count: int) -> None:
        """Forget the episodes kept after the first `count` (a file that turned out bad or already imported)."""
        if self._written is not None and count < len(self._written.rows):
            if count:
                raise ValueError(f"episodes from {count} on are in a data file already")
            self._forget_written()  # everything goes (a dataset that failed to finish)
        for episode in self.episodes[count:]:
            try:
                episode.settle()
            except InvalidDatasetError:
                pass  # dropped either way
            self._drop_videos(episode)
        del self.episodes[count:]

    @property
    def summaries(self) -> dict[str, FeatureSummary]:
        """The numeric features' summaries left by the global statistics, once `finalize` wrote them."""
        return dict(self._written.numeric.summaries) if self._written is not None else {}

    def finalize(self) -> int:
        """Write the dataset's files; the number of episodes."""
        try:
            if self.episodes:
                _write_dataset(self)
        finally:
            if self._written is not None:
                self._written.numeric.close()
            shutil.rmtree(self.root / SCRATCH, ignore_errors=True)
        return len(self.episodes)


def _stored_bytes(value: Any) -> int:
    """About what a frame's value takes in the data file: n-d cells are stored widened to 64 bits."""
    if not isinstance(value, np.ndarray):
        return 8
    return value.size * 8 if value.ndim > 1 else value.nbytes


def _column(feature: dict[str, Any], values: list) -> np.ndarray | list:
    """One feature's values over an episode, frames first: a one-element feature as scalars of its dtype (as
    LeRobot keeps them), other numbers as one array of the values' own type; strings as they came."""
    if feature["dtype"] == "string":
        return values
    if tuple(feature["shape"]) == (1,):
        return np.asarray(values, dtype=np.dtype(feature["dtype"])).reshape(-1)
    return np.asarray(values)


def _dataset_info(writer: EpisodeWriter) -> dict[str, Any]:
    from flywheel.lerobot_format import SUPPORTED_CODEBASE_VERSIONS
    from flywheel.lerobot_info import DEFAULT_FEATURES, empty_dataset_info

    return empty_dataset_info(SUPPORTED_CODEBASE_VERSIONS[0], writer.fps, {**writer.features, **DEFAULT_FEATURES},
                              use_videos=True, robot_type=writer.robot_type)


def _write_tables(writer: EpisodeWriter, done: _Written) -> None:
    """The next data file: the rows of every episode not yet written, whose values are then let go."""
    info, fps = done.info, writer.fps
    held = writer.episodes[len(done.rows):]
    file_index = done.data_files
    chunk, number = divmod(file_index, info["chunks_size"])
    tables = []
    for index, episode in enumerate(held, start=len(done.rows)):
        if episode.task not in done.tasks:
            done.tasks.append(episode.task)
        start = done.frames
        table = {name: _column(writer.features[name], values) for name, values in episode.values.items()}
        table["timestamp"] = (np.arange(episode.length) / fps).astype(np.float32)
        table["frame_index"] = np.arange(episode.length, dtype=np.int64)
        table["episode_index"] = np.full(episode.length, index, dtype=np.int64)
        table["index"] = np.arange(start, start + episode.length, dtype=np.int64)
        table["task_index"] = np.full(episode.length, done.tasks.index(episode.task), dtype=np.int64)
        row = {"episode_index": index, "tasks": [episode.task], "length": episode.length,
               "data/chunk_index": chunk, "data/file_index": number,
               "dataset_from_index": start, "dataset_to_index": start + episode.length}
        for key in S.numeric_features(info["features"]):
            if writer.global_statistics:
                done.numeric.add(key, table[key])
            row.update({f"stats/{key}/{stat}": value for stat, value in S.numeric_stats(table[key]).items()})
        done.rows.append(row)
        tables.append(table)
        done.frames += episode.length
    relative = info["data_path"].format(chunk_index=chunk, file_index=number)
    _write_data(info, tables, writer.root / relative)
    if any(episode.stamps for episode in held):
        import pandas as pd

        stamps = pd.concat([pd.DataFrame({name: np.asarray(v, dtype=np.int64) for name, v in e.stamps.items()})
                            for e in held], ignore_index=True)
        stamps.insert(0, "index", np.arange(done.frames - len(stamps), done.frames, dtype=np.int64))
        target = writer.root / source_stamps_path(relative)
        target.parent.mkdir(parents=True, exist_ok=True)
        write_table(stamps, target)
    for episode in held:
        episode.values, episode.stamps, episode.nbytes = {}, {}, 0
    done.data_files += 1


def _write_dataset(writer: EpisodeWriter) -> None:
    """The data files of the episodes not yet written, videos/ and meta/."""
    done = writer.written()
    if len(done.rows) < len(writer.episodes):
        _write_tables(writer, done)
    for key in (k for k, f in writer.features.items() if f["dtype"] == "video"):
        _write_videos(writer, done, key)
    write_meta_files(writer.root, info=done.info, tasks=done.tasks, rows=done.rows, numeric=done.numeric,
                     fps=writer.fps)


def _write_videos(writer: EpisodeWriter, done: _Written, key: str) -> None:
    """Camera `key`'s episode videos joined by stream copy, a new file each time one passes LeRobot's video
    file size (a long import would otherwise make one file of every hour it holds)."""
    from flywheel.algebra.video import Span, remux_spans
    from flywheel.lerobot_info import video_info

    info, fps = done.info, writer.fps
    groups = fill_files([episode.video(key).path.stat().st_size for episode in writer.episodes], VIDEO_FILE_BYTES)
    for file_index, members in enumerate(groups):
        chunk, number = divmod(file_index, info["chunks_size"])
        target = writer.root / info["video_path"].format(video_key=key, chunk_index=chunk, file_index=number)
        spans = [Span(writer.episodes[i].video(key).path, 0.0, writer.episodes[i].length / fps) for i in members]
        for index, placed in zip(members, remux_spans(spans, target)):
            video = writer.episodes[index].video(key)
            done.rows[index].update({
                f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": number,
                f"videos/{key}/from_timestamp": placed.start, f"videos/{key}/to_timestamp": placed.end,
                **{f"stats/{key}/{k}": v
                   for k, v in S.sampled_video_stats(video.sampled_counts, frames=video.sampled_frames).items()}})
        if file_index == 0:
            info["features"][key]["info"] = video_info(target)


def _write_data(info: dict[str, Any], tables: list[dict[str, np.ndarray | list]], data: Path) -> None:
    """The data file at `data`: every episode's columns, in LeRobot's order."""
    data.parent.mkdir(parents=True, exist_ok=True)
    columns = {name: [table[name] for table in tables] for name in stored_columns(info)}
    if all(isinstance(parts[0], np.ndarray) for parts in columns.values()):
        write_columns({name: np.concatenate(parts) for name, parts in columns.items()}, data)
        return
    import pandas as pd  # strings: pandas writes them, and the numbers beside them as cells

    frame = {name: np.concatenate(parts) if isinstance(parts[0], np.ndarray) and parts[0].ndim == 1
             else [cell for part in parts for cell in part] for name, parts in columns.items()}
    write_table(pd.DataFrame(frame), data)
