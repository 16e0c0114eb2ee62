"""Decoding frames of a video by timestamp (statistics of trimmed episodes, re-timed episodes)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from flywheel.errors import InvalidDatasetError

TOLERANCE_S = 1e-4


def iter_frames(path: Path, start: float, count: int, *, fps: float) -> Iterator[np.ndarray]:
    """`count` frames from `start` seconds on at `fps`, one at a time, as uint8 (H, W, C)."""
    import av

    produced = 0
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            container.seek(max(0, int(start / stream.time_base)), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if produced == count:
                    return
                if float(frame.pts * stream.time_base) < start + produced / fps - TOLERANCE_S:
                    continue
                produced += 1
                yield frame.to_ndarray(format="rgb24")
    except av.FFmpegError as error:  # damaged bytes: the decoder's errno, not a traceback
        raise InvalidDatasetError(f"{path}: frame {produced} from {start:.3f} s does not decode "
                                  f"({str(error).splitlines()[0]}); run `flywheel datasets verify` on the version") from None
    if produced != count:
        raise InvalidDatasetError(f"{path}: only {produced} of {count} frames from {start:.3f} s decode; "
                                  "run `flywheel datasets verify` on the version")


def decode_range(path: Path, start: float, count: int, *, fps: float) -> np.ndarray:
    """`count` frames from `start` seconds on, as uint8 (N, C, H, W)."""
    return np.stack([frame.transpose(2, 0, 1) for frame in iter_frames(path, start, count, fps=fps)])
