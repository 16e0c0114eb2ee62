"""A store copied without its hard links: `du` counts the copies, `gc` checks them and links them again."""

import os
import shutil

from flywheel.store.relink import relink_copies
from flywheel.store.remove import collect_garbage
from flywheel.store.store import Store
from flywheel.store.usage import disk_usage
from flywheel.store.verify import verify


def _bodies_on_disk(store) -> int:
    """Bytes the objects and the version folders take, each file on disk once however many links it has."""
    seen, total = set(), 0
    roots = [store.layout.objects, *(store.path(version) for version in store.catalog.versions())]
    for path in (path for root in roots for path in root.rglob("*") if path.is_file()):
        stat = path.stat()
        if (stat.st_dev, stat.st_ino) not in seen:
            seen.add((stat.st_dev, stat.st_ino))
            total += stat.st_size
    return total


def _version_files(store):
    for version in store.catalog.versions():
        for entry in store.catalog.files(version.key):
            yield entry, store.path(version) / entry.path


def _copied_store(algebra_store, tmp_path) -> Store:
    from flywheel.algebra.merge import merge_versions

    merge_versions(algebra_store, ["D_a", "D_b"], into="D_ab")  # shares D_a's data file and both parents' videos
    copy = tmp_path / "copied"
    shutil.copytree(algebra_store.root, copy)  # like `cp -r` or `rsync -a` without -H: every link a file of its own
    return Store.open(copy)


def test_gc_links_a_copied_stores_files_again_and_frees_the_copies(algebra_store, tmp_path, cli):
    with _copied_store(algebra_store, tmp_path) as store:
        before = disk_usage(store)
        assert before.copied_bytes == _bodies_on_disk(store) - before.stored_bytes > 0

        files = len(list(_version_files(store)))  # every one is a copy now
        estimate = collect_garbage(store, dry_run=True).relinked
        assert (estimate.files, estimate.freed_bytes) == (files, before.copied_bytes)
        assert disk_usage(store).copied_bytes == before.copied_bytes  # the dry run linked nothing
        code, out, _ = cli("--store", str(store.root), "datasets", "gc")
        assert code == 0 and f"linked {files} version file(s)" in out and "left " not in out
        for entry, path in _version_files(store):
            assert os.path.samefile(path, store.layout.object_path(entry.sha256)), path
        assert disk_usage(store).copied_bytes == 0
        assert _bodies_on_disk(store) == before.stored_bytes
        assert verify(store).ok
        assert collect_garbage(store).relinked.files == 0  # a second gc finds nothing to do


def test_bodies_lost_from_objects_come_back_from_versions_and_changed_copies_stay(algebra_store, tmp_path):
    with _copied_store(algebra_store, tmp_path) as store:
        shutil.rmtree(store.layout.objects)
        store.layout.objects.mkdir()
        entry, changed = next((e, p) for e, p in _version_files(store) if p.name == "info.json")
        os.chmod(changed, 0o644)
        changed.write_text(changed.read_text() + " ")

        report = relink_copies(store)
        assert report.changed == (changed,)
        assert report.files > 0
        assert not store.layout.object_path(entry.sha256).exists() or entry.sha256 != _sha(changed)
        for each, path in _version_files(store):
            if path != changed:
                assert os.path.samefile(path, store.layout.object_path(each.sha256)), path
        problems = verify(store).problems
        assert [(p.kind, p.path) for p in problems] == [("changed", "meta/info.json")]


def test_a_damaged_object_is_replaced_by_a_version_file_that_checks_out(algebra_store, tmp_path):
    with _copied_store(algebra_store, tmp_path) as store:
        entry, path = next(_version_files(store))
        stored = store.layout.object_path(entry.sha256)
        os.chmod(stored, 0o644)
        with open(stored, "r+b") as body:  # same size, other bytes: only reading it tells
            first = body.read(1)
            body.seek(0)
            body.write(bytes([first[0] ^ 0xFF]))

        report = relink_copies(store)
        assert report.changed == ()
        assert _sha(stored) == entry.sha256 and os.path.samefile(path, stored)
        assert verify(store).ok


def _sha(path) -> str:
    from flywheel.store.manifest import hash_file

    return hash_file(path)[0]
