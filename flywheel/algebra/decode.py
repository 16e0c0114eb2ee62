"""Decoding a few frames of a video by timestamp (for statistics of trimmed episodes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

TOLERANCE_S = 1e-4


def decode_range(path: Path, start: float, count: int, *, fps: float) -> np.ndarray:
    """`count` frames from `start` seconds on, as uint8 (N, C, H, W)."""
    import av

    wanted = [start + i / fps for i in range(count)]
    frames: list[np.ndarray] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        container.seek(max(0, int(start / stream.time_base)), stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            time = float(frame.pts * stream.time_base)
            if time < wanted[len(frames)] - TOLERANCE_S:
                continue
            frames.append(frame.to_ndarray(format="rgb24").transpose(2, 0, 1))
            if len(frames) == count:
                break
    if len(frames) != count:
        raise ValueError(f"{path}: only {len(frames)} of {count} frames from {start:.3f} s")
    return np.stack(frames)
