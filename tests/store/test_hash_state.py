"""`verify --quick`: a file unchanged since it was last found intact is not read again; what changed is."""

from __future__ import annotations

import os

import pytest

from flywheel.store import manifest as manifest_module
from flywheel.store import verify as verify_module
from flywheel.store.add import add_dataset
from flywheel.store.hash_state import FILE_NAME, HashState
from flywheel.store.verify import verify


@pytest.fixture
def reads(monkeypatch):
    """The paths verify reads to hash, in order."""
    read = []
    real = manifest_module.hash_file

    def hash_file(path, **kwargs):
        read.append(path)
        return real(path, **kwargs)

    monkeypatch.setattr(verify_module, "hash_file", hash_file)
    return read


def test_what_a_commit_stored_is_not_read_again_until_it_changes(store, sample_source, reads, write_through):
    version = add_dataset(store, "D_uni", sample_source).version
    files = len(store.catalog.files(version.key))
    quick = verify(store, quick=True)
    assert quick.ok and reads == [] and quick.unchanged == quick.files == files  # the commit hashed them
    full = verify(store)
    assert full.ok and len(reads) == files and full.unchanged == 0  # a plain verify reads everything
    data = next(store.path(version) / e.path for e in store.catalog.files(version.key) if e.path.startswith("data/"))
    write_through(data)
    reads.clear()
    quick = verify(store, quick=True)
    assert [p.kind for p in quick.problems] == ["changed"] and reads == [data] and quick.unchanged == files - 1


def test_a_change_that_keeps_the_modification_time_is_missed_by_quick_and_found_by_verify(store, sample_source,
                                                                                       write_through):
    version = add_dataset(store, "D_uni", sample_source).version
    entry = next(e for e in store.catalog.files(version.key) if e.path.startswith("videos/"))
    write_through(store.path(version) / entry.path, keep_time=True)
    assert verify(store, quick=True).ok  # the documented limit
    assert [p.path for p in verify(store).problems] == [entry.path]
    assert [p.path for p in verify(store, quick=True).problems] == [entry.path]  # the damage was not remembered


def test_a_version_file_swapped_for_another_file_is_read(store, sample_source, reads):
    version = add_dataset(store, "D_uni", sample_source).version
    entry = next(e for e in store.catalog.files(version.key) if e.path.startswith("meta/info"))
    path = store.path(version) / entry.path
    copy = path.with_name("copy")
    copy.write_bytes(path.read_bytes())
    os.replace(copy, path)  # same bytes, another inode
    assert verify(store, quick=True).ok and reads == [path]


def test_adding_bytes_the_store_holds_damaged_at_the_same_size_stores_the_fresh_copy(store, sample_source,
                                                                                    write_through):
    first = add_dataset(store, "D_uni", sample_source).version
    entry = next(e for e in store.catalog.files(first.key) if e.path.startswith("videos/"))
    write_through(store.path(first) / entry.path)  # the object, one inode with D_uni@v1's file
    again = add_dataset(store, "D_again", sample_source).version
    assert verify(store, [str(again.key)]).ok  # it used to link the damaged body, unseen
    assert [p.path for p in verify(store, [str(first.key)]).problems] == [entry.path]


def test_a_lost_or_unreadable_state_only_means_reading_everything(store, sample_source, reads):
    add_dataset(store, "D_uni", sample_source)
    (store.layout.cache / FILE_NAME).write_bytes(b"not a database")
    report = verify(store, quick=True)
    assert report.ok and report.unchanged == 0 and len(reads) == report.files
    assert verify(store, quick=True).unchanged == report.files  # the damaged state was written anew
    (store.layout.cache / FILE_NAME).unlink()
    assert HashState.of(store).intact(os.stat(store.layout.catalog)) is None
    assert verify(store, quick=True).ok


def test_gc_forgets_the_bodies_it_removes(store, sample_source, other_source):
    import sqlite3

    from flywheel.store.remove import collect_garbage, remove_version

    add_dataset(store, "D_a", sample_source)
    add_dataset(store, "D_b", other_source)
    remove_version(store, "D_b")
    collect_garbage(store)
    stored = {(s.st_dev, s.st_ino) for s in (p.stat() for p in store.layout.objects.rglob("*") if p.is_file())}
    with sqlite3.connect(store.layout.cache / FILE_NAME) as db:
        remembered = {(dev, ino) for dev, ino in db.execute("SELECT dev, ino FROM intact")}
    assert remembered == stored and verify(store, quick=True).unchanged == verify(store).files
