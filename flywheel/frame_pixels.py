"""Counting a frame's pixel values as LeRobot's image statistics sample them, and handing frames over contiguous.

Imported by the encoder's child interpreter, so it needs numpy alone."""

from __future__ import annotations

import numpy as np

STATS_MAX_SIDE = 300  # LeRobot's auto_downsample_height_width: strided to ~150 px from this size up
STATS_TARGET_SIDE = 150


def stats_view(frame: np.ndarray) -> np.ndarray:
    """The (H, W, C) frame as LeRobot measures it: strided down to about 150 px when a side reaches 300."""
    height, width = frame.shape[:2]
    if max(height, width) < STATS_MAX_SIDE:
        return frame
    step = int(width / STATS_TARGET_SIDE) if width > height else int(height / STATS_TARGET_SIDE)
    return frame[::step, ::step]


def value_counts(frame: np.ndarray) -> np.ndarray:
    """(C, 256) occurrences of each uint8 value per channel of an (H, W, C) frame."""
    view = stats_view(frame)
    channels = view.shape[2]
    pixels = view.reshape(-1, channels)
    counts = np.empty((channels, 256), dtype=np.int64)
    for channel in range(channels):  # half the time of stacking per-channel copies (0.07 against 0.14 ms)
        counts[channel] = np.bincount(pixels[:, channel], minlength=256)
    return counts


def contiguous_pixels(image: np.ndarray) -> np.ndarray:
    """`image` as contiguous uint8 (H, W, C). A renderer's RGB view of its RGBA buffer is copied channel by
    channel: a third of the time numpy's strided copy of 3-byte pixels takes (0.05 against 0.14 ms at 128 px)."""
    if image.dtype != np.uint8 or image.ndim != 3:
        return np.ascontiguousarray(image, dtype=np.uint8)
    if image.flags.c_contiguous:
        return image
    copy = np.empty(image.shape, dtype=np.uint8)
    for channel in range(image.shape[2]):
        copy[:, :, channel] = image[:, :, channel]
    return copy


def decode_image(encoded: bytes) -> np.ndarray:
    """An image feature's encoded cell (PNG or JPEG bytes) as (H, W, 3) uint8 RGB, as LeRobot's
    `load_image_as_numpy` reads it."""
    import io

    from PIL import Image

    with Image.open(io.BytesIO(encoded)) as image:
        return np.asarray(image.convert("RGB"))
