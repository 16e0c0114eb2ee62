"""Writing aligned frames as LeRobot episodes; the dataset is created on the first frame, when shapes are known."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError
from flywheel.importers.mapping import FeatureMapping, ImportMapping

MIN_VIDEO_SIDE = 32


@dataclass
class EpisodeWriter:
    """One LeRobot dataset being recorded from imported frames (videos encoded as frames arrive)."""

    root: Path
    mapping: ImportMapping
    image_features: set[str]
    dataset: Any = None
    frames: int = 0
    metadata: list[dict[str, Any]] = field(default_factory=list)

    def add(self, values: dict[str, np.ndarray], *, where: str) -> None:
        if self.dataset is None:
            self.dataset = self._create(values, where=where)
        frame = {name: value for name, value in values.items()}
        frame["task"] = self.mapping.task
        self.dataset.add_frame(frame)
        self.frames += 1

    def end_episode(self, metadata: dict[str, Any]) -> bool:
        """Save the episode in progress; False when it holds no frame."""
        if self.frames == 0:
            return False
        self.dataset.save_episode()
        self.metadata.append(metadata)
        self.frames = 0
        return True

    def discard(self) -> None:
        if self.dataset is not None and self.frames:
            self.dataset.clear_episode_buffer()
        self.frames = 0

    def finalize(self) -> int:
        if self.dataset is not None:
            self.dataset.finalize()
        return len(self.metadata)

    def _create(self, values: dict[str, np.ndarray], *, where: str):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        features = {spec.name: self._feature(spec, values[spec.name], where=where) for spec in self.mapping.features}
        fps = int(self.mapping.fps) if float(self.mapping.fps).is_integer() else self.mapping.fps
        return LeRobotDataset.create(repo_id="flywheel/import", fps=fps, features=features, root=self.root,
                                     use_videos=True, streaming_encoding=bool(self.image_features))

    def _feature(self, spec: FeatureMapping, value: np.ndarray | str, *, where: str) -> dict[str, Any]:
        if spec.name in self.image_features:
            if min(value.shape[:2]) < MIN_VIDEO_SIDE:
                # SVT-AV1 (LeRobot's default encoder) dies with a floating-point exception below this size
                raise InvalidDatasetError(
                    f"{where}: feature {spec.name}: frames of {value.shape[0]}x{value.shape[1]} are too small to encode "
                    f"(at least {MIN_VIDEO_SIDE} px a side); set resize = [H, W] in the mapping")
            return {"dtype": "video", "shape": tuple(value.shape), "names": ["height", "width", "channels"]}
        if isinstance(value, str):
            return {"dtype": "string", "shape": (1,), "names": None}
        names = None
        if all(source.names for source in spec.sources) and spec.shape is None:
            names = [name for source in spec.sources for name in source.names]
        return {"dtype": "float32", "shape": tuple(value.shape), "names": names}
