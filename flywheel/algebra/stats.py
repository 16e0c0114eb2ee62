"""Statistics of derived datasets, computed from the output's own frames the way LeRobot defines them.

Numeric features: per-episode and global statistics are recomputed from scratch with LeRobot's
`get_feature_stats` (same axes, same histogram quantiles), never averaged from parts. Video features:
LeRobot's per-episode statistics come from sampled decoded frames; an episode whose frames are
unchanged keeps them, a trimmed one is decoded and sampled again, and the global figures are pooled
with LeRobot's `aggregate_feature_stats` (exact for count, mean, std, min and max).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from flywheel.tables import dense

SKIPPED_DTYPES = ("string", "video", "image")


def numeric_features(features: Mapping[str, Mapping[str, Any]]) -> list[str]:
    return [key for key, f in features.items() if f["dtype"] not in SKIPPED_DTYPES]


def numeric_stats(array: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's statistics of one numeric feature over frames (axis 0), as compute_episode_stats does."""
    from lerobot.datasets.compute_stats import get_feature_stats

    return get_feature_stats(array, axis=0, keepdims=array.ndim == 1)


def video_stats_from_frames(frames: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image statistics from decoded uint8 frames (N, C, H, W), sampled as it samples."""
    from lerobot.datasets.compute_stats import auto_downsample_height_width, get_feature_stats, sample_indices

    sampled = np.stack([auto_downsample_height_width(frames[i]) for i in sample_indices(len(frames))])
    stats = get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in stats.items()}


def pooled(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    from lerobot.datasets.compute_stats import aggregate_feature_stats

    return aggregate_feature_stats([{k: dense(v) for k, v in s.items()} for s in stats])


def as_image_stats(stats: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Stored per-episode video statistics back into LeRobot's (C, 1, 1) shapes."""
    shaped = {}
    for key, value in stats.items():
        array = np.asarray(dense(value), dtype=np.float64)
        shaped[key] = array.reshape(-1) if key == "count" else array.reshape(-1, 1, 1)
    return shaped


def to_jsonable(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {feature: {k: np.asarray(v).tolist() for k, v in values.items()} for feature, values in stats.items()}
