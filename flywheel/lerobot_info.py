"""What a new LeRobot v3.0 dataset's `meta/info.json` holds, and the AV1 settings LeRobot records with.

LeRobot keeps these in `lerobot.datasets.utils` and `lerobot.datasets.video_utils`, which import torch,
torchvision and HF datasets (2.8 s of a 4.3 s `flywheel import` here). Writing a dataset needs none of that,
so the few values live here; `tests/test_lerobot_info.py` holds each equal to LeRobot 0.4.4's own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

DEFAULT_FEATURES: dict[str, dict[str, Any]] = {  # the positional columns every LeRobot dataset has
    "timestamp": {"dtype": "float32", "shape": (1,), "names": None},
    "frame_index": {"dtype": "int64", "shape": (1,), "names": None},
    "episode_index": {"dtype": "int64", "shape": (1,), "names": None},
    "index": {"dtype": "int64", "shape": (1,), "names": None},
    "task_index": {"dtype": "int64", "shape": (1,), "names": None},
}
AV1_OPTIONS = {"g": "2", "crf": "30", "preset": "12"}  # LeRobot's libsvtav1 recording settings
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def empty_dataset_info(codebase_version: str, fps: int, features: dict[str, Any], *, use_videos: bool,
                       robot_type: str | None = None) -> dict[str, Any]:
    """info.json of a dataset with no episode yet, key for key as LeRobot's `create_empty_dataset_info`."""
    return {
        "codebase_version": codebase_version, "robot_type": robot_type,
        "total_episodes": 0, "total_frames": 0, "total_tasks": 0,
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB, "fps": fps, "splits": {},
        "data_path": DATA_PATH, "video_path": VIDEO_PATH if use_videos else None, "features": features,
    }


def video_info(path: Path) -> dict[str, Any]:
    """A video file's `info` entry for info.json, key for key as LeRobot's `get_video_info` gives it for the
    files Flywheel writes (one video stream, no audio)."""
    import av

    with av.open(str(path), "r") as container:
        if not container.streams.video:
            return {}
        stream = container.streams.video[0]
        found = {"video.height": stream.height, "video.width": stream.width,
                 "video.codec": stream.codec.canonical_name, "video.pix_fmt": stream.pix_fmt,
                 "video.is_depth_map": False, "video.fps": int(stream.base_rate),
                 "video.channels": _pixel_channels(stream.pix_fmt)}
        if container.streams.audio:  # never written here; LeRobot would describe it
            raise ValueError(f"{path}: has an audio stream, which Flywheel does not write")
    return {**found, "has_audio": False}


def _pixel_channels(pix_fmt: str) -> int:
    if any(kind in pix_fmt for kind in ("gray", "depth", "monochrome")):
        return 1
    if "rgba" in pix_fmt or "yuva" in pix_fmt:
        return 4
    if "rgb" in pix_fmt or "yuv" in pix_fmt:
        return 3
    raise ValueError(f"unknown pixel format {pix_fmt!r}")
