"""`flywheel resample --interpolate`: any whole frame rate, up or down, by re-timing each episode.

Output frame j of an episode sits at time j / F, i.e. at the fractional source frame j * source_fps / F.
Floating-point features are interpolated linearly between the two source frames around it; integer, boolean
and text features, and camera frames, take the nearest source frame (halfway goes to the later one). The
output spans the source episode's time: its last frame is at or before the source's last. Camera frames
are decoded and re-encoded with the source's codec; their statistics are LeRobot's recording-time ones,
over the frames handed to the encoder.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flywheel.algebra.append import commit_written
from flywheel.algebra.decode import iter_frames
from flywheel.algebra.source import SourceVersion
from flywheel.dataset_files import LEROBOT_COLUMNS
from flywheel.episode_meta import remap_frame_ranges
from flywheel.errors import UsageError
from flywheel.progress import progress_bar
from flywheel.recording import EpisodeWriter
from flywheel.store.records import Lineage
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, staging
from flywheel.store.store import Store
from flywheel.video_codecs import VIDEO_CODECS, video_codec

POSITIONAL = LEROBOT_COLUMNS  # LeRobot writes these itself


@dataclass(frozen=True)
class Timeline:
    """Where each output frame of one episode sits among its source frames (fractional, ascending)."""

    positions: np.ndarray

    @classmethod
    def of(cls, length: int, *, source_fps: float, target_fps: float) -> Timeline:
        ratio = source_fps / target_fps
        count = int(np.floor((length - 1) / ratio + 1e-9)) + 1
        return cls(np.arange(count) * ratio)

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def nearest(self) -> np.ndarray:
        return np.floor(self.positions + 0.5).astype(np.int64)

    def interpolate(self, values: np.ndarray, *, names: Sequence[str] | None = None) -> np.ndarray:
        """`values` (source frames first) at the output frames, linearly between neighbours, in their dtype.

        Where `names` holds a quaternion (consecutive names ending in qx, qy, qz, qw), that block is
        interpolated spherically instead, so the rotation stays a unit quaternion.
        """
        below = np.floor(self.positions + 1e-9).astype(np.int64)
        above = np.minimum(below + 1, len(values) - 1)
        weight = (self.positions - below).reshape(-1, *([1] * (values.ndim - 1)))
        start, end = values[below].astype(np.float64), values[above].astype(np.float64)
        blended = (1 - weight) * start + weight * end
        for first in quaternion_blocks(names, width=values.shape[1]) if values.ndim == 2 else []:
            block = slice(first, first + 4)
            # a zero quaternion (no pose recorded) has no rotation to follow: it stays blended linearly
            held = (np.linalg.norm(start[:, block], axis=1) > 0) & (np.linalg.norm(end[:, block], axis=1) > 0)
            blended[held, block] = slerp(start[held, block], end[held, block], weight[held, 0])
        return blended.astype(values.dtype)


def quaternion_blocks(names: Sequence[str] | dict | None, *, width: int) -> list[int]:
    """Where each quaternion (names ending in qx, qy, qz, qw, in that order) starts among a vector feature's
    `width` `names` (LeRobot also writes them as {"motors": [...]})."""
    if isinstance(names, dict):
        names = next(iter(names.values())) if len(names) == 1 else None
    names = list(names or [])
    if len(names) != width:
        return []
    return [i for i in range(len(names) - 3)
            if all(str(names[i + k]).endswith(axis) for k, axis in enumerate(("qx", "qy", "qz", "qw")))]


def slerp(start: np.ndarray, end: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) a fraction `weight` (N,) of the shorter way from `start` to `end`."""
    start = start / np.linalg.norm(start, axis=1, keepdims=True)
    end = end / np.linalg.norm(end, axis=1, keepdims=True)
    dot = np.sum(start * end, axis=1)
    end = np.where(dot[:, None] < 0, -end, end)  # q and -q are one rotation: go the short way
    angle = np.arccos(np.clip(np.abs(dot), -1.0, 1.0))
    sine = np.sin(angle)
    close = sine < 1e-9  # the same rotation: any blend is it
    safe = np.where(close, 1.0, sine)
    a = np.where(close, 1 - weight, np.sin((1 - weight) * angle) / safe)
    b = np.where(close, weight, np.sin(weight * angle) / safe)
    blended = a[:, None] * start + b[:, None] * end
    return blended / np.linalg.norm(blended, axis=1, keepdims=True)


def interpolated_version(store: Store, source: SourceVersion, *, fps: int, into: str, message: str = "",
                         user: str = "") -> CommitResult:
    """A new version of `into` holding every episode of `source` re-timed to `fps`."""
    validate_name(into)
    features = recorded_features(source)
    codec = _source_codec(source)
    if source.video_keys:
        video_codec(codec).check_rate(fps, what=f"--fps {fps}")
    with staging(store) as area:
        writer = EpisodeWriter(area.path, fps, features=features, codec=codec, robot_type=source.info.get("robot_type"))
        frames = sum(record.length for record in source.records.values())
        try:
            rows = _EpisodeRows(source)
            with progress_bar(total=frames, description=f"re-timing {source.label}", enabled=store.progress,
                              unit="frame") as advance:
                for index in sorted(source.records):
                    _write_episode(writer, source, index, rows.of(index), fps=fps)
                    writer.write_held()  # a long dataset re-timed in bounded memory
                    advance(source.records[index].length)
        except BaseException:
            writer.discard()
            raise
        writer.finalize()
        params = {"source": str(source.version.key), "fps": fps, "interpolate": True}
        lineage = Lineage(operation="resample", params=params, message=message, user=user)
        return commit_written(store, area, into, metadata=writer.metadata, lineage=lineage, parents=[source.version],
                              summaries=writer.summaries)


def recorded_features(source: SourceVersion) -> dict[str, dict[str, Any]]:
    """The source's features as a recording declares them: without LeRobot's positional columns, shapes as tuples."""
    features = {}
    for key, feature in source.info["features"].items():
        if key in POSITIONAL:
            continue
        if feature["dtype"] == "image":
            raise UsageError(f"{source.label}: camera {key} is stored as images in the data files; --interpolate "
                             "re-times cameras stored as video")
        features[key] = {**feature, "shape": tuple(feature["shape"])}
        if feature["dtype"] == "video" and feature.get("names") and feature["names"][0] == "channels":
            channels, height, width = feature["shape"]  # frames are handed to the encoder as (H, W, C)
            features[key].update(shape=(height, width, channels), names=["height", "width", "channels"])
    return features


def _source_codec(source: SourceVersion) -> str:
    codecs = {key: source.info["features"][key].get("info", {}).get("video.codec") for key in source.video_keys}
    for key, codec in codecs.items():
        if codec not in VIDEO_CODECS:
            raise UsageError(f"{source.label}: camera {key} is encoded as {codec!r}, which Flywheel cannot re-encode "
                             f"({', '.join(VIDEO_CODECS)}); resample to a rate that divides "
                             f"{source.info['fps']:g} fps instead (no re-encoding)")
    if len(set(codecs.values())) > 1:
        raise UsageError(f"{source.label}: cameras use different codecs ({codecs}); --interpolate re-encodes all "
                         "with one")
    return next(iter(codecs.values()), "av1")


def _write_episode(writer: EpisodeWriter, source: SourceVersion, index: int, rows: dict[str, np.ndarray], *,
                   fps: int) -> None:
    record = source.records[index]
    if len(record.tasks) != 1:
        raise UsageError(f"{source.label} episode {index} has {len(record.tasks)} tasks; --interpolate re-times "
                         "episodes of one task (split the others off first, e.g. with flywheel trim)")
    timeline = Timeline.of(record.length, source_fps=float(source.info["fps"]), target_fps=fps)
    features = source.info["features"]
    values = {key: timeline.interpolate(column, names=features[key].get("names"))
              if np.issubdtype(column.dtype, np.floating) else column[timeline.nearest] for key, column in rows.items()}
    cameras = {key: _frames_at(source, key, index, timeline.nearest) for key in source.video_keys}
    where = f"{source.label} episode {index}"
    for j in range(len(timeline)):
        frame = {key: column[j] for key, column in values.items()}
        frame.update({key: next(frames) for key, frames in cameras.items()})
        writer.add(frame, where=where)
    writer.end_episode(remap_frame_ranges(record.metadata, timeline.positions), task=record.tasks[0])


class _EpisodeRows:
    """Episodes' non-video, non-positional columns, in frame order, shaped as declared; each data file is read
    once while its episodes are asked for in turn."""

    def __init__(self, source: SourceVersion) -> None:
        self.source = source
        self._path: str | None = None
        self._table = self._codes = None

    def of(self, index: int) -> dict[str, np.ndarray]:
        from flywheel.tables import column_values, read_arrow_backed

        path = self.source.data_path(index)
        if path != self._path:
            self._table = read_arrow_backed(self.source.root / path)
            self._codes, self._path = column_values(self._table["episode_index"]), path
        mine = self._table[self._codes == index]
        mine = mine.iloc[np.argsort(column_values(mine["frame_index"]), kind="stable")]
        rows = {}
        for key, feature in self.source.info["features"].items():
            if key in POSITIONAL or feature["dtype"] in ("video", "image"):
                continue
            if feature["dtype"] == "string":
                rows[key] = np.asarray(mine[key].tolist(), dtype=object)
                continue
            rows[key] = column_values(mine[key]).astype(feature["dtype"], copy=False).reshape(len(mine), *feature["shape"])
        return rows


def _frames_at(source: SourceVersion, key: str, index: int, picks: np.ndarray) -> Iterator[np.ndarray]:
    """Camera `key`'s decoded source frames `picks` (non-decreasing), in order, one at a time."""
    start, _ = source.video_span(key, index)
    decoded = iter_frames(source.root / source.video_path(key, index), start, int(picks[-1]) + 1,
                          fps=float(source.info["fps"]))
    current, at = None, -1
    for wanted in picks:
        while at < wanted:
            current, at = next(decoded), at + 1
        yield current
