"""Tags, verify, rm, gc and export on a store holding real versions."""

import os

import pytest

from flywheel.episode_meta import METADATA_FILE
from flywheel.errors import ConflictError, NotFoundError, UsageError
from flywheel.store.add import add_dataset
from flywheel.store.export import export_version
from flywheel.store.manifest import walk_files
from flywheel.store.records import Lineage
from flywheel.store.remove import collect_garbage, remove_version
from flywheel.store.staging import commit, staging
from flywheel.store.tag import tag_version, untag
from flywheel.store.verify import verify

VIDEO = "videos/observation.images.wrist/chunk-000/file-000.mp4"


def derive(store, parent, name, note):
    """A child version sharing every file of `parent` plus one note, as dataset operations build them."""
    with staging(store) as area:
        for entry in store.catalog.files(parent.key):
            area.link(entry)
        (area.path / "NOTES.txt").write_text(note)
        return commit(store, area, name, summary=parent.summary, episodes=store.catalog.episodes(parent.key),
                      lineage=Lineage("derive", {"note": note}),
                      parents=[parent]).version


def test_tags_move_and_versions_do_not(store, sample_source, other_source):
    v1 = add_dataset(store, "D_uni", sample_source).version
    v2 = add_dataset(store, "D_uni", other_source).version
    tagged, previous = tag_version(store, "D_uni@v1", "best")
    assert tagged.tags == ("best",) and previous is None
    moved, previous = tag_version(store, "D_uni@v2", "best")
    assert moved.key == v2.key and previous.key == v1.key
    assert store.resolve("D_uni@best").id == v2.id
    assert store.resolve("D_uni@v1").id == v1.id
    assert untag(store, "D_uni", "best").key == v2.key
    with pytest.raises(NotFoundError):
        store.resolve("D_uni@best")
    with pytest.raises(UsageError):
        tag_version(store, "D_uni@v1", "v7")


def test_derived_versions_record_lineage_and_share_bytes(store, sample_source):
    parent = add_dataset(store, "D_uni", sample_source).version
    child = derive(store, parent, "D_orient", "orientation recoveries")
    assert [p.key for p in child.parents] == [parent.key]
    assert child.parents[0].id == parent.id
    assert child.lineage.operation == "derive" and child.lineage.params == {"note": "orientation recoveries"}
    assert os.stat(store.path(child) / VIDEO).st_ino == os.stat(store.path(parent) / VIDEO).st_ino


def test_verify_passes_on_a_clean_store_and_lists_every_problem(store, sample_source, other_source):
    v1 = add_dataset(store, "D_uni", sample_source).version
    add_dataset(store, "D_uni", other_source)
    assert verify(store).ok
    folder = store.path(v1)
    changed = folder / "meta" / "stats.json"
    os.chmod(changed, 0o644)
    changed.write_text("{}")
    (folder / "meta" / "tasks.parquet").unlink()
    (folder / "surprise.txt").write_text("hello")
    report = verify(store, ["D_uni@v1"])
    found = {(p.kind, p.path) for p in report.problems}
    assert found == {("changed", "meta/stats.json"), ("missing", "meta/tasks.parquet"), ("extra", "surprise.txt")}
    assert verify(store, ["D_uni@v2"]).ok


def test_rm_refuses_tagged_versions_and_parents(store, sample_source):
    parent = add_dataset(store, "D_uni", sample_source, tags=["keep"]).version
    child = derive(store, parent, "D_orient", "x")
    with pytest.raises(ConflictError, match="tagged"):
        remove_version(store, "D_uni@v1")
    untag(store, "D_uni", "keep")
    with pytest.raises(ConflictError, match="parent of D_orient@v1"):
        remove_version(store, "D_uni@v1")
    remove_version(store, str(child.key))
    remove_version(store, "D_uni@v1")
    assert store.catalog.versions() == []
    assert verify(store).ok


def test_a_removed_versions_number_is_never_given_again(store, sample_source, other_source):
    add_dataset(store, "D_uni", sample_source)
    removed = add_dataset(store, "D_uni", other_source).version
    remove_version(store, "D_uni@v2")
    with pytest.raises(NotFoundError, match=r"D_uni has no version v2 \(it was removed\) \(latest is v1\)"):
        store.resolve("D_uni@v2")
    again = add_dataset(store, "D_uni", other_source).version  # reports and cards that said D_uni@v2 meant that
    assert str(again.key) == "D_uni@v3" and again.id == removed.id
    assert str(store.resolve("D_uni~1").key) == "D_uni@v1"  # ~ counts the versions `datasets log` lists
    assert store.catalog.retired("D_uni") == {2: removed.id}


def test_gc_frees_only_bytes_no_version_uses(store, sample_source, tmp_path, variant):
    a = add_dataset(store, "D_uni", variant(sample_source, tmp_path / "a", "a", extra_bytes=4096)).version
    b = add_dataset(store, "D_uni", variant(sample_source, tmp_path / "b", "b", extra_bytes=8192)).version
    remove_version(store, str(a.key))
    report = collect_garbage(store)
    assert report.objects == 2  # a's NOTES.txt and blob.bin; everything else b still uses
    assert report.bytes == 4096 + 1
    assert verify(store).ok
    assert collect_garbage(store).objects == 0
    remove_version(store, str(b.key))
    assert collect_garbage(store).bytes == b.bytes
    assert not [p for p in store.layout.objects.rglob("*") if p.is_file()]


def _everything_on_disk(store) -> dict:
    """Each path under the store with its inode and modification time (the lock's, which opening touches, aside)."""
    return {path: (path.stat().st_ino, path.stat().st_mtime_ns) for path in store.root.rglob("*")
            if path != store.layout.lock}


def test_gc_dry_run_reports_what_gc_then_does_and_removes_nothing(store, sample_source, tmp_path, variant, cli):
    a = add_dataset(store, "D_uni", variant(sample_source, tmp_path / "a", "a", extra_bytes=4096)).version
    add_dataset(store, "D_uni", variant(sample_source, tmp_path / "b", "b", extra_bytes=8192))
    remove_version(store, str(a.key))
    staged = store.layout.staging / "killed-writer"
    orphan = store.layout.root / "D_lost" / "v1"  # a version folder the catalog never got
    for folder in (staged, orphan):
        folder.mkdir(parents=True)
        (folder / "part.bin").write_bytes(b"x" * 100)
    before = _everything_on_disk(store)

    dry = collect_garbage(store, dry_run=True)
    assert _everything_on_disk(store) == before
    assert (dry.objects, dry.bytes, dry.leftovers, dry.cache_entries) == (2, 4096 + 1, 2, 1) and dry.dry_run
    assert set(dry.leftover_paths) == {staged, orphan}
    code, out, _ = cli("--store", str(store.root), "datasets", "gc", "--dry-run")
    assert code == 0 and out.startswith("would free 4.0 KiB in 2 stored file(s); ") and dry.cache_bytes > 0
    assert " removed version(s); would remove 2 leftover(s)\n" in out
    assert f"  leftover: {orphan}" in out and "nothing was removed" in out
    assert _everything_on_disk(store) == before

    done = collect_garbage(store)
    assert [getattr(done, field) for field in ("objects", "bytes", "leftover_paths", "cache_entries", "cache_bytes")] \
        == [getattr(dry, field) for field in ("objects", "bytes", "leftover_paths", "cache_entries", "cache_bytes")]
    assert not staged.exists() and not orphan.exists() and verify(store).ok
    assert collect_garbage(store, dry_run=True).objects == 0


def test_export_is_a_plain_writable_copy_that_lerobot_loads(store, sample_source, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    version = add_dataset(store, "D_uni", sample_source).version
    destination = export_version(store, "D_uni", tmp_path / "exported")
    assert sorted(walk_files(destination)) == sorted([*walk_files(sample_source), METADATA_FILE])
    video = destination / VIDEO
    assert os.stat(video).st_ino != os.stat(store.path(version) / VIDEO).st_ino
    assert os.access(video, os.W_OK) and os.stat(video).st_mode & 0o200
    assert len(LeRobotDataset("test/exported", root=destination, video_backend="pyav")) == 20
    with pytest.raises(ConflictError, match="not an empty folder"):
        export_version(store, "D_uni", destination)
    for inside in (store.root / "D_uni" / "v9", store.root / ".flywheel" / "copy"):  # v9 would collide later
        with pytest.raises(UsageError, match="inside the store .*; export to a folder outside it"):
            export_version(store, "D_uni", inside)
        assert not inside.exists()


def test_export_refuses_to_copy_damaged_bytes(store, sample_source, tmp_path):
    from flywheel.errors import IntegrityError

    version = add_dataset(store, "D_uni", sample_source).version
    stats = store.path(version) / "meta" / "stats.json"
    os.chmod(stats, 0o644)
    stats.write_text("{}")
    with pytest.raises(IntegrityError, match="verify"):
        export_version(store, "D_uni", tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_a_damaged_object_is_replaced_by_a_fresh_copy_on_the_next_add(store, sample_source, tmp_path, variant):
    version = add_dataset(store, "D_uni", sample_source).version
    stats = store.path(version) / "meta" / "stats.json"
    os.chmod(stats, 0o644)
    stats.write_text("{}")
    add_dataset(store, "D_uni", variant(sample_source, tmp_path / "again", "again"))
    assert verify(store, ["D_uni@v2"]).ok


def test_an_exported_version_re_added_keeps_its_episode_metadata(store, sample_source, tmp_path):
    from flywheel.algebra.episodes import set_metadata

    add_dataset(store, "D_uni", sample_source)
    edited = set_metadata(store, "D_uni", episodes=[1], values={"operator": "ana", "success": True}).version
    exported = export_version(store, str(edited.key), tmp_path / "shared")
    again = add_dataset(store, "D_elsewhere", exported).version
    assert again.id == edited.id
    assert store.catalog.episodes(again.key)[1].metadata == {"source": "external", "success": True, "operator": "ana"}


@pytest.mark.parametrize("relative", ["../outside.parquet", "data/../../outside.parquet", "/tmp/outside.parquet", ""])
def test_a_staged_file_cannot_be_placed_outside_the_version_folder(store, sample_source, relative):
    source = sample_source / "meta" / "info.json"
    with staging(store) as area:
        with pytest.raises(ValueError, match="points outside the version folder"):
            area.ingest(source, relative)
        area.ingest(source, "meta/info.json")
        area.link_file(area.path / "meta" / "info.json", "meta/deeper/again.json")
        assert (area.path / "meta" / "deeper" / "again.json").samefile(area.path / "meta" / "info.json")
    assert not (store.root.parent / "outside.parquet").exists()


def test_gc_removes_the_partial_files_of_writers_killed_long_ago_and_leaves_recent_ones(store, sample_source):
    import subprocess
    import sys

    version = add_dataset(store, "D_uni", sample_source).version
    folder = store.layout.cache / "summaries" / version.id  # a version's cache entry, kept by gc
    killed = ("import os, signal, sys\nfrom flywheel.atomic_files import replaced\n"
              "with replaced(__import__('pathlib').Path(sys.argv[1]), 'wb') as out:\n"
              "    out.write(b'x' * 1000); out.flush(); os.kill(os.getpid(), signal.SIGKILL)\n")
    for name in ("old.npz", "recent.npz"):
        done = subprocess.run([sys.executable, "-c", killed, str(folder / name)], capture_output=True)
        assert done.returncode == -9
    old, recent = (next(folder.glob(f".{name}.*.partial")) for name in ("old.npz", "recent.npz"))
    os.utime(old, (old.stat().st_atime - 7200, old.stat().st_mtime - 7200))  # two hours since it was written
    report = collect_garbage(store)
    assert (report.partial_files, report.partial_bytes) == (1, 1000)
    assert not old.exists() and recent.exists()  # a writer may still be at work on a recent one
    assert collect_garbage(store).partial_files == 0
