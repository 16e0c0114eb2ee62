"""`flywheel restat`: the same frames and files, every numeric statistic computed from the frames."""

from __future__ import annotations

import json

import numpy as np

from flywheel.algebra.diff import diff_versions
from flywheel.algebra.restat import restat_version
from flywheel.algebra.stats_audit import audit_stats
from flywheel.store.add import add_dataset

VIDEO_KEY = "observation.images.wrist"


def test_restat_writes_the_frames_own_statistics_and_keeps_every_frame_and_file(store, tmp_path, held_wrist_folder):
    added = add_dataset(store, "D_held", held_wrist_folder(tmp_path / "held", spread=6e-4)).version
    assert not audit_stats(store, added).ok
    result = restat_version(store, "D_held", into="D_held", message="LeRobot's std")
    version = result.version
    assert result.created and audit_stats(store, version).ok
    assert (version.lineage.operation, version.lineage.params) == ("restat", {"source": "D_held@v1"})
    assert [p.key for p in version.parents] == [added.key]
    report = diff_versions(store, "D_held@v1", "D_held@v2")
    assert report.added == report.removed == [] and report.schema == []  # the same content, episode by episode
    assert _bodies(store, version, "data/") == _bodies(store, added, "data/")  # rows linked as stored
    assert _bodies(store, version, "meta/") != _bodies(store, added, "meta/")
    again = restat_version(store, "D_held@v2", into="D_held")
    assert not again.created and again.version.key == version.key  # its statistics are the frames' already


def test_restat_keeps_videos_and_camera_statistics_and_its_output_loads(assert_stats, store, sample_source):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    added = add_dataset(store, "D_a", sample_source).version
    version = restat_version(store, "D_a", into="D_restat").version
    assert _bodies(store, version, "videos/") == _bodies(store, added, "videos/")
    assert audit_stats(store, version).ok
    assert_stats(store, "D_restat")
    before, after = (_episode_stats(store, v, VIDEO_KEY) for v in (added, version))
    assert before == after  # sampled from frames LeRobot decoded: kept, not redone
    stored = json.loads((store.path(version) / "meta" / "stats.json").read_text())
    frames = LeRobotDataset("test/a", root=store.path(version)).hf_dataset.with_format("numpy")
    state = np.asarray(frames["observation.state"], dtype=np.float64)
    np.testing.assert_allclose(stored["observation.state"]["q99"], _lerobot_quantile(state, 0.99), rtol=1e-6)


def _bodies(store, version, prefix: str) -> dict[str, str]:
    return {e.path: e.sha256 for e in store.catalog.files(version.key) if e.path.startswith(prefix)}


def _episode_stats(store, version, key: str) -> list:
    from flywheel.algebra.source import SourceVersion

    source = SourceVersion(store, version)
    return [{stat: np.asarray(source.column_values(column)[i]).tolist() for stat, column in
             sorted(source.stats_columns[key].items())} for i in range(len(source.episodes))]


def _lerobot_quantile(values: np.ndarray, q: float) -> np.ndarray:
    from lerobot.datasets.compute_stats import get_feature_stats

    return get_feature_stats(values, axis=0, keepdims=False)[f"q{int(q * 100):02d}"]


def test_restat_of_images_stored_in_the_data_files_keeps_them_and_their_statistics(assert_stats, store, image_sources):
    added = add_dataset(store, "D_img", image_sources[0]).version
    version = restat_version(store, "D_img", into="D_img").version
    key = next(k for k, f in json.loads((store.path(added) / "meta" / "info.json").read_text())["features"].items()
               if f["dtype"] == "image")
    assert _episode_stats(store, version, key) == _episode_stats(store, added, key)
    assert audit_stats(store, version).ok
    assert_stats(store, "D_img", video_key=key)
