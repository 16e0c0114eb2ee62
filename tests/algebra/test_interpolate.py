"""`flywheel resample --interpolate`: re-timed episodes, interpolated numbers, nearest camera frames, re-encoded."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.algebra.decode import iter_frames
from flywheel.algebra.episodes import set_metadata
from flywheel.algebra.interpolate import Timeline, _frames_at
from flywheel.algebra.resample import resample_version
from flywheel.algebra.source import SourceVersion
from flywheel.errors import UsageError

VIDEO_KEY = "observation.images.wrist"


def load(store, ref):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/x", root=store.path(store.resolve(ref)), video_backend="pyav")


@given(st.integers(1, 400), st.integers(1, 120), st.integers(1, 120))
def test_a_timeline_spans_the_source_episode_at_the_new_rate(length, source_fps, target_fps):
    timeline = Timeline.of(length, source_fps=source_fps, target_fps=target_fps)
    last_time = (length - 1) / source_fps
    assert timeline.positions[0] == 0 and timeline.positions[-1] <= length - 1 + 1e-9
    assert (len(timeline) - 1) / target_fps <= last_time + 1e-9 < len(timeline) / target_fps
    assert np.all(np.abs(timeline.nearest - timeline.positions) <= 0.5) and timeline.nearest.max() <= length - 1
    ramp = np.arange(length, dtype=np.float64)[:, None] * [1.0, -2.0]  # linear data is interpolated exactly
    np.testing.assert_allclose(timeline.interpolate(ramp), timeline.positions[:, None] * [1.0, -2.0], atol=1e-9)


def test_camera_frames_are_the_nearest_source_frames_in_order(algebra_store):
    source = SourceVersion(algebra_store, algebra_store.resolve("D_a"))
    start, _ = source.video_span(VIDEO_KEY, 1)
    decoded = list(iter_frames(source.root / source.video_path(VIDEO_KEY, 1), start, 10, fps=30.0))
    picks = Timeline.of(10, source_fps=30, target_fps=20).nearest
    got = list(_frames_at(source, VIDEO_KEY, 1, picks))
    assert list(picks) == [0, 2, 3, 5, 6, 8, 9]
    assert len(got) == len(picks) and all(np.array_equal(g, decoded[i]) for g, i in zip(got, picks))


@pytest.mark.parametrize("fps, file_bytes", [(20, None), (45, None), (20, 1)])  # 1: a data file per episode
def test_interpolated_versions_load_and_hold_the_retimed_episodes(assert_stats, algebra_store, fps, file_bytes,
                                                                   monkeypatch):
    from flywheel import recording

    if file_bytes is not None:
        monkeypatch.setattr(recording, "DATA_FILE_BYTES", file_bytes)
    store = algebra_store
    set_metadata(store, "D_a", episodes=[0], values={"recovery_frames": [3, 7]})
    result = resample_version(store, "D_a", fps=fps, into=f"D_{fps}", interpolate=True)
    version = result.version
    assert version.summary.fps == fps and version.lineage.params == {"source": "D_a@v2", "fps": fps, "interpolate": True}
    assert [p.key for p in version.parents] == [store.resolve("D_a").key]
    out, source = load(store, f"D_{fps}"), load(store, "D_a")
    assert out.meta.info["robot_type"] == source.meta.info["robot_type"] == "ur3e_xhand"
    timeline = Timeline.of(10, source_fps=30, target_fps=fps)
    assert [out.meta.episodes[i]["length"] for i in range(2)] == [len(timeline)] * 2
    for index in range(2):
        first = out.meta.episodes[index]["dataset_from_index"]
        frames = [out[first + j] for j in range(len(timeline))]
        originals = [source[index * 10 + i] for i in range(10)]
        np.testing.assert_allclose([f["timestamp"].item() for f in frames], np.arange(len(timeline)) / fps, atol=1e-6)
        for key in ("observation.state", "action", "observation.tactile.force"):
            expected = timeline.interpolate(np.stack([o[key].numpy() for o in originals]))
            np.testing.assert_allclose(np.stack([f[key].numpy() for f in frames]), expected, rtol=1e-6, atol=1e-6)
        assert [f["intervention"].item() for f in frames] == [originals[i]["intervention"].item() for i in timeline.nearest]
        assert {f["task"] for f in frames} == {originals[0]["task"]}
        # re-encoded: lossy, so near the nearest source frame, not equal to it
        pixels = np.stack([f[VIDEO_KEY].numpy() for f in frames])
        nearest = np.stack([originals[i][VIDEO_KEY].numpy() for i in timeline.nearest])
        assert pixels.shape == nearest.shape and np.abs(pixels - nearest).mean() < 8 / 255
    assert_stats(store, f"D_{fps}")
    files = len(list((store.path(version) / "data").rglob("*.parquet")))
    assert files == (2 if file_bytes else 1)
    ranges = store.catalog.episodes(version.key)[0].metadata["recovery_frames"]
    assert list(range(*ranges)) == [j for j, p in enumerate(timeline.positions) if 3 <= p < 7]


def test_recording_time_video_statistics_are_those_of_the_frames_encoded(algebra_store):
    from lerobot.datasets.compute_stats import get_feature_stats, sample_indices

    from flywheel.tables import read_parquet

    store = algebra_store
    resample_version(store, "D_a", fps=20, into="D_20", interpolate=True)
    source = SourceVersion(store, store.resolve("D_a"))
    picks = Timeline.of(10, source_fps=30, target_fps=20).nearest
    encoded = np.stack(list(_frames_at(source, VIDEO_KEY, 0, picks))).transpose(0, 3, 1, 2)
    expected = get_feature_stats(encoded[sample_indices(len(encoded))].astype(np.float64), axis=(0, 2, 3), keepdims=True)
    row = read_parquet(store.path(store.resolve("D_20")) / "meta/episodes/chunk-000/file-000.parquet").iloc[0]
    for stat in ("mean", "std", "min", "max"):
        np.testing.assert_allclose(np.asarray(row[f"stats/{VIDEO_KEY}/{stat}"], dtype=float).reshape(-1),
                                   (expected[stat] / 255.0).reshape(-1), rtol=1e-6, atol=1e-6)


def test_a_rate_that_divides_is_kept_frame_for_frame_even_when_interpolation_is_asked(algebra_store):
    result = resample_version(algebra_store, "D_a", fps=15, into="D_15", interpolate=True)
    assert result.version.lineage.params["step"] == 2  # decimated: the videos are shared, nothing re-encoded


@pytest.mark.parametrize("fps, interpolate, error", [
    (20, False, "does not divide 30 fps; choose one of 15, 10, .* or pass --interpolate"),
    (60, False, "invents frames; pass --interpolate"),
    (30, True, "already at 30 fps"),
    (22.5, True, "whole number of frames per second"),
    (7.5, False, "whole number of frames per second"),  # 30 / 4: decimated, it wrote fps 7.5 into info.json
    (1000, True, r"--fps 1000: 1000 fps is more than libsvtav1 encodes \(at most 240 fps\)"),  # was an errno
    (0, True, "must be positive"),
])
def test_rates_that_cannot_be_reached_are_refused_and_nothing_is_created(algebra_store, fps, interpolate, error):
    with pytest.raises(UsageError, match=error):
        resample_version(algebra_store, "D_a", fps=fps, into="D_x", interpolate=interpolate)
    assert algebra_store.catalog.latest("D_x") is None


def test_a_rate_without_whole_divisors_points_to_interpolation_alone():
    from flywheel.algebra.resample import decimation_step

    with pytest.raises(UsageError, match=r"^--fps 10 does not divide 29.97 fps; no whole rate does; pass --interpolate"):
        decimation_step(29.97, 10)  # an NTSC recording's rate, as `flywheel import --fps 29.97` stores it
    assert decimation_step(29.97, 10, interpolate=True) is None


def test_quaternions_are_interpolated_on_the_sphere_the_short_way():
    from flywheel.algebra.interpolate import quaternion_blocks

    names = ["x", "y", "z", "qx", "qy", "qz", "qw"]
    assert quaternion_blocks(names, width=7) == [3] and quaternion_blocks({"motors": names}, width=7) == [3]
    assert quaternion_blocks(["target_x", "target_qx", "target_qy", "target_qz", "target_qw"], width=5) == [1]
    assert quaternion_blocks(names, width=8) == [] and quaternion_blocks(None, width=7) == []
    half_turn = np.sin(np.pi / 4)  # 90 degrees about z; the second frame stores it as -q, the same rotation
    poses = np.array([[0, 0, 0, 0, 0, 0, 1], [2, 0, 0, 0, 0, -half_turn, -half_turn]], dtype=np.float32)
    middle = Timeline(np.array([0.5])).interpolate(poses, names=names)[0]
    np.testing.assert_allclose(middle[:3], [1, 0, 0])
    np.testing.assert_allclose(middle[3:], [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-6)  # 45 degrees
    unknown = np.zeros((2, 7), dtype=np.float32)
    assert np.array_equal(Timeline(np.array([0.5])).interpolate(unknown, names=names), unknown[:1])
