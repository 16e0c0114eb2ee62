"""`datasets repair`: damaged or missing version files restored from an intact copy, here or in another store."""

from __future__ import annotations

import json
import os

import pytest

from flywheel.errors import ConflictError, UsageError
from flywheel.store.repair import repair
from flywheel.store.store import Store
from flywheel.store.transfer import open_remote, transfer
from flywheel.store.verify import verify


def _video(store, ref):
    version = store.resolve(ref)
    entry = next(e for e in store.catalog.files(version.key) if e.path.startswith("videos/"))
    return store.path(version) / entry.path, entry


@pytest.fixture
def shared(algebra_store):
    """D_a, and D_all derived from it (its videos shared by link), so one damaged body spoils both."""
    from flywheel.algebra.filter import filter_version

    filter_version(algebra_store, "D_a", where="true", into="D_all")
    return algebra_store


def test_a_body_damaged_through_a_link_is_restored_from_another_store(shared, tmp_path, write_through):
    with open_remote(tmp_path / "remote", create=True) as remote:
        transfer(shared, remote, ["D_all"])
    path, entry = _video(shared, "D_a")
    ids = {str(v.key): v.id for v in shared.catalog.versions()}
    write_through(path)
    assert {p.version for p in verify(shared).problems} == {"D_a@v1", "D_all@v1"}
    with Store.open(tmp_path / "remote") as donor:
        report = repair(shared, donor=donor)
    assert report.ok and len(report.restored) == 1
    (restored,) = report.restored
    assert restored.sha256 == entry.sha256 and restored.source.is_relative_to(tmp_path / "remote")
    assert sorted(restored.files) == sorted(f"{ref}/{entry.path}" for ref in ("D_a@v1", "D_all@v1"))
    assert verify(shared, quick=True).unchanged == verify(shared).files  # the restored body is known intact
    assert verify(shared).ok and {str(v.key): v.id for v in shared.catalog.versions()} == ids
    stored = shared.layout.object_path(entry.sha256)
    for ref in ("D_a", "D_all"):  # links to the restored body again, read-only
        assert os.stat(_video(shared, ref)[0]).st_ino == os.stat(stored).st_ino
    assert stored.stat().st_mode & 0o222 == 0
    assert list(shared.layout.staging.iterdir()) == []


def test_lost_version_files_come_back_from_their_stored_bodies_without_another_store(shared, tmp_path):
    path, entry = _video(shared, "D_all")
    path.unlink()
    folder = shared.path(shared.resolve("D_all")) / "meta" / "episodes"
    lost = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    folder.rename(tmp_path / "elsewhere")  # a whole folder gone
    report = repair(shared, ["D_all"])
    assert report.ok and report.versions == ["D_all@v1"] and len(report.restored) == 1 + len(lost)
    assert {r.sha256: r.source for r in report.restored}[entry.sha256] == shared.layout.object_path(entry.sha256)
    assert all(r.source.is_relative_to(shared.layout.objects) for r in report.restored)
    assert verify(shared).ok and path.is_file()
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()) == lost


def test_a_version_file_that_is_an_intact_copy_becomes_the_body_again(shared, write_through):
    import shutil

    path, entry = _video(shared, "D_all")
    copy = path.with_name("copy")
    shutil.copyfile(path, copy)  # as a store copied without its hard links holds it
    os.replace(copy, path)
    write_through(shared.layout.object_path(entry.sha256))  # and D_a's file with it, one inode
    report = repair(shared)
    assert report.ok and [r.source for r in report.restored] == [path]
    stored = shared.layout.object_path(entry.sha256)
    assert os.stat(stored).st_ino == os.stat(path).st_ino == os.stat(_video(shared, "D_a")[0]).st_ino
    assert verify(shared).ok


def test_a_body_with_no_intact_copy_is_named_and_nothing_changes(shared, tmp_path, write_through):
    with open_remote(tmp_path / "remote", create=True) as remote:
        transfer(shared, remote, ["D_a"])
        write_through(_video(remote, "D_a")[0])  # the other store's copy is damaged too: not taken
    path, entry = _video(shared, "D_a")
    write_through(path)
    before = path.read_bytes()
    with Store.open(tmp_path / "remote") as donor:
        report = repair(shared, donor=donor)
    assert not report.ok and report.restored == [] and report.unrepaired[0].sha256 == entry.sha256
    assert path.read_bytes() == before and len(verify(shared).problems) == 2


def test_a_dry_run_says_where_from_and_writes_nothing(shared):
    path, _ = _video(shared, "D_a")
    path.unlink()
    report = repair(shared, dry_run=True)
    assert report.dry_run and len(report.restored) == 1 and not path.exists()


def test_a_read_only_store_is_refused(shared, monkeypatch):
    monkeypatch.setattr(Store, "read_only", property(lambda self: True))
    with pytest.raises(ConflictError):
        repair(shared)


def test_the_repair_command(shared, cli, workspace, tmp_path, monkeypatch, write_through):
    monkeypatch.setenv("FLYWHEEL_STORE_PATH", str(shared.root))
    with open_remote(tmp_path / "remote", create=True) as remote:
        transfer(shared, remote, ["D_all"])
    path, _ = _video(shared, "D_a")
    write_through(path)
    code, out, err = cli("datasets", "repair", "--dry-run")
    assert code == 7 and "cannot restore D_a@v1/videos/" in out and "no intact copy in this store;" in out
    assert "repair left 1 problem(s)" in err and len(err.strip().splitlines()) == 1
    code, out, _ = cli("datasets", "repair", "D_a", "--from", str(tmp_path / "remote"), "--json", "--quick")
    assert code == 0, out
    data = json.loads(out)
    assert data["ok"] and len(data["restored"]) == 1 and len(data["restored"][0]["files"]) == 2
    code, out, _ = cli("datasets", "repair")
    assert code == 0 and "restored 0 version file(s)" in out and out.strip().endswith("ok")
    (shared.path(shared.resolve("D_a")) / "notes.txt").write_text("mine")
    code, out, _ = cli("datasets", "repair")
    assert code == 7 and "left D_a@v1/notes.txt as it is" in out and "`--move-extra DIR`" in out
    code, out, _ = cli("datasets", "repair", "--move-extra", str(tmp_path / "lost"))
    assert code == 0 and f"moved D_a@v1/notes.txt, which no manifest lists, to {tmp_path / 'lost/D_a/v1/notes.txt'}" in out


def test_extra_files_are_moved_out_of_the_version_folders_only_when_asked(shared, tmp_path):
    folder = shared.path(shared.resolve("D_a"))
    (folder / "notes.txt").write_text("mine")
    (folder / "images" / "cam").mkdir(parents=True)
    (folder / "images" / "cam" / "frame-0.png").write_bytes(b"png")
    (folder / "meta" / "stray.json").write_text("{}")
    report = repair(shared, ["D_a"])
    assert not report.ok and sorted(p.path for p in report.extra) == ["images/cam/frame-0.png", "meta/stray.json",
                                                                      "notes.txt"]
    assert (folder / "notes.txt").exists()
    lost = tmp_path / "lost"
    planned = repair(shared, ["D_a"], move_extra_to=lost, dry_run=True)
    assert planned.ok and len(planned.moved) == 3 and not lost.exists() and (folder / "notes.txt").exists()
    report = repair(shared, ["D_a"], move_extra_to=lost)
    assert report.ok and {m.to for m in report.moved} == {lost / "D_a" / "v1" / p for p in
                                                          ("notes.txt", "meta/stray.json", "images/cam/frame-0.png")}
    assert (lost / "D_a/v1/notes.txt").read_text() == "mine" and (lost / "D_a/v1/meta/stray.json").read_text() == "{}"
    assert not (folder / "images").exists() and (folder / "meta" / "info.json").exists()  # emptied folders go
    assert verify(shared, ["D_a"]).ok
    (folder / "notes.txt").write_text("again")
    with pytest.raises(ConflictError, match="exists already"):
        repair(shared, ["D_a"], move_extra_to=lost)  # never over a file moved before
    assert (folder / "notes.txt").read_text() == "again" and (lost / "D_a/v1/notes.txt").read_text() == "mine"
    with pytest.raises(UsageError, match="inside the store"):
        repair(shared, ["D_a"], move_extra_to=shared.root / "lost")
