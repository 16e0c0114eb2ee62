"""Statistics against LeRobot's own computation: images from pixel counts, numeric features from their frames."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from flywheel.algebra.stats import numeric_stats, video_stats_from_counts, video_stats_from_frames
from flywheel.frame_pixels import value_counts


def _lerobot(frames: np.ndarray, dtype) -> dict[str, np.ndarray]:
    """LeRobot's compute_episode_stats for a video feature, given decoded (N, C, H, W) frames as `dtype`."""
    from lerobot.datasets.compute_stats import auto_downsample_height_width, get_feature_stats, sample_indices

    sampled = np.stack([auto_downsample_height_width(frames[i]) for i in sample_indices(len(frames))])
    stats = get_feature_stats(sampled.astype(dtype), axis=(0, 2, 3), keepdims=True)
    return {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in stats.items()}


@settings(max_examples=25)
@given(count=st.integers(1, 140), height=st.sampled_from([32, 48, 300, 320]), width=st.sampled_from([32, 64, 310]),
       seed=st.integers(0, 2**31), spread=st.integers(1, 256))
def test_counts_give_lerobots_statistics(count, height, width, seed, spread):
    rng = np.random.default_rng(seed)
    low = int(rng.integers(0, 257 - spread))
    frames = rng.integers(low, low + spread, size=(count, 3, height, width), dtype=np.uint8)
    ours = video_stats_from_frames(frames)
    theirs = _lerobot(frames, np.float64)
    assert set(ours) == set(theirs)
    for key in theirs:
        assert ours[key].shape == theirs[key].shape, key
        np.testing.assert_allclose(ours[key], theirs[key], rtol=1e-12, atol=1e-12, err_msg=key)


def test_std_is_the_real_one_where_lerobot_squares_in_uint8():
    """LeRobot 0.4.4 squares uint8 pixels in uint8; the wrapped squares zero its std for ordinary images."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(20, 3, 32, 32), dtype=np.uint8)
    truth = (frames / 255.0).std(axis=(0, 2, 3))
    assert not np.allclose(_lerobot(frames, np.uint8)["std"].reshape(-1), truth, atol=1e-3)
    np.testing.assert_allclose(video_stats_from_frames(frames)["std"].reshape(-1), truth, rtol=1e-9)


def test_counts_per_frame_are_what_the_encoder_returns():
    frames = np.random.default_rng(1).integers(0, 256, size=(5, 3, 40, 40), dtype=np.uint8)
    counts = np.stack([value_counts(f.transpose(1, 2, 0)) for f in frames])
    assert counts.shape == (5, 3, 256) and (counts.sum(axis=2) == 40 * 40).all()
    ours = video_stats_from_counts(counts)
    assert ours["count"].tolist() == [5]


@settings(max_examples=25)
@given(frames=st.integers(1, 30), shape=st.sampled_from([(), (4,), (5, 3), (2, 2, 3)]), seed=st.integers(0, 2**31))
def test_numeric_statistics_have_one_shape_whatever_the_number_of_frames(frames, shape, seed):
    from lerobot.datasets.compute_stats import get_feature_stats

    values = np.random.default_rng(seed).normal(size=(frames, *shape)).astype(np.float32)
    ours = numeric_stats(values)
    assert ours["count"].tolist() == [frames]
    reference = get_feature_stats(np.concatenate([values, values]), axis=0, keepdims=values.ndim == 1)
    assert all(np.shape(ours[key]) == np.shape(reference[key]) for key in ("mean", "std", "min", "max", "q50"))
    if frames > 1 or values.ndim <= 2:  # as LeRobot computes them, which keeps a single n-d frame's shape
        theirs = get_feature_stats(values, axis=0, keepdims=values.ndim == 1)
        assert all(np.array_equal(ours[key], theirs[key]) for key in theirs if key not in ("mean", "std"))
        for key in ("mean", "std"):  # the values' own, in float64 (stats.mean_and_std)
            assert np.shape(ours[key]) == np.shape(theirs[key])
            np.testing.assert_allclose(ours[key], theirs[key], rtol=1e-5, atol=1e-6)


def test_a_bool_feature_is_counted_without_numpys_warning(recwarn):
    done = np.array([[False], [False], [True]])
    assert numeric_stats(done)["mean"].tolist() == [1 / 3]
    assert not [w for w in recwarn if "bool" in str(w.message)]


def test_a_version_of_a_single_frame_keeps_the_statistics_shape_of_any_other(algebra_store, assert_stats):
    """One frame of an n-d feature in all the version (LeRobot would keep the frame's shape there too)."""
    import json

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.trim import trim_version

    store = algebra_store
    filter_version(store, "D_a", where="episode_index == 0", into="D_one")
    version = trim_version(store, "D_one", cuts={0: (7, 8)}, into="D_frame").version
    assert version.summary.frames == 1
    stats = json.loads((store.path(version) / "meta" / "stats.json").read_text())
    assert np.shape(stats["observation.tactile.force"]["mean"]) == (3,)  # as in D_a's own stats.json
    assert np.shape(stats["observation.tactile.force"]["mean"]) == np.shape(json.loads(
        (store.path(store.resolve("D_a")) / "meta" / "stats.json").read_text())["observation.tactile.force"]["mean"])
    assert_stats(store, "D_frame")
    assert len(LeRobotDataset("test/frame", root=store.path(version), video_backend="pyav")) == 1
