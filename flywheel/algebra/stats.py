"""Statistics of derived datasets, computed from the output's own frames the way LeRobot defines them.

Numeric features: per-episode and global statistics are recomputed from scratch with LeRobot's
`get_feature_stats` (same axes, same histogram quantiles), never averaged from parts; their mean and std
are the values' own, from float64 sums (`mean_and_std`: LeRobot's float32 sums lose them). Camera features,
stored as video or as images in the data files: LeRobot's per-episode statistics come from sampled
frames; an episode whose frames are unchanged keeps them, a trimmed or resampled one is decoded and
sampled again, and the global figures are pooled with LeRobot's `aggregate_feature_stats` (exact for
count, mean, std, min and max).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from flywheel.lerobot_stats import compute_stats
from flywheel.tables import dense

SKIPPED_DTYPES = ("string", "video", "image")


def numeric_features(features: Mapping[str, Mapping[str, Any]]) -> list[str]:
    return [key for key, f in features.items() if f["dtype"] not in SKIPPED_DTYPES]


def numeric_stats(array: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's statistics of one numeric feature over frames (axis 0), as compute_episode_stats does, with
    the mean and std of the values themselves (`mean_and_std`).

    LeRobot reduces an n-d feature's frames over every axis but the last (a (5, 3) feature has (3,)
    statistics), except for a single frame, whose statistics keep the feature's shape: one such episode would
    then not combine with the others (its table cannot be written), so a single frame is reduced the same way.
    """
    get_feature_stats = compute_stats().get_feature_stats
    array = np.asarray(array)
    with warnings.catch_warnings():  # numpy's histogram of a bool feature (next.done) warns on every episode
        warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
        if array.ndim > 2 and len(array) == 1:
            stats = {**get_feature_stats(array.reshape(-1, array.shape[-1]), axis=0, keepdims=False),
                     "count": np.array([1])}
        else:
            stats = get_feature_stats(array, axis=0, keepdims=array.ndim == 1)
    mean, mean_of_squares = channel_moments(array.reshape(-1, array.shape[-1] if array.ndim > 1 else 1))
    mean, std = mean_and_std(mean, mean_of_squares, low=np.reshape(stats["min"], -1), high=np.reshape(stats["max"], -1))
    return {**stats, "mean": mean.reshape(np.shape(stats["mean"])), "std": std.reshape(np.shape(stats["std"]))}


def channel_moments(channels: np.ndarray, *, step: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each channel's (column's) mean and mean of squares, summed in float64 (`step` rows at a time)."""
    count, width = channels.shape
    total, squares = np.zeros(width), np.zeros(width)
    step = step or max(1, count)
    for start in range(0, count, step):
        wide = channels[start:start + step].astype(np.float64)
        total += wide.sum(axis=0)
        squares += (wide * wide).sum(axis=0)
    return total / max(1, count), squares / max(1, count)


def mean_and_std(mean: np.ndarray, mean_of_squares: np.ndarray, *, low: np.ndarray,
                 high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each channel's mean and std from float64 moments; a constant channel's exactly (its value, 0).

    LeRobot takes E[x²] - E[x]² from sums in the data's dtype: for float32 joint angles near ±π/2 that
    move by a milliradian that difference is rounding, and its std comes out 0 (or several times too
    large), which normalisation then divides by. In float64 it keeps about nine digits there.
    """
    constant = np.asarray(low) == np.asarray(high)
    std = np.sqrt(np.maximum(0.0, mean_of_squares - mean * mean))
    return np.where(constant, np.asarray(low, dtype=np.float64), mean), np.where(constant, 0.0, std)


def video_stats_from_frames(frames: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image statistics from decoded uint8 frames (N, C, H, W), sampled as it samples."""
    from flywheel.frame_pixels import value_counts

    return video_stats_from_counts(np.stack([value_counts(frame.transpose(1, 2, 0)) for frame in frames]))


def video_stats_from_counts(counts: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image statistics from each frame's value counts (N, C, 256)."""
    sampled = compute_stats().sample_indices(len(counts))
    return sampled_video_stats(counts[sampled].sum(axis=0), frames=len(sampled))


def image_stats_from_encoded(images: Sequence[bytes]) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image statistics of an episode's encoded images (PNG or JPEG bytes, as an image
    feature's data column holds them): only the frames LeRobot samples are decoded."""
    from flywheel.frame_pixels import decode_image, value_counts

    sampled = compute_stats().sample_indices(len(images))
    counts = sum(value_counts(decode_image(images[index])) for index in sampled)
    return sampled_video_stats(counts, frames=len(sampled))


def sampled_video_stats(counts: np.ndarray, *, frames: int) -> dict[str, np.ndarray]:
    """LeRobot's per-episode image statistics from the value counts (C, 256) over the `frames` frames it samples.

    Those frames (`sample_indices`), strided as LeRobot strides them (`value_counts`), and its histogram
    quantiles (5000 bins over [min, max]) filled value by value instead of pixel by pixel, which bins every
    pixel exactly where it would have gone. One difference, on purpose: LeRobot squares the uint8 pixels
    in uint8, which wraps around and drives the variance negative (its std comes out 0 for ordinary
    images); the squares here are taken in float64, so std is the pixels' real standard deviation.
    """
    picked = counts.astype(np.float64)  # (C, 256)
    values = np.arange(256, dtype=np.float64)
    pixels = picked.sum(axis=1)
    occurring = [values[row > 0] for row in picked]
    tracker = compute_stats().RunningQuantileStats()
    tracker._count = int(pixels[0])
    tracker._mean = picked @ values / pixels
    tracker._mean_of_squares = picked @ values**2 / pixels
    tracker._min = np.array([v.min() for v in occurring])
    tracker._max = np.array([v.max() for v in occurring])
    tracker._bin_edges = [np.linspace(low - 1e-10, high + 1e-10, tracker._num_quantile_bins + 1)
                          for low, high in zip(tracker._min, tracker._max)]
    tracker._histograms = [np.histogram(values, bins=edges, weights=row)[0] for edges, row in zip(tracker._bin_edges, picked)]
    stats = tracker.get_statistics()
    stats["count"] = np.array([frames])
    return {k: v if k == "count" else np.asarray(v, dtype=np.float64).reshape(-1, 1, 1) / 255.0 for k, v in stats.items()}


def pooled(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return compute_stats().aggregate_feature_stats([{k: dense(v) for k, v in s.items()} for s in stats])


def as_image_stats(stats: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Stored per-episode video statistics back into LeRobot's (C, 1, 1) shapes."""
    shaped = {}
    for key, value in stats.items():
        array = np.asarray(dense(value), dtype=np.float64)
        shaped[key] = array.reshape(-1) if key == "count" else array.reshape(-1, 1, 1)
    return shaped


def to_jsonable(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {feature: {k: np.asarray(v).tolist() for k, v in values.items()} for feature, values in stats.items()}
