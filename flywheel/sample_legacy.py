"""LeRobot v2.1 datasets laid out as LeRobot 0.3 wrote them (0.4.4 writes only v3.0): for the demo, the tests
and the benchmarks."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr

DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


def write_v21_dataset(source: Path, target: Path, *, chunks_size: int = 1000, vcodec: str = "libsvtav1",
                      gop: int = 2) -> Path:
    """`source` (a v3.0 sample whose episodes share one data file and one video per camera) as LeRobot v2.1 kept
    it: a parquet file and an mp4 per episode, the mp4 encoded by LeRobot's `encode_video_frames` from PNG
    frames as v2.1's recorder did; JSON-lines episodes, tasks and per-episode statistics without quantiles
    (v2.1 had none). `chunks_size` episodes go in each chunk folder; `vcodec` and `gop` as LeRobot's encoder
    takes them (its defaults)."""
    import pandas as pd

    from flywheel.dataset_files import write_table
    from flywheel.tables import read_arrow_backed

    info = json.loads((source / "meta/info.json").read_text())
    episodes = pd.concat(pd.read_parquet(path) for path in sorted(source.glob("meta/episodes/*/*.parquet")))
    # Arrow-backed: pandas cannot rebuild HF datasets' n-d array types from the files' schema
    rows = pd.concat(read_arrow_backed(path) for path in sorted(source.glob("data/*/*.parquet")))
    video_keys = [key for key, feature in info["features"].items() if feature["dtype"] == "video"]
    frames = {key: _decoded(source, key) for key in video_keys}
    for episode in episodes.itertuples():
        index = int(episode.episode_index)
        chosen = rows[rows["episode_index"] == index].reset_index(drop=True)
        chunk = index // chunks_size
        path = target / DATA_PATH.format(episode_chunk=chunk, episode_index=index)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_table(chosen, path)
        start, end = int(episode.dataset_from_index), int(episode.dataset_to_index)
        for key in video_keys:
            _encode(frames[key][start:end], target / VIDEO_PATH.format(episode_chunk=chunk, video_key=key,
                                                                      episode_index=index), fps=info["fps"],
                    vcodec=vcodec, gop=gop)
    meta = target / "meta"
    write_lines(meta / "episodes.jsonl", ({"episode_index": int(e.episode_index), "tasks": list(e.tasks),
                                            "length": int(e.length)} for e in episodes.itertuples()))
    write_lines(meta / "episodes_stats.jsonl", _legacy_stats(episodes))
    tasks = pd.read_parquet(source / "meta/tasks.parquet")
    write_lines(meta / "tasks.jsonl", ({"task_index": int(row.task_index), "task": task}
                                        for task, row in tasks.iterrows()))
    for key in ("data_files_size_in_mb", "video_files_size_in_mb"):
        info.pop(key)
    for feature in info["features"].values():
        if feature["dtype"] != "video":
            feature.pop("fps", None)  # v3.0's converter adds it
    info.update(codebase_version="v2.1", total_chunks=-(-len(episodes) // chunks_size),
                total_videos=len(episodes) * len(video_keys), chunks_size=chunks_size, data_path=DATA_PATH,
                video_path=VIDEO_PATH if video_keys else None)
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    return target


def create_v21_sample(target: Path, spec: SampleSpec, *, repo_id: str) -> Path:
    """A sample dataset of `spec` (`create_sample_dataset`) written in v2.1's layout at `target`, its v3.0 form
    made in a temporary folder and removed."""
    with tempfile.TemporaryDirectory(prefix="flywheel-v21-sample-") as scratch:
        with quiet_native_stderr():
            sample = create_sample_dataset(Path(scratch) / "v3", spec, repo_id=repo_id)
            return write_v21_dataset(sample, target)


def legacy_frames(root: Path, video_key: str, episode: int) -> np.ndarray:
    """The decoded frames (N, H, W, 3) of one episode's video in a v2.1 folder."""
    chunks_size = json.loads((root / "meta/info.json").read_text())["chunks_size"]
    return _frames(root / VIDEO_PATH.format(episode_chunk=episode // chunks_size, video_key=video_key,
                                            episode_index=episode))


def _decoded(root: Path, key: str) -> np.ndarray:
    videos = sorted(root.glob(f"videos/{key}/*/*.mp4"))
    if len(videos) != 1:
        raise ValueError(f"{root}: the sample must keep {key} in one file, not {len(videos)}")
    return _frames(videos[0])


def _frames(path: Path) -> np.ndarray:
    import av

    with av.open(str(path)) as container:
        return np.stack([frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)])


def _encode(frames: np.ndarray, path: Path, *, fps: int, vcodec: str, gop: int) -> None:
    from lerobot.datasets.video_utils import encode_video_frames
    from PIL import Image

    with tempfile.TemporaryDirectory() as images:
        for number, pixels in enumerate(frames):
            Image.fromarray(pixels).save(Path(images) / f"frame-{number:06d}.png")
        encode_video_frames(images, path, fps, vcodec=vcodec, g=gop)


def _legacy_stats(episodes):
    for episode in episodes.itertuples(index=False):
        stats: dict[str, dict] = {}
        for column, value in zip(episodes.columns, episode):
            parts = column.split("/")
            if parts[0] != "stats" or parts[-1].startswith("q"):
                continue
            stats.setdefault("/".join(parts[1:-1]), {})[parts[-1]] = _plain(value)
        yield {"episode_index": int(episode.episode_index), "stats": stats}


def _plain(value):
    """A parquet cell (arrays of arrays for n-d statistics) as nested lists."""
    if isinstance(value, np.ndarray):
        return [_plain(item) for item in value] if value.dtype == object else value.tolist()
    return value.item() if isinstance(value, np.generic) else value


def write_lines(path: Path, rows) -> None:
    """JSON lines, as v2.1's meta/*.jsonl."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(row) + "\n" for row in rows))
