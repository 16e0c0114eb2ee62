"""Writing frames as they arrive into a LeRobot v3.0 dataset (imports and rig sessions).

Rows are buffered per episode (numbers are small); each camera is encoded by its own thread with
LeRobot's encoder and options, fed through a bounded queue that blocks when full, so nothing is ever
dropped (LeRobot's recording-time encoder drops frames when its queue is full, which suits a live robot,
not an import or a simulation that can wait). At the end the episode videos are joined by stream copy
and the tables written as the dataset operations write them.
"""

from __future__ import annotations

import queue
import shutil
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.algebra import stats as S
from flywheel.dataset_files import stored_columns, write_meta_files, write_table
from flywheel.errors import InvalidDatasetError

MIN_VIDEO_SIDE = 32
QUEUE_FRAMES = 8
SCRATCH = ".episode-videos"


@dataclass
class _Camera:
    thread: Any
    frames: queue.Queue
    results: queue.Queue
    stop: threading.Event
    path: Path


@dataclass
class _Episode:
    values: dict[str, list]
    videos: dict[str, tuple[Path, dict | None]]
    metadata: dict[str, Any]
    length: int
    task: str


@dataclass
class EpisodeWriter:
    """One dataset being written into `root`; `features` as LeRobot declares them (video for cameras)."""

    root: Path
    fps: int | float
    features: dict[str, dict[str, Any]] | None = None
    frames: int = 0
    episodes: list[_Episode] = field(default_factory=list)
    _values: dict[str, list] = field(default_factory=dict)
    _cameras: dict[str, _Camera] = field(default_factory=dict)

    @property
    def metadata(self) -> list[dict[str, Any]]:
        return [episode.metadata for episode in self.episodes]

    def __post_init__(self) -> None:
        self.fps = int(self.fps) if float(self.fps).is_integer() else self.fps

    def infer_features(self, values: dict[str, Any], *, where: str) -> dict[str, dict[str, Any]]:
        raise InvalidDatasetError(f"{where}: the dataset's features were not declared")

    def add(self, values: dict[str, Any], *, where: str) -> None:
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
        self.frames += 1

    def _feed(self, name: str, image: np.ndarray, *, where: str) -> None:
        if tuple(image.shape) != self.features[name]["shape"]:
            raise InvalidDatasetError(f"{where}: camera {name} changed size to {image.shape[:2]}; set resize = [H, W]")
        camera = self._cameras.get(name) or self._start_camera(name)
        while True:
            if not camera.thread.is_alive():
                raise InvalidDatasetError(f"{where}: the video encoder for {name} stopped ({self._error(camera)})")
            try:
                camera.frames.put(image, timeout=1.0)  # blocks while the encoder is behind: nothing is dropped
                return
            except queue.Full:
                continue

    def _start_camera(self, name: str) -> _Camera:
        from lerobot.datasets.video_utils import _CameraEncoderThread

        path = self.root / SCRATCH / name / f"episode-{len(self.episodes):06d}.mp4"
        frames, results, stop = queue.Queue(maxsize=QUEUE_FRAMES), queue.Queue(maxsize=1), threading.Event()
        thread = _CameraEncoderThread(video_path=path, fps=self.fps, vcodec="libsvtav1", pix_fmt="yuv420p", g=2,
                                      crf=30, preset=None, frame_queue=frames, result_queue=results, stop_event=stop)
        thread.start()
        self._cameras[name] = _Camera(thread, frames, results, stop, path)
        return self._cameras[name]

    @staticmethod
    def _error(camera: _Camera) -> str:
        try:
            status, data = camera.results.get_nowait()
            return str(data) if status == "error" else "no error reported"
        except queue.Empty:
            return "no error reported"

    def _finish_cameras(self) -> dict[str, tuple[Path, dict | None]]:
        finished = {}
        for name, camera in self._cameras.items():
            camera.frames.put(None)
            camera.thread.join()
            status, data = camera.results.get()
            if status == "error":
                raise InvalidDatasetError(f"encoding {name} failed: {data}")
            finished[name] = (camera.path, data)
        self._cameras = {}
        return finished

    def end_episode(self, metadata: dict[str, Any], *, task: str) -> bool:
        """Keep the episode in progress; False when it holds no frame."""
        if self.frames == 0:
            return False
        self.episodes.append(_Episode(self._values, self._finish_cameras(), metadata, self.frames, task))
        self._values, self.frames = {}, 0
        return True

    def discard(self) -> None:
        for camera in self._cameras.values():
            camera.stop.set()
            camera.thread.join()
            camera.path.unlink(missing_ok=True)
        self._cameras, self._values, self.frames = {}, {}, 0

    def drop_since(self, count: int) -> None:
        """Forget the episodes kept after the first `count` (a file that turned out bad or already imported)."""
        for episode in self.episodes[count:]:
            for path, _ in episode.videos.values():
                path.unlink(missing_ok=True)
        del self.episodes[count:]

    def finalize(self) -> int:
        """Write the dataset's files; the number of episodes."""
        if self.episodes:
            _write_dataset(self)
        shutil.rmtree(self.root / SCRATCH, ignore_errors=True)
        return len(self.episodes)


def _video_stats(episode: _Episode, key: str, fps: float) -> dict[str, Any]:
    """LeRobot's per-episode image statistics, as its encoder thread computed them; it computes none for an
    episode of one frame, which is then decoded and measured the way LeRobot samples frames."""
    path, stats = episode.videos[key]
    if stats is None:
        from flywheel.algebra.decode import decode_range

        return S.video_stats_from_frames(decode_range(path, 0.0, episode.length, fps=float(fps)))
    return {k: v if k == "count" else np.squeeze(v.reshape(1, -1, 1, 1) / 255.0, axis=0) for k, v in stats.items()}


def _column(feature: dict[str, Any], values: list) -> Any:
    """LeRobot keeps one-element features as scalars, everything else as arrays."""
    if feature["dtype"] != "string" and tuple(feature["shape"]) == (1,):
        return np.asarray(values, dtype=np.dtype(feature["dtype"])).reshape(-1)
    return values


def _write_dataset(writer: EpisodeWriter) -> None:
    """data/, videos/ and meta/ for the kept episodes."""
    import pandas as pd
    from lerobot.datasets.utils import DEFAULT_FEATURES, create_empty_dataset_info
    from lerobot.datasets.video_utils import get_video_info

    from flywheel.algebra.video import Span, remux_spans
    from flywheel.lerobot_format import SUPPORTED_CODEBASE_VERSIONS

    root, fps = writer.root, writer.fps
    info = create_empty_dataset_info(SUPPORTED_CODEBASE_VERSIONS[0], fps, {**writer.features, **DEFAULT_FEATURES},
                                     use_videos=True)
    tasks = list(dict.fromkeys(episode.task for episode in writer.episodes))
    rows, tables, numeric, start = [], [], {}, 0
    for index, episode in enumerate(writer.episodes):
        table = pd.DataFrame({name: _column(writer.features[name], values) for name, values in episode.values.items()})
        table["timestamp"] = (np.arange(episode.length) / fps).astype(np.float32)
        table["frame_index"] = np.arange(episode.length, dtype=np.int64)
        table["episode_index"] = index
        table["index"] = np.arange(start, start + episode.length, dtype=np.int64)
        table["task_index"] = tasks.index(episode.task)
        row = {"episode_index": index, "tasks": [episode.task], "length": episode.length,
               "data/chunk_index": 0, "data/file_index": 0,
               "dataset_from_index": start, "dataset_to_index": start + episode.length}
        for key in S.numeric_features(info["features"]):
            values = np.stack([np.asarray(v) for v in table[key]]) if table[key].dtype == object else table[key].to_numpy()
            numeric.setdefault(key, []).append(values)
            row.update({f"stats/{key}/{stat}": value for stat, value in S.numeric_stats(values).items()})
        rows.append(row)
        tables.append(table)
        start += episode.length
    data = root / info["data_path"].format(chunk_index=0, file_index=0)
    data.parent.mkdir(parents=True, exist_ok=True)
    write_table(pd.concat(tables, ignore_index=True)[stored_columns(info)], data)
    for key in (k for k, f in writer.features.items() if f["dtype"] == "video"):
        target = root / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)
        spans = [Span(e.videos[key][0], 0.0, e.length / fps) for e in writer.episodes]
        for row, episode, placed in zip(rows, writer.episodes, remux_spans(spans, target)):
            row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                        f"videos/{key}/from_timestamp": placed.start, f"videos/{key}/to_timestamp": placed.end})
            row.update({f"stats/{key}/{k}": v for k, v in _video_stats(episode, key, fps).items()})
        info["features"][key]["info"] = get_video_info(target)
    write_meta_files(root, info=info, tasks=tasks, rows=rows, numeric=numeric, fps=fps)
