"""Small, real LeRobot v3.0 datasets following the data contract (DESIGN.md §3), for the demo and tests."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from typing import TextIO
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flywheel.rig.features import OBJECT_POSE, POSE_NAMES

# the rig's names (its UR3e and XHand-like hand), so samples combine with what the rig records
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
HAND_JOINTS = (
    "thumb_rota1", "thumb_rota2", "thumb_bend",
    "index_abduction", "index_joint1", "index_joint2",
    "middle_joint1", "middle_joint2", "ring_joint1", "ring_joint2", "little_joint1", "little_joint2",
)
FINGERTIPS = ("thumb", "index", "middle", "ring", "little")
PICK_AND_PLACE = "pick up the object on the table and place it in the box"


@dataclass(frozen=True)
class SampleSpec:
    """Shape of a generated dataset; `seed` fixes every value."""

    episodes: int = 2
    frames_per_episode: int = 12
    fps: int = 30
    image_size: int = 32
    cameras: tuple[str, ...] = ("wrist",)
    seed: int = 0
    task: str = PICK_AND_PLACE
    tactile_grid: bool = False  # add the raw 5 x 10 x 12 x 3 taxel grid
    object_pose: bool = False  # add the rig's ground truth of the object's pose
    camera_dtype: str = "video"  # or "image": frames embedded in the data files (LeRobot's use_videos=False)
    files_size_mb: int | None = None  # LeRobot's size limit of data and video files (default 100 / 200 MB)
    chunks_size: int | None = None  # files per chunk folder (LeRobot's default 1000)
    camera_noise: int = 16  # amplitude of the cameras' per-pixel noise; 256 makes frames all but incompressible
    second_task: str | None = None  # the task of each episode's second half (LeRobot keeps a task per frame)


def contract_features(*, image_size: int, cameras: tuple[str, ...], tactile_grid: bool = False,
                      object_pose: bool = False, camera_dtype: str = "video") -> dict[str, dict]:
    """LeRobot feature specs for the arm-hand data contract."""
    joint_names = list(ARM_JOINTS + HAND_JOINTS)
    features: dict[str, dict] = {
        "observation.state": {"dtype": "float32", "shape": (18,), "names": joint_names},
        "observation.effort": {"dtype": "float32", "shape": (12,), "names": list(HAND_JOINTS)},
        "observation.tactile.force": {"dtype": "float32", "shape": (5, 3), "names": None},
        "action": {"dtype": "float32", "shape": (18,), "names": joint_names},
        "intervention": {"dtype": "int64", "shape": (1,), "names": None},
    }
    if tactile_grid:
        features["observation.tactile.grid"] = {"dtype": "float32", "shape": (5, 10, 12, 3), "names": None}
    if object_pose:
        features[OBJECT_POSE] = {"dtype": "float32", "shape": (len(POSE_NAMES),), "names": POSE_NAMES}
    for camera in cameras:
        features[f"observation.images.{camera}"] = {
            "dtype": camera_dtype,
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        }
    return features


def create_sample_dataset(root: Path, spec: SampleSpec = SampleSpec(), *, repo_id: str = "flywheel/sample") -> Path:
    """Write and finalize a LeRobot v3.0 dataset at `root` (which must not exist); returns `root`."""
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()  # LeRobot's per-episode bars are noise for a few sample frames
    rng = np.random.default_rng(spec.seed)
    dataset = LeRobotDataset.create(
        repo_id=repo_id,
        fps=spec.fps,
        features=contract_features(image_size=spec.image_size, cameras=spec.cameras, tactile_grid=spec.tactile_grid,
                                   object_pose=spec.object_pose, camera_dtype=spec.camera_dtype),
        root=root,
        robot_type="ur3e_xhand",
        use_videos=spec.camera_dtype == "video",
        video_backend="pyav",
    )
    if spec.files_size_mb is not None or spec.chunks_size is not None:  # a large dataset's layout, in small
        dataset.meta.update_chunk_settings(chunks_size=spec.chunks_size, data_files_size_in_mb=spec.files_size_mb,
                                           video_files_size_in_mb=spec.files_size_mb)
    for _ in range(spec.episodes):
        state = rng.uniform(-1.0, 1.0, size=18).astype(np.float32)
        for frame_index in range(spec.frames_per_episode):
            state = (state + rng.normal(0.0, 0.02, size=18)).astype(np.float32)
            frame = {
                "observation.state": state,
                "observation.effort": rng.normal(0.0, 0.5, size=12).astype(np.float32),
                "observation.tactile.force": rng.uniform(0.0, 15.0, size=(5, 3)).astype(np.float32),
                "action": (state + rng.normal(0.0, 0.01, size=18)).astype(np.float32),
                "intervention": np.array([int(frame_index % 5 == 0)], dtype=np.int64),
                "task": spec.second_task if spec.second_task and frame_index >= spec.frames_per_episode // 2
                else spec.task,
            }
            if spec.object_pose:
                position = rng.uniform(-0.3, 0.3, size=3)
                frame[OBJECT_POSE] = np.concatenate([position, [0.0, 0.0, 0.0, 1.0]]).astype(np.float32)
            if spec.tactile_grid:
                frame["observation.tactile.grid"] = rng.uniform(0.0, 1.5, size=(5, 10, 12, 3)).astype(np.float32)
            for camera in spec.cameras:
                frame[f"observation.images.{camera}"] = _camera_frame(rng, spec.image_size, frame_index,
                                                                      noise=spec.camera_noise)
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return Path(root)


def _camera_frame(rng: np.random.Generator, size: int, frame_index: int, *, noise: int = 16) -> np.ndarray:
    """A smooth moving gradient plus noise: compressible like a camera image, different every frame."""
    ys, xs = np.mgrid[0:size, 0:size]
    base = np.stack([(xs * 4 + frame_index * 3) % 256, (ys * 4) % 256, ((xs + ys) * 2) % 256], axis=-1)
    noise = rng.integers(0, noise, size=(size, size, 3))
    return np.clip(base + noise, 0, 255).astype(np.uint8)


@contextmanager
def quiet_native_stderr(fds: tuple[int, ...] = (2,)) -> Iterator[TextIO]:
    """Silence what native code prints straight to file descriptors (SVT-AV1's banner on 2; pybullet's EGL
    and build notes on 1); Python errors still raise. Yields a stream to the real stderr, for progress lines."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as devnull:
            for fd in fds:
                os.dup2(devnull.fileno(), fd)
            original = saved[fds.index(2)] if 2 in fds else None
            with os.fdopen(os.dup(original), "w", buffering=1) if original is not None else open(os.devnull, "w") as real:
                yield real
    finally:
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)
