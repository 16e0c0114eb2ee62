"""What a commit lists is on disk before the catalog lists it: new bodies and the names of every file and folder
(a power loss cannot be simulated here; what is checked is that each is synced, and synced in time)."""

from __future__ import annotations

import errno
import os

import pytest

from flywheel.store.add import add_dataset


@pytest.fixture
def synced(monkeypatch):
    """Every fsync Flywheel makes, as ("file" | "folder", (device, inode)), in order; "catalog" when a version's
    catalog row is inserted."""
    events: list = []
    real_fsync = os.fsync

    def fsync(descriptor):
        stat = os.fstat(descriptor)
        events.append(("folder" if os.path.isdir(f"/proc/self/fd/{descriptor}") else "file",
                       (stat.st_dev, stat.st_ino)))
        return real_fsync(descriptor)

    monkeypatch.setattr(os, "fsync", fsync)
    return events


def _inode(path):
    stat = os.stat(path)
    return stat.st_dev, stat.st_ino


def _before_the_catalog(events, store, monkeypatch):
    real_insert = store.catalog.insert_version

    def insert_version(*args, **kwargs):
        events.append(("catalog", None))
        return real_insert(*args, **kwargs)

    monkeypatch.setattr(store.catalog, "insert_version", insert_version)


def test_an_added_version_is_on_disk_before_the_catalog_lists_it(store, sample_source, synced, monkeypatch):
    _before_the_catalog(synced, store, monkeypatch)
    version = add_dataset(store, "D_uni", sample_source).version
    assert synced.count(("catalog", None)) == 1
    done = set(synced[:synced.index(("catalog", None))])
    folder = store.path(version)
    for entry in store.catalog.files(version.key):  # a fresh store: every body is new
        body = store.layout.object_path(entry.sha256)
        assert ("file", _inode(body)) in done, entry.path
        assert ("folder", _inode(body.parent)) in done, entry.path
    for parent, _, _ in os.walk(folder):
        assert ("folder", _inode(parent)) in done, parent
    for named in (folder.parent, store.root, store.layout.objects):
        assert ("folder", _inode(named)) in done, named


def test_a_version_sharing_every_body_syncs_no_body_again(store, sample_source, synced, monkeypatch):
    from flywheel.algebra.filter import filter_version

    first = add_dataset(store, "D_uni", sample_source).version
    shared = {_inode(store.layout.object_path(entry.sha256)) for entry in store.catalog.files(first.key)
              if entry.path.startswith("videos/")}
    synced.clear()
    filter_version(store, "D_uni", where="true", into="D_all")  # videos linked, tables written anew
    assert shared and not shared & {inode for kind, inode in synced if kind == "file"}
    assert any(kind == "file" for kind, _ in synced)  # the tables it wrote


def test_a_registered_policy_is_on_disk_before_its_name(tmp_path, synced):
    from flywheel.policies.registry import PolicyRegistry

    registry = PolicyRegistry(tmp_path / "policies")
    staged = registry.staging()
    (staged / "model.safetensors").write_bytes(b"weights")
    weights = _inode(staged / "model.safetensors")
    version = registry.register("pi", staged, {"recipe": "uni"})
    assert ("file", weights) in synced and ("file", _inode(version.path / "card.json")) in synced
    assert synced.index(("file", weights)) < synced.index(("folder", _inode(version.path.parent)))
    assert ("folder", _inode(registry.root)) in synced


def test_a_durable_replace_syncs_the_file_then_its_new_name(tmp_path, synced):
    from flywheel.atomic_files import replaced

    with replaced(tmp_path / "record.json", "w", durable=True) as handle:
        handle.write("{}")
    assert synced == [("file", _inode(tmp_path / "record.json")), ("folder", _inode(tmp_path))]
    synced.clear()
    with replaced(tmp_path / "cache.bin") as handle:  # a cache file: rebuilt if lost, never synced
        handle.write(b"x")
    assert synced == []


@pytest.mark.parametrize("code, commits", [(errno.EINVAL, True), (errno.EIO, False)])
def test_a_filesystem_that_cannot_sync_still_commits_and_an_io_error_does_not(store, sample_source, monkeypatch,
                                                                            code, commits):
    def fsync(descriptor):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(os, "fsync", fsync)
    if commits:
        assert add_dataset(store, "D_uni", sample_source).created
    else:
        with pytest.raises(OSError, match="Input/output error"):
            add_dataset(store, "D_uni", sample_source)
        assert store.catalog.versions() == [] and list(store.layout.staging.iterdir()) == []
