"""Sources whose episodes span several data and video files in several chunk folders, as a month of data does."""

import torch

from flywheel.algebra.filter import filter_version
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.resample import resample_version
from flywheel.algebra.split import Part, split_version
from flywheel.algebra.trim import trim_version
from flywheel.store.add import add_dataset
from flywheel.store.verify import verify

CAMERA = "observation.images.wrist"
COMPARED = (CAMERA, "observation.state", "observation.tactile.grid", "action", "intervention")


def _load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/multi", root=store.path(store.resolve(ref)), video_backend="pyav")


def _episode(dataset, index):
    row = dataset.meta.episodes[index]
    return [dataset[i] for i in range(row["dataset_from_index"], row["dataset_to_index"])]


def _assert_same(got, expected):
    assert len(got) == len(expected)
    for mine, theirs in zip(got, expected):
        assert mine["task"] == theirs["task"]
        for key in COMPARED:
            assert torch.equal(mine[key], theirs[key]), key


def _files(dataset, episode):
    row = dataset.meta.episodes[episode]
    return ((row["data/chunk_index"], row["data/file_index"]),
            (row[f"videos/{CAMERA}/chunk_index"], row[f"videos/{CAMERA}/file_index"]))


def test_operations_on_sources_spread_over_many_files_keep_every_frame(store, multi_file_sources, assert_stats):
    add_dataset(store, "M_a", multi_file_sources[0])
    add_dataset(store, "M_b", multi_file_sources[1])
    a, b = _load(store, "M_a"), _load(store, "M_b")
    layout = [_files(b, episode) for episode in range(b.meta.total_episodes)]
    assert len({data for data, _ in layout}) >= 3 and len({video for _, video in layout}) >= 2  # what is tested
    assert len({chunk for (chunk, _), _ in layout}) >= 2
    last = b.meta.total_episodes - 1  # in the last data and video files

    merge_versions(store, ["M_a", "M_b"], into="M_ab")
    filter_version(store, "M_ab", where="episode_index in [1, 4, 6, 11]", into="M_f")
    trim_version(store, "M_ab", cuts={6 + last: (5, 30)}, into="M_t")
    split_version(store, "M_ab", parts=[Part("M_s", 0.5)], seed=1)
    resample_version(store, "M_ab", fps=15, into="M_r")
    for ref in ("M_ab", "M_f", "M_t", "M_s", "M_r"):
        assert verify(store, [ref]).ok, ref
        assert_stats(store, ref, video_key=CAMERA)

    merged, kept, trimmed = _load(store, "M_ab"), _load(store, "M_f"), _load(store, "M_t")
    for episode in range(b.meta.total_episodes):
        _assert_same(_episode(merged, 6 + episode), _episode(b, episode))
    _assert_same(_episode(merged, 1), _episode(a, 1))
    for position, (source, episode) in enumerate(((a, 1), (a, 4), (b, 0), (b, 5))):
        _assert_same(_episode(kept, position), _episode(source, episode))
    _assert_same(_episode(trimmed, 6 + last), _episode(b, last)[5:30])
    resampled = _episode(_load(store, "M_r"), 6 + last)
    _assert_same(resampled, _episode(b, last)[::2])
