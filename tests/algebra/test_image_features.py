"""Cameras stored as images in the data files (LeRobot's `use_videos=False`) through every operation."""

import numpy as np
import pytest
import torch

from flywheel.algebra.filter import filter_version
from flywheel.algebra.merge import merge_versions
from flywheel.algebra.resample import resample_version
from flywheel.algebra.split import Part, split_version
from flywheel.algebra.trim import trim_version
from flywheel.errors import UsageError
from flywheel.store.add import add_dataset
from flywheel.store.verify import verify
from flywheel.tables import read_parquet

IMAGE_KEY = "observation.images.wrist"


def _load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/images", root=store.path(store.resolve(ref)))


def _frames(dataset, index) -> torch.Tensor:
    row = dataset.meta.episodes[index]
    return torch.stack([dataset[i][IMAGE_KEY] for i in range(row["dataset_from_index"], row["dataset_to_index"])])


def _assert_image_stats_from_scratch(store, ref, index):
    """An episode's image statistics equal LeRobot's sampling of its frames (squared in float64, as for video)."""
    from lerobot.datasets.compute_stats import get_feature_stats, sample_indices

    frames = (_frames(_load(store, ref), index).numpy() * 255).round().astype(np.uint8)
    expected = get_feature_stats(frames[sample_indices(len(frames))].astype(np.float64), axis=(0, 2, 3), keepdims=True)
    row = read_parquet(store.path(store.resolve(ref)) / "meta/episodes/chunk-000/file-000.parquet").iloc[index]
    for stat in ("mean", "std", "min", "max"):
        np.testing.assert_allclose(np.asarray(row[f"stats/{IMAGE_KEY}/{stat}"], dtype=float).reshape(-1),
                                   (expected[stat] / 255.0).reshape(-1), rtol=1e-9, atol=1e-12, err_msg=stat)
    assert int(np.asarray(row[f"stats/{IMAGE_KEY}/count"]).reshape(-1)[0]) == len(sample_indices(len(frames)))


def test_image_cameras_keep_their_pixels_and_statistics_through_every_operation(store, image_sources, assert_stats):
    add_dataset(store, "I_a", image_sources[0])
    add_dataset(store, "I_b", image_sources[1])
    merge_versions(store, ["I_a", "I_b"], into="I_ab")
    trim_version(store, "I_ab", cuts={0: (2, 8), 3: (1, 5)}, into="I_t")
    resample_version(store, "I_ab", fps=15, into="I_r")
    filter_version(store, "I_ab", where="episode_index != 1", into="I_f")
    split_version(store, "I_ab", parts=[Part("I_s", 0.5)], seed=0)
    merged = _load(store, "I_ab")
    for ref in ("I_ab", "I_t", "I_r", "I_f", "I_s"):
        assert verify(store, [ref]).ok
        assert_stats(store, ref, video_key=IMAGE_KEY)  # numeric from scratch; stats.json pools the episodes'
        assert IMAGE_KEY in _load(store, ref).meta.stats  # what a policy normalises its camera with
    assert torch.equal(_frames(_load(store, "I_t"), 0), _frames(merged, 0)[2:8])
    assert torch.equal(_frames(_load(store, "I_t"), 1), _frames(merged, 1))
    assert torch.equal(_frames(_load(store, "I_r"), 2), _frames(merged, 2)[::2])
    for ref, index in (("I_t", 0), ("I_t", 3), ("I_r", 2)):
        _assert_image_stats_from_scratch(store, ref, index)
    stored = read_parquet(store.path(store.resolve("I_ab")) / "meta/episodes/chunk-000/file-000.parquet")
    trimmed = read_parquet(store.path(store.resolve("I_t")) / "meta/episodes/chunk-000/file-000.parquet")
    for stat in ("mean", "std", "min", "max", "count"):  # an untouched episode keeps the statistics it had
        np.testing.assert_array_equal(np.asarray(trimmed[f"stats/{IMAGE_KEY}/{stat}"][1]),
                                      np.asarray(stored[f"stats/{IMAGE_KEY}/{stat}"][1]))
    with pytest.raises(UsageError, match=r"stored as images in the data files; --interpolate"):
        resample_version(store, "I_ab", fps=20, into="I_20", interpolate=True)


def test_image_episodes_are_known_by_their_pixels_so_a_copy_merges_as_duplicates(store, image_sources, tmp_path):
    """Content hashes of image cells come from their encoded bytes (they once hashed the cells' memory
    addresses: no two reads agreed, so a merge never found an image episode twice)."""
    import shutil

    from flywheel.lerobot_format import inspect_dataset

    copy = tmp_path / "copy"
    shutil.copytree(image_sources[0], copy)
    hashes = [e.content_hash for e in inspect_dataset(image_sources[0]).episodes]
    assert [e.content_hash for e in inspect_dataset(copy).episodes] == hashes and len(set(hashes)) == 2
    add_dataset(store, "I_a", image_sources[0])
    add_dataset(store, "I_copy", copy)
    merged = merge_versions(store, ["I_a", "I_copy"], into="I_twice")
    assert [(episode, duplicate) for _, episode, duplicate in merged.skipped] == [
        (0, f"{store.resolve('I_a').key} episode 0"), (1, f"{store.resolve('I_a').key} episode 1")]
    assert merged.commit.version.summary.episodes == 2
