import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

from flywheel.episode_meta import METADATA_FILE
from flywheel.errors import InvalidDatasetError, NotFoundError, UsageError
from flywheel.store.add import add_dataset
from flywheel.store.manifest import walk_files


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/loaded", root=root, video_backend="pyav")


def test_registered_version_loads_with_lerobot_and_yields_the_source_frames(store, sample_source):
    version = add_dataset(store, "D_uni", sample_source, message="first").version
    stored, original = _load(store.path(version)), _load(sample_source)
    assert len(stored) == len(original) == 20
    assert stored.meta.video_keys == ["observation.images.wrist"]
    for index in range(len(original)):
        a, b = stored[index], original[index]
        assert a.keys() == b.keys()
        for key, value in b.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(a[key], value), (index, key)
            else:
                assert a[key] == value


def test_catalog_summary_describes_the_dataset(store, sample_source):
    version = add_dataset(store, "D_uni", sample_source, message="first", user="alice").version
    assert (version.name, version.seq) == ("D_uni", 1)
    assert len(version.id) == 64
    assert version.summary.episodes == 2 and version.summary.frames == 20 and version.summary.fps == 30
    assert version.summary.features["observation.state"].shape == (18,)
    assert version.summary.features["observation.images.wrist"].dtype == "video"
    assert version.summary.tasks == ("pick up the object on the table and place it in the box",)
    assert version.lineage.operation == "add" and version.lineage.params["source"] == str(sample_source)
    assert version.lineage.user == "alice" and version.lineage.message == "first"
    assert version.lineage.created and version.lineage.flywheel_version
    metadata_file = store.path(version) / METADATA_FILE
    assert version.bytes == metadata_file.stat().st_size + sum(
        (sample_source / p).stat().st_size for p in walk_files(sample_source))
    manifest = {entry.path: entry for entry in store.catalog.files(version.key)}
    assert store.catalog.file(version.key, "meta/stats.json") == manifest["meta/stats.json"]
    assert store.catalog.file(version.key, "meta/no-such.json") is None


def test_episodes_are_indexed_with_content_hashes_and_default_metadata(store, sample_source, other_source):
    version = add_dataset(store, "D_uni", sample_source).version
    episodes = store.catalog.episodes(version.key)
    assert [(e.index, e.length) for e in episodes] == [(0, 10), (1, 10)]
    assert all(len(e.content_hash) == 64 for e in episodes)
    assert episodes[0].content_hash != episodes[1].content_hash
    assert episodes[0].metadata == {"source": "external", "success": None}
    assert episodes[0].task == version.summary.tasks[0]
    # the same episodes registered elsewhere hash the same; different ones do not
    again = store.catalog.episodes(add_dataset(store, "D_copy", sample_source).version.key)
    other = store.catalog.episodes(add_dataset(store, "D_other", other_source).version.key)
    assert [e.content_hash for e in again] == [e.content_hash for e in episodes]
    assert not {e.content_hash for e in other} & {e.content_hash for e in episodes}


def test_versions_are_numbered_per_name_and_identical_content_is_not_a_new_version(store, sample_source, other_source):
    first = add_dataset(store, "D_uni", sample_source)
    second = add_dataset(store, "D_uni", other_source)
    again = add_dataset(store, "D_uni", sample_source)
    elsewhere = add_dataset(store, "D_hand", sample_source)
    assert (first.version.seq, second.version.seq) == (1, 2)
    assert not again.created and again.version.key == first.version.key
    assert elsewhere.created and elsewhere.version.seq == 1 and elsewhere.version.id == first.version.id


def test_a_hub_download_is_added_as_its_files_without_the_tools_folders(store, sample_source, tmp_path):
    """The hub's cache links each file to its blob; a `local_dir` download leaves `.cache/huggingface`, a clone
    `.git`: the version is the dataset's files alone, the same version as the folder they came from."""
    snapshot, blobs = tmp_path / "snapshot", tmp_path / "blobs"
    blobs.mkdir()
    for relative in walk_files(sample_source):
        blob = blobs / str(len(list(blobs.iterdir())))
        blob.write_bytes((sample_source / relative).read_bytes())
        (snapshot / relative).parent.mkdir(parents=True, exist_ok=True)
        (snapshot / relative).symlink_to(blob)
    for tool_file in (".cache/huggingface/download/meta/info.json.metadata", ".git/lfs/objects/ab/cd/x"):
        (snapshot / tool_file).parent.mkdir(parents=True, exist_ok=True)
        (snapshot / tool_file).write_text("a download's record")
    version = add_dataset(store, "D_hub", snapshot).version
    assert version.id == add_dataset(store, "D_local", sample_source).version.id
    assert not any(p.is_symlink() for p in store.path(version).rglob("*"))


def test_identical_files_are_stored_once_and_are_read_only(store, sample_source, tmp_path, variant):
    source_b = variant(sample_source, tmp_path / "b", "second copy")
    a = add_dataset(store, "D_uni", sample_source).version
    b = add_dataset(store, "D_uni", source_b).version
    shared = "videos/observation.images.wrist/chunk-000/file-000.mp4"
    stat_a, stat_b = os.stat(store.path(a) / shared), os.stat(store.path(b) / shared)
    assert (stat_a.st_dev, stat_a.st_ino) == (stat_b.st_dev, stat_b.st_ino)
    objects = [p for p in store.layout.objects.rglob("*") if p.is_file()]
    assert len(objects) == a.files + 1  # b adds only NOTES.txt
    for path in walk_files(store.path(b)):
        mode = os.stat(store.path(b) / path).st_mode
        assert not mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH), path


def test_tags_on_add_and_every_reference_form(store, sample_source, other_source):
    v1 = add_dataset(store, "D_uni", sample_source, tags=["baseline"]).version
    v2 = add_dataset(store, "D_uni", other_source).version
    assert store.resolve("D_uni").key == v2.key
    assert store.resolve("D_uni@v1").key == v1.key
    assert store.resolve("D_uni@latest").key == v2.key
    assert store.resolve("D_uni@baseline").key == v1.key
    assert store.resolve(f"D_uni@{v2.id[:8]}").key == v2.key
    assert store.resolve(f"D_uni@{v1.id}").key == v1.key
    assert store.resolve("D_uni~1").key == store.resolve("D_uni@latest~").key == v1.key
    assert store.resolve(f"D_uni@{v2.id[:8]}~1").key == store.resolve("D_uni@baseline~0").key == v1.key
    with pytest.raises(NotFoundError, match=r"^D_uni@baseline~1: D_uni has 0 versions before v1; see `flywheel datasets log D_uni`$"):
        store.resolve("D_uni@baseline~1")
    with pytest.raises(NotFoundError, match="no version v9"):
        store.resolve("D_uni@v9")
    with pytest.raises(NotFoundError, match="no dataset named"):
        store.resolve("D_nope")
    with pytest.raises(NotFoundError):
        store.resolve("D_uni@ffffffffffff" if not v1.id.startswith("ffff") else "D_uni@000000000000")


@pytest.mark.parametrize("name", ["../escape", "/abs", "", "a/b", ".flywheel"])
def test_unsafe_names_write_nothing(store, sample_source, name, tmp_path):
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(UsageError):
        add_dataset(store, name, sample_source)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_files_written_after_registration_do_not_reach_the_store(store, source_copy):
    version = add_dataset(store, "D_uni", source_copy).version
    (source_copy / "meta" / "info.json").write_text("{}")
    np.save(source_copy / "extra.npy", np.zeros(3))
    from flywheel.store.verify import verify

    assert verify(store, [str(version.key)]).ok


def test_a_lerobot_repo_id_names_the_dataset_in_lerobots_cache(store, sample_source, tmp_path, monkeypatch):
    """`lerobot-record --dataset.repo_id=me/task` writes to $HF_LEROBOT_HOME/me/task; `add D me/task` finds it
    there when no folder me/task is at hand, and a folder that is at hand comes first."""
    from lerobot.utils import constants

    home = tmp_path / "lerobot_home"
    shutil.copytree(sample_source, home / "me" / "task")
    monkeypatch.setattr(constants, "HF_LEROBOT_HOME", home)
    monkeypatch.chdir(tmp_path)
    version = add_dataset(store, "D_task", Path("me/task")).version
    assert version.lineage.params["source"] == str(home / "me" / "task")
    assert version.id == add_dataset(store, "D_copy", sample_source).version.id
    with pytest.raises(InvalidDatasetError, match=r"not a folder, and LeRobot's cache holds no dataset me/other \("):
        add_dataset(store, "D_other", Path("me/other"))
    (tmp_path / "me" / "task").mkdir(parents=True)  # a folder here, though no dataset: it is what was meant
    with pytest.raises(InvalidDatasetError, match=f"{tmp_path / 'me' / 'task'}/meta/info.json: missing"):
        add_dataset(store, "D_here", Path("me/task"))
