"""`flywheel episodes show`: one episode's summary, signals, intervention spans and frames, against LeRobot's reading."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.algebra.episode_view import (
    checked_plot_features,
    episode_frames,
    episode_signals,
    episode_view,
    sampled_frame_indices,
    true_spans,
)
from flywheel.algebra.merge import merge_versions
from flywheel.errors import UsageError

VIDEO_KEY = "observation.images.wrist"
SVG = "{http://www.w3.org/2000/svg}"


def lerobot_episode(store, ref, index):
    """The episode's frames as LeRobot reads them (pyav decoding, as the other algebra tests)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("test/x", root=store.path(store.resolve(ref)), video_backend="pyav")
    row = dataset.meta.episodes[index]
    return [dataset[row["dataset_from_index"] + i] for i in range(row["length"])]


def assert_frames_as_lerobot_decodes(store, ref, index, count):
    view = episode_view(store, ref, episode=index)
    frames = lerobot_episode(store, ref, index)
    shots = episode_frames(view, count=count)[VIDEO_KEY]
    for at, image in shots:
        expected = np.round(frames[at][VIDEO_KEY].numpy() * 255).astype(np.uint8).transpose(1, 2, 0)
        np.testing.assert_array_equal(image, expected)
    return [at for at, _ in shots]


def test_an_episode_of_a_merge_reads_as_lerobot_reads_it(algebra_store):
    store = algebra_store
    merge_versions(store, ["D_a", "D_b"], into="D_all")
    view = episode_view(store, "D_all", episode=3)  # D_b's second episode: later in the data and video files
    frames = lerobot_episode(store, "D_all", 3)
    assert view.record.length == len(frames) == 8 and view.version == "D_all@v1"
    signals = episode_signals(view, ["observation.state", "observation.tactile.force", "intervention"])
    for name, values in signals.items():
        expected = np.stack([f[name].numpy().reshape(-1) for f in frames])
        np.testing.assert_array_equal(values, expected)
        stats = view.feature(name).stats  # the episode's stored statistics are those of its frames (per last axis)
        per_value = expected.reshape(-1, stats["min"].size)
        np.testing.assert_allclose(stats["min"].reshape(-1), per_value.min(axis=0), rtol=1e-6)
        np.testing.assert_allclose(stats["mean"].reshape(-1), per_value.mean(axis=0), rtol=1e-5)
    flags = signals["intervention"][:, 0] != 0
    assert view.interventions == true_spans(flags) == [(0, 1), (5, 6)]
    assert assert_frames_as_lerobot_decodes(store, "D_all", 3, 3) == [0, 4, 7]


def test_frames_of_a_trimmed_episode_start_where_its_video_span_does(algebra_store):
    from flywheel.algebra.trim import trim_version

    trim_version(algebra_store, "D_a", cuts={1: (3, 9)}, into="D_cut")  # remuxed from the keyframe before
    assert assert_frames_as_lerobot_decodes(algebra_store, "D_cut", 1, 6) == [0, 1, 2, 3, 4, 5]


def test_a_camera_stored_as_images_is_drawn_as_lerobot_reads_it(store, image_sources):
    from flywheel.store.add import add_dataset

    add_dataset(store, "I_b", image_sources[1])
    assert assert_frames_as_lerobot_decodes(store, "I_b", 2, 3) == [0, 4, 7]
    view = episode_view(store, "I_b", episode=2)
    assert VIDEO_KEY not in view.numeric and view.videos == []
    with pytest.raises(UsageError, match="is an image feature, not plotted over time"):
        checked_plot_features(view, [VIDEO_KEY])


def test_plot_features_default_to_the_readable_numeric_ones_and_refuse_the_rest(algebra_store):
    view = episode_view(algebra_store, "D_a", episode=0)
    assert checked_plot_features(view, None) == ["observation.state", "observation.effort",
                                                 "observation.tactile.force", "action"]
    assert checked_plot_features(view, ["action"]) == ["action"]
    for requested, error in ((["colour"], "no such feature; numeric features: observation.state"),
                             ([VIDEO_KEY], "is a video feature"), (["frame_index"], "is an int64 feature")):
        with pytest.raises(UsageError, match=error):
            checked_plot_features(view, requested)
    with pytest.raises(UsageError, match=r"--episode 2: D_a@v1 has episodes 0..1"):
        episode_view(algebra_store, "D_a", episode=2)


@given(st.lists(st.booleans(), max_size=60))
def test_spans_cover_exactly_the_set_frames(flags):
    spans = true_spans(np.array(flags, dtype=bool))
    covered = [False] * len(flags)
    for start, end in spans:
        assert start < end
        covered[start:end] = [True] * (end - start)
    assert covered == flags
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:]))  # sorted, and runs are maximal (never touching)


@given(st.integers(0, 500), st.integers(0, 40))
def test_sampled_frames_are_spread_over_the_episode(length, count):
    picked = sampled_frame_indices(length, count)
    assert picked == sorted(set(picked)) and all(0 <= i < length for i in picked)
    assert len(picked) == min(length, count)
    if length and count >= 2:
        assert picked[0] == 0 and picked[-1] == length - 1


def test_the_show_command_prints_writes_the_picture_and_refuses_bad_input(cli, workspace, sample_source, tmp_path):
    assert cli("datasets", "add", "D_a", str(sample_source))[0] == 0
    set_values = ("episodes", "set", "D_a", "--episode", "1", "failure_frames=[0,5]", "recovery_frames=[5,10]")
    assert cli(*set_values)[0] == 0
    code, out, _ = cli("episodes", "show", "D_a", "--episode", "1")
    assert code == 0 and "D_a@v2 episode 1: 10 frames" in out
    assert "2 of 10 frames; spans 0:1, 5:6" in out and "recovery_frames [5, 10]" in out
    assert f"{VIDEO_KEY}   video" in out

    (tmp_path / "out").mkdir()
    picture = tmp_path / "out" / "episode.svg"
    code, out, _ = cli("episodes", "show", "D_a", "--episode", "1", "--svg", str(picture), "--frames", "4", "--json")
    shown = json.loads(out)
    assert code == 0 and shown["svg"] == str(picture) and shown["intervention_spans"] == [[0, 1], [5, 6]]
    assert shown["metadata"]["recovery_frames"] == [5, 10] and shown["videos"][0]["key"] == VIDEO_KEY
    svg = ET.parse(picture).getroot()
    assert len(svg.findall(f"{SVG}image")) == 4
    assert len(svg.findall(f"{SVG}polyline")) == 18 + 12 + 15 + 18  # one line per value of each feature
    rects = [r for r in svg.findall(f"{SVG}rect") if r.get("fill") in ("#f0c36d", "#f4a6a6", "#a6dba0")]
    assert len(rects) == 4 * (2 + 2)  # per panel: two intervention spans, the failure and the recovery band
    assert [p.name for p in picture.parent.iterdir()] == ["episode.svg"]  # no partial file left behind

    for args, error in ((("--episode", "7"), "--episode 7: D_a@v2 has episodes 0..1"),
                        (("--episode", "0", "--features", "nope"), "--features 'nope': D_a@v2 has no such feature"),
                        (("--episode", "0", "--svg", str(tmp_path / "no" / "x.svg")), "does not exist"),
                        (("--episode", "0", "--frames", "-1"), "--frames -1")):
        code, _, err = cli("episodes", "show", "D_a", *args)
        assert code != 0 and err.count("\n") == 1 and error in err, (args, err)
    assert not (tmp_path / "no").exists()
