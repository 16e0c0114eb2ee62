"""Camera frames of a stored version decoded once, at a policy's image size, and kept beside the store.

CPU training on video datasets is otherwise bound by decoding: LeRobotDataset decodes every sampled frame
at full resolution for every batch. A version is immutable, so its frames can be decoded once per
(camera, size) into a uint8 array (N, 3, size, size) in global frame order, written atomically under
`<store>/.flywheel/cache/frames/<version id>/` and memory-mapped by every later run.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from flywheel.algebra.source import DatasetSource
from flywheel.atomic_files import replaced
from flywheel.errors import FlywheelError
from flywheel.store.layout import FRAMES_FOLDER, frame_files

RESIZE_BATCH = 256  # frames resized together: one interpolate call per batch, not per frame


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 (N, 3, H, W) -> uint8 (N, 3, size, size), bilinearly, as the policy resizes its inputs."""
    if frames.shape[-2:] == (size, size):
        return frames
    scaled = torch.nn.functional.interpolate(torch.from_numpy(frames).float(), size=(size, size), mode="bilinear",
                                             align_corners=False)
    return scaled.round().clamp(0, 255).to(torch.uint8).numpy()


def cached_frames(source: DatasetSource, key: str, *, size: int, cache_root: Path, cache_id: str,
                  limit: int | None = None) -> np.ndarray:
    """Every frame of camera `key` (video, or images in the data files) in global frame order, resized; decoded
    on first use only. With `limit`, the other versions' least recently used frame files are then removed until
    the cached frames take at most `limit` bytes (this version's own are kept: a run needs all its cameras)."""
    path = cache_root / FRAMES_FOLDER / cache_id / f"{key}-{size}.npy"
    frames = _load(path)
    if frames is None:
        decoded = decode_feature(source, key, size=size)
        path.parent.mkdir(parents=True, exist_ok=True)
        with replaced(path, "wb", durable=True) as handle:  # a concurrent or interrupted run never sees half an array
            np.save(handle, decoded)
        frames = np.load(path, mmap_mode="r")
    if limit is not None:
        evict_frames(cache_root / FRAMES_FOLDER, limit=limit, keep=cache_id)
    return frames


def _load(path: Path) -> np.ndarray | None:
    """The cached array, memory-mapped (and marked as just used), or None where there is none."""
    try:
        frames = np.load(path, mmap_mode="r")
    except FileNotFoundError:  # never cached, or evicted by another run since
        return None
    try:
        os.utime(path)  # the eviction order: a file's modification time is when a run last used it
    except OSError:  # a cache this process may read but not write
        pass
    return frames


def evict_frames(frames_root: Path, *, limit: int, keep: str) -> list[Path]:
    """Remove the least recently used frame files of versions other than `keep` until what is cached takes at
    most `limit` bytes; the removed files. A run that has one mapped keeps reading it (it is only unlinked)."""
    cached = frame_files(frames_root)
    total = sum(size for _, size, _ in cached)
    removed = []
    for _, size, path in sorted(cached):
        if total <= limit:
            break
        if path.parent.name == keep:
            continue
        path.unlink(missing_ok=True)
        removed.append(path)
        total -= size
        try:
            path.parent.rmdir()  # once the version has no frames left
        except OSError:
            pass
    return removed


def decode_feature(source: DatasetSource, key: str, *, size: int) -> np.ndarray:
    """Decode each video file of `key` once and place every episode's frames at its global indices."""
    if source.info["features"][key]["dtype"] == "image":
        return _decode_images(source, key, size=size)
    fps = float(source.info["fps"])
    total = int(source.info["total_frames"])
    out = np.zeros((total, 3, size, size), dtype=np.uint8)
    by_file: dict[str, list[int]] = {}
    for episode in sorted(source.episodes):
        by_file.setdefault(source.video_path(key, episode), []).append(episode)
    for relative, episodes in by_file.items():
        decoded = _decode_file(source.root / relative, size=size, fps=fps)
        for episode in episodes:
            row = source.episodes[episode]
            start, stop = int(row["dataset_from_index"]), int(row["dataset_to_index"])
            first = round(source.video_span(key, episode)[0] * fps)
            if first + stop - start > len(decoded):
                raise FlywheelError(f"{relative}: episode {episode} needs frames {first}..{first + stop - start - 1} "
                                    f"but the video has {len(decoded)}; run `flywheel datasets verify`")
            out[start:stop] = decoded[first:first + stop - start]
    return out


def _decode_images(source: DatasetSource, key: str, *, size: int) -> np.ndarray:
    """Every image of a camera stored as images in the data files, at its global index, resized."""
    from flywheel.dataset_files import encoded_images
    from flywheel.frame_pixels import decode_image
    from flywheel.tables import column_values, read_arrow_backed

    out = np.zeros((int(source.info["total_frames"]), 3, size, size), dtype=np.uint8)
    for path in sorted((source.root / "data").glob("*/*.parquet")):
        table = read_arrow_backed(path, columns=["index", key])
        indices = column_values(table["index"])
        images = encoded_images(table[key], label=source.label, key=key)
        for start in range(0, len(images), RESIZE_BATCH):
            batch = np.stack([decode_image(encoded).transpose(2, 0, 1) for encoded in images[start:start + RESIZE_BATCH]])
            out[indices[start:start + RESIZE_BATCH]] = resize_frames(batch, size)
    return out


def _decode_file(path: Path, *, size: int, fps: float) -> np.ndarray:
    """All frames of one video file, indexed by round(timestamp * fps), resized to `size`."""
    import av

    positions: list[int] = []
    pending: list[np.ndarray] = []
    resized: list[np.ndarray] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            positions.append(round(float(frame.pts * stream.time_base) * fps))
            pending.append(frame.to_ndarray(format="rgb24").transpose(2, 0, 1))
            if len(pending) == RESIZE_BATCH:
                resized.append(resize_frames(np.stack(pending), size))
                pending.clear()
    if pending:
        resized.append(resize_frames(np.stack(pending), size))
    if not positions:
        raise FlywheelError(f"{path}: the video has no frames; run `flywheel datasets verify`")
    frames = np.concatenate(resized)
    placed = np.zeros((max(positions) + 1, *frames.shape[1:]), dtype=np.uint8)
    placed[positions] = frames
    return placed
