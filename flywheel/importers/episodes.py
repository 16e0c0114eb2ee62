"""The import's episode writer: features inferred from the mapping and the first frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError
from flywheel.importers.mapping import FeatureMapping, ImportMapping, Source
from flywheel.recording import MIN_VIDEO_SIDE, EpisodeWriter


@dataclass
class MappedEpisodeWriter(EpisodeWriter):
    mapping: ImportMapping | None = None
    image_features: set[str] = field(default_factory=set)
    joint_names: dict[Source, tuple[str, ...]] = field(default_factory=dict)  # JointState names, learned once

    def infer_features(self, values: dict[str, Any], *, where: str) -> dict[str, dict[str, Any]]:
        return {spec.name: self._feature(spec, values[spec.name], where=where) for spec in self.mapping.features}

    def end_episode(self, metadata: dict[str, Any], *, task: str | None = None) -> bool:
        return super().end_episode(metadata, task=task or self.mapping.task)

    def _feature(self, spec: FeatureMapping, value: Any, *, where: str) -> dict[str, Any]:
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
        parts = [source.names or self.joint_names.get(source) for source in spec.sources]
        if all(parts) and spec.shape is None:
            names = [name for part in parts for name in part]
        return {"dtype": "float32", "shape": tuple(np.shape(value)), "names": names}
