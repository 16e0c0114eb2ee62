"""EpisodeWriter: frames in, a LeRobot v3.0 dataset out; where an encoding failure surfaces."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from flywheel.errors import InvalidDatasetError
from flywheel.recording import SCRATCH, EpisodeWriter

FEATURES = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
            "observation.images.left": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]}}


def _record(writer: EpisodeWriter, frames: int, *, wait: bool = True) -> None:
    for t in range(frames):
        image = np.full((32, 32, 3), 8 * t % 256, dtype=np.uint8)
        writer.add({"observation.state": np.array([t, -t], dtype=np.float32), "observation.images.left": image},
                   where=f"frame {t}")
    writer.end_episode({"source": "test"}, task="hold", wait=wait)


@pytest.mark.parametrize("wait", [True, False])
def test_episodes_become_a_dataset_lerobot_loads(tmp_path, wait):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    writer = EpisodeWriter(tmp_path / "d", 30, features=FEATURES, codec="h264")
    _record(writer, 40, wait=wait)
    _record(writer, 25, wait=wait)  # the first episode's encoder answers before this one reuses it
    assert writer.finalize() == 2
    dataset = LeRobotDataset("local/d", root=tmp_path / "d")
    assert dataset.num_episodes == 2 and dataset.num_frames == 65
    episodes = pd.read_parquet(tmp_path / "d" / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert [list(c) for c in episodes["stats/observation.images.left/count"]] == [[40], [25]]  # all sampled
    assert dataset.meta.stats["observation.images.left"]["max"].shape == (3, 1, 1)


def test_an_encoding_failure_raises_at_the_episode_end_when_waited_for(tmp_path):
    root = tmp_path / "d"
    root.mkdir()
    (root / SCRATCH).write_text("not a folder")  # the encoder cannot create its file
    writer = EpisodeWriter(root, 30, features=FEATURES, codec="h264")
    with pytest.raises(InvalidDatasetError, match="encoding observation.images.left failed"):
        _record(writer, 3)
    assert writer.episodes == []


def test_an_encoding_failure_not_waited_for_raises_when_the_dataset_is_written(tmp_path):
    root = tmp_path / "d"
    root.mkdir()
    (root / SCRATCH).write_text("not a folder")
    writer = EpisodeWriter(root, 30, features=FEATURES, codec="h264")
    _record(writer, 3, wait=False)
    with pytest.raises(InvalidDatasetError, match="encoding observation.images.left failed"):
        writer.finalize()
    assert not (root / "meta" / "info.json").exists()
    with pytest.raises(InvalidDatasetError, match="encoding observation.images.left failed"):
        writer.finalize()  # asked again: the same error, not a wait for a reply that already came
    writer.drop_since(0)
    assert writer.episodes == []


def test_held_episodes_go_to_data_files_as_they_pass_the_size_limit(tmp_path):
    """What a long import does after each file: memory holds one data file's worth, the dataset is the same."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flywheel.lerobot_format import inspect_dataset

    roots = {"written": tmp_path / "written", "held": tmp_path / "held"}
    writers = {"written": EpisodeWriter(roots["written"], 30, features=FEATURES, codec="h264", data_file_bytes=1),
               "held": EpisodeWriter(roots["held"], 30, features=FEATURES, codec="h264")}
    for frames in (5, 7, 4):
        for writer in writers.values():
            _record(writer, frames)
            writer.write_held()
    assert writers["written"].episodes[0].values == {}  # let go once written
    assert writers["held"].episodes[0].values != {}
    with pytest.raises(ValueError, match="in a data file already"):
        writers["written"].drop_since(1)
    assert [writer.finalize() for writer in writers.values()] == [3, 3]
    data = sorted(p.name for p in (roots["written"] / "data" / "chunk-000").iterdir())
    assert data == ["file-000.parquet", "file-001.parquet", "file-002.parquet"]
    assert [p.name for p in (roots["held"] / "data" / "chunk-000").iterdir()] == ["file-000.parquet"]
    scans = {name: inspect_dataset(root) for name, root in roots.items()}
    assert [e.content_hash for e in scans["written"].episodes] == [e.content_hash for e in scans["held"].episodes]
    dataset = LeRobotDataset("local/written", root=roots["written"], video_backend="pyav")
    states = np.stack([dataset[i]["observation.state"].numpy() for i in range(len(dataset))])
    expected = np.concatenate([np.stack([np.arange(n), -np.arange(n)], axis=1) for n in (5, 7, 4)])
    np.testing.assert_array_equal(states, expected)
    assert [int(dataset[i]["episode_index"]) for i in (0, 5, 12)] == [0, 1, 2]
    np.testing.assert_allclose(dataset.meta.stats["observation.state"]["mean"], expected.mean(axis=0), rtol=1e-6)
    assert not (roots["written"] / SCRATCH).exists()
