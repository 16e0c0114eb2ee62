"""`flywheel episodes show`: one episode of a version, what it holds and when a human had control.

Reads only that episode: its row of LeRobot's episode table (statistics included), its rows of one data
file, and, for pictures, the few video frames asked for.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.algebra.compat import value_names
from flywheel.algebra.source import SourceVersion
from flywheel.dataset_files import CAMERA_DTYPES, LEROBOT_COLUMNS
from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.store.records import EpisodeRecord
from flywheel.store.store import Store

INTERVENTION = "intervention"
BOOKKEEPING = LEROBOT_COLUMNS
PLOTTED_VALUES_MAX = 64  # lines in one panel beyond which a plot says nothing


@dataclass(frozen=True)
class FeatureSummary:
    """One feature of the episode: its schema and the episode's stored statistics (per value)."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    names: list[str] | None
    stats: dict[str, np.ndarray]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape)) if self.dtype not in CAMERA_DTYPES else 0

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "dtype": self.dtype, "shape": list(self.shape), "names": self.names,
                "stats": {stat: np.asarray(value).tolist() for stat, value in self.stats.items()}}


@dataclass(frozen=True)
class VideoClip:
    """Where one camera's frames of the episode are: a file of the version and a span in it."""

    key: str
    path: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class EpisodeView:
    """An episode of a stored version, with the frame spans in which `intervention` was set."""

    version: str
    root: Path
    record: EpisodeRecord
    fps: float
    data_path: str
    features: list[FeatureSummary]
    videos: list[VideoClip]
    interventions: list[tuple[int, int]] | None

    @property
    def numeric(self) -> list[str]:
        """Features that can be plotted over time (not video, not LeRobot's bookkeeping columns)."""
        return [f.name for f in self.features if f.dtype not in (*CAMERA_DTYPES, "string") and f.name not in BOOKKEEPING]

    def feature(self, name: str) -> FeatureSummary:
        return next(f for f in self.features if f.name == name)

    def to_json(self) -> dict[str, Any]:
        return {"version": self.version, **self.record.to_json(), "fps": self.fps, "data_path": self.data_path,
                "features": [f.to_json() for f in self.features],
                "videos": [{"key": v.key, "path": v.path, "from_timestamp": v.start_s, "to_timestamp": v.end_s}
                           for v in self.videos],
                "intervention_spans": None if self.interventions is None else [list(s) for s in self.interventions]}


def episode_view(store: Store, reference: str, *, episode: int) -> EpisodeView:
    """What `flywheel episodes show REF --episode N` prints."""
    source = SourceVersion(store, store.resolve(reference))
    if episode not in source.records:
        count = len(source.records)
        raise UsageError(f"--episode {episode}: {source.label} has episodes 0..{count - 1}; "
                         f"list them with `flywheel episodes {source.label}`")
    position = source.episode_positions[episode]
    features = [_summary(source, name, spec, position) for name, spec in source.info["features"].items()]
    videos = [VideoClip(key, source.video_path(key, episode), *source.video_span(key, episode)) for key in source.video_keys]
    view = EpisodeView(version=source.label, root=source.root, record=source.records[episode],
                       fps=float(source.info["fps"]), data_path=source.data_path(episode), features=features,
                       videos=videos, interventions=None)
    if INTERVENTION not in source.info["features"]:
        return view
    flags = episode_signals(view, [INTERVENTION])[INTERVENTION].any(axis=1)
    return dataclasses.replace(view, interventions=true_spans(flags))


def episode_signals(view: EpisodeView, names: Sequence[str]) -> dict[str, np.ndarray]:
    """The episode's values of numeric features, one (frames, values) array each, in frame order."""
    from flywheel.tables import column_values, read_arrow_backed

    table = read_arrow_backed(view.root / view.data_path, columns=["episode_index", "frame_index", *names])
    rows = table[(table["episode_index"] == view.record.index).to_numpy(dtype=bool)]
    rows = rows.sort_values("frame_index", kind="stable")
    if len(rows) != view.record.length:
        raise InvalidDatasetError(f"{view.version}: {view.data_path} holds {len(rows)} frames of episode "
                                  f"{view.record.index}, its record {view.record.length}; run `flywheel datasets verify`")
    return {name: np.asarray(column_values(rows[name]), dtype=np.float64).reshape(len(rows), -1) for name in names}


def checked_plot_features(view: EpisodeView, requested: Sequence[str] | None) -> list[str]:
    """The features a plot draws: those asked for, else every numeric one small enough to read as lines."""
    numeric = view.numeric
    if requested is None:
        return [name for name in numeric if name != INTERVENTION and view.feature(name).size <= PLOTTED_VALUES_MAX]
    known = {f.name for f in view.features}
    for name in requested:
        if name not in known:
            raise UsageError(f"--features {name!r}: {view.version} has no such feature; "
                             f"numeric features: {', '.join(numeric)}")
        if name not in numeric:
            dtype = view.feature(name).dtype
            raise UsageError(f"--features {name!r} is {_article(dtype)} {dtype} feature, not plotted over time "
                             "(camera frames are drawn with --frames)")
        if view.feature(name).size > PLOTTED_VALUES_MAX:
            raise UsageError(f"--features {name!r} has {view.feature(name).size} values per frame; a plot draws at "
                             f"most {PLOTTED_VALUES_MAX}")
    return list(requested)


def sampled_frame_indices(length: int, count: int) -> list[int]:
    """`count` frame indices spread evenly over an episode, first and last included."""
    if count <= 0 or length <= 0:
        return []
    if count >= length:
        return list(range(length))
    return sorted({round(k * (length - 1) / (count - 1)) for k in range(count)} if count > 1 else {0})


def episode_frames(view: EpisodeView, *, count: int) -> dict[str, list[tuple[int, np.ndarray]]]:
    """`count` decoded frames per camera, spread over the episode: {camera: [(frame index, (H, W, 3) uint8)]}."""
    from flywheel.algebra.decode import iter_frames

    picked = sampled_frame_indices(view.record.length, count)
    frames: dict[str, list[tuple[int, np.ndarray]]] = {}
    for clip in view.videos:
        path = view.root / clip.path
        frames[clip.key] = [(index, next(iter_frames(path, clip.start_s + index / view.fps, 1, fps=view.fps)))
                            for index in picked]
    for feature in view.features:
        if feature.dtype == "image":
            frames[feature.name] = list(zip(picked, _stored_images(view, feature.name, picked)))
    return frames


def _stored_images(view: EpisodeView, key: str, picked: Sequence[int]) -> list[np.ndarray]:
    """Frames `picked` of a camera stored as images in the data file, decoded to (H, W, 3) uint8."""
    from flywheel.dataset_files import encoded_images
    from flywheel.frame_pixels import decode_image
    from flywheel.tables import read_arrow_backed

    table = read_arrow_backed(view.root / view.data_path, columns=["episode_index", "frame_index", key])
    rows = table[(table["episode_index"] == view.record.index).to_numpy(dtype=bool)].sort_values("frame_index",
                                                                                                 kind="stable")
    return [decode_image(encoded) for encoded in encoded_images(rows[key].iloc[list(picked)], label=view.version,
                                                                 key=key)]


def true_spans(flags: np.ndarray) -> list[tuple[int, int]]:
    """The [start, end) runs of True in a boolean sequence."""
    padded = np.concatenate([[False], np.asarray(flags, dtype=bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return [(int(start), int(end)) for start, end in zip(edges[::2], edges[1::2])]


def _summary(source: SourceVersion, name: str, spec: dict[str, Any], position: int) -> FeatureSummary:
    stats: dict[str, np.ndarray] = {}
    for stat, column in source.stats_columns.get(name, {}).items():
        values = source.column_values(column)
        if values is not None and stat in ("min", "max", "mean", "std"):
            stats[stat] = np.asarray(values[position])
    names = spec.get("names")  # the value names, also in the {"motors": [...]} form; else axis names as stored
    names = value_names(spec) or (list(names) if isinstance(names, list) else None)
    return FeatureSummary(name=name, dtype=str(spec["dtype"]), shape=tuple(int(n) for n in spec.get("shape") or ()),
                          names=names, stats=stats)


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"
