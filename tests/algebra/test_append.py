"""Registering written parts: a part inspected as it arrives (what a session does while its workers run)
commits to the same version as one inspected at registration."""

import shutil

import numpy as np

from flywheel.algebra.append import WrittenPart, commit_episodes, inspected
from flywheel.lerobot_format import inspect_dataset
from flywheel.store.records import Lineage
from flywheel.store.staging import staging
from flywheel.store.store import Store


def _parts(sample_source, other_source, tmp_path):
    roots = [shutil.copytree(source, tmp_path / name) for source, name in ((sample_source, "a"), (other_source, "b"))]
    return [WrittenPart(root, [{"operator": f"op{i}", "episode": e} for e in range(len(inspect_dataset(root).episodes))],
                        f"part {i}") for i, root in enumerate(roots)]


def _commit(root, parts):
    with Store.open(root) as store, staging(store) as area:
        version = commit_episodes(store, area, parts, latest=None, into="D", lineage=Lineage(operation="collect")).version
        return version.id, [(e.content_hash, e.length, e.metadata) for e in store.catalog.episodes(version.key)]


def test_a_part_inspected_on_arrival_commits_as_at_registration(sample_source, other_source, tmp_path):
    parts = _parts(sample_source, other_source, tmp_path)
    early = [inspected(part) for part in parts]
    assert all(part.scan is not None for part in early)
    assert [e.content_hash for e in early[1].scan.episodes] == [e.content_hash for e in inspect_dataset(parts[1].root).episodes]
    assert _commit(tmp_path / "late", parts) == _commit(tmp_path / "early", early)


def test_a_part_that_does_not_inspect_is_left_for_registration_to_report(sample_source, tmp_path):
    root = shutil.copytree(sample_source, tmp_path / "broken")
    (root / "meta" / "info.json").unlink()
    part = WrittenPart(root, [], "broken part")
    assert inspected(part) is part


def _set_file_sizes(root, *, data_mb, video_mb):
    import json

    info = json.loads((root / "meta" / "info.json").read_text())
    info.update(data_files_size_in_mb=data_mb, video_files_size_in_mb=video_mb)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))


def test_fresh_parts_share_files_as_lerobot_fills_them_and_stored_files_stay_linked(
        sample_source, other_source, tmp_path, assert_stats):
    """A session registers each episode as a part of its own: joined into shared data and video files up to
    LeRobot's file sizes (a month of sessions was one file per episode and camera), frames and hashes as
    the parts hold them; the version appended to keeps its files, linked."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    parts = _parts(sample_source, other_source, tmp_path) + _parts(sample_source, other_source, tmp_path / "more")
    video_bytes = sum((p.root / "videos").rglob("*.mp4").__next__().stat().st_size for p in parts[:2])
    for part in parts:  # the first two parts fit in one video file, not the third
        _set_file_sizes(part.root, data_mb=100, video_mb=(video_bytes + 1) / 2**20)
    with Store.open(tmp_path / "store") as store:
        with staging(store) as area:
            first = commit_episodes(store, area, parts[:1], latest=None, into="D", lineage=Lineage(operation="collect"))
        with staging(store) as area:
            appended = commit_episodes(store, area, parts[1:], latest=first.version, into="D",
                                       lineage=Lineage(operation="collect")).version
        root = store.path(appended)
        assert sorted(p.name for p in (root / "data" / "chunk-000").iterdir()) == ["file-000.parquet", "file-001.parquet"]
        videos = sorted(p.name for p in (root / "videos" / "observation.images.wrist" / "chunk-000").iterdir())
        assert videos == ["file-000.mp4", "file-001.mp4", "file-002.mp4"]  # the stored one, then two of the parts
        stored = store.path(first.version) / "data" / "chunk-000" / "file-000.parquet"
        assert (root / "data" / "chunk-000" / "file-000.parquet").stat().st_ino == stored.stat().st_ino  # linked
        hashes = [e.content_hash for part in parts for e in inspect_dataset(part.root).episodes]
        assert [e.content_hash for e in store.catalog.episodes(appended.key)] == hashes
        dataset = LeRobotDataset("test/joined", root=root, video_backend="pyav")
        sources = [LeRobotDataset("test/part", root=part.root, video_backend="pyav") for part in parts]
        frames = [(source, i) for source in sources for i in range(len(source))]
        assert len(dataset) == len(frames)
        for position in (0, len(sources[0]), len(frames) - 1, len(frames) // 2):
            source, i = frames[position]
            assert np.array_equal(dataset[position]["observation.images.wrist"], source[i]["observation.images.wrist"])
            assert np.array_equal(dataset[position]["observation.state"], source[i]["observation.state"])
        assert_stats(store, "D")
