"""A full disk: one line naming where, nothing half-stored, the store as it was."""

from __future__ import annotations

import errno
import os
import re

import pytest

from flywheel.errors import DiskFullError
from flywheel.store.add import add_dataset
from flywheel.store.staging import StagingArea
from flywheel.store.verify import verify


def _unchanged(store, versions_before):
    assert [str(v.key) for v in store.catalog.versions()] == versions_before
    assert list(store.layout.staging.iterdir()) == []
    assert verify(store, []).ok


def test_a_catalog_that_cannot_grow_refuses_the_version_and_leaves_no_folder(store, sample_source, other_source):
    add_dataset(store, "D_a", sample_source)
    db = store.catalog._db
    (pages,) = db.execute("PRAGMA page_count").fetchone()
    db.execute(f"PRAGMA max_page_count = {pages}")  # no page more: SQLite answers SQLITE_FULL, as on a full disk
    long_message = "x" * (pages * 4096 * 2)  # more than every page of the catalog holds, so it must grow
    with pytest.raises(DiskFullError, match=rf"^{re.escape(str(store.catalog.path))}: no space left on device while writing the "
                                            "catalog; free space on that disk and run the command again"):
        add_dataset(store, "D_b", other_source, message=long_message)
    assert not (store.root / "D_b" / "v1").exists()  # renamed into place, then back when the insert failed
    _unchanged(store, ["D_a@v1"])


def test_a_full_disk_while_adding_names_the_store_not_the_source(store, sample_source, other_source, monkeypatch):
    add_dataset(store, "D_a", sample_source)
    landed = []
    real_ingest = StagingArea.ingest

    def ingest_until_full(self, source, relative, **options):
        if landed:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # what write() raises: no file named
        landed.append(relative)
        return real_ingest(self, source, relative, **options)

    monkeypatch.setattr(StagingArea, "ingest", ingest_until_full)
    with pytest.raises(DiskFullError, match=rf"^{re.escape(str(store.root))}: no space left on device while adding "
                                            rf"{re.escape(str(other_source))}; "):
        add_dataset(store, "D_b", other_source)  # it said the source file was unreadable (exit 5)
    _unchanged(store, ["D_a@v1"])


def test_a_write_that_finds_no_space_is_one_line_naming_the_store(cli, workspace, sample_source, monkeypatch):
    import flywheel.algebra.writer

    assert cli("datasets", "add", "D", str(sample_source))[0] == 0

    def full(table, path):
        raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")  # pyarrow's

    monkeypatch.setattr(flywheel.algebra.writer, "write_table", full)
    code, _, err = cli("trim", "D", "--episode", "0", "--frames", "2:8", "--into", "D_cut")
    assert code == 1 and err.count("\n") == 1, err  # was a traceback
    assert err.startswith("flywheel: error: no space left on device; free space on the disk it writes to (the store "
                          f"is {workspace / 'datasets'}; policies are in {workspace / 'policies'}) and run the command "
                          "again")
    store_versions = cli("datasets", "list", "--json")[1]
    assert "D_cut" not in store_versions and list((workspace / "datasets" / ".flywheel" / "staging").iterdir()) == []


def test_the_errors_that_mean_a_full_disk_are_told_from_the_others():
    from safetensors import SafetensorError

    from flywheel.disk_space import is_out_of_space

    assert is_out_of_space(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    assert is_out_of_space(OSError(errno.EDQUOT, os.strerror(errno.EDQUOT)))
    # what saving a checkpoint on a full disk raised (a traceback before)
    assert is_out_of_space(SafetensorError("Error while serializing: I/O error: No space left on device (os error 28)"))
    assert not is_out_of_space(OSError(errno.ENOENT, os.strerror(errno.ENOENT), "model.safetensors"))
    assert not is_out_of_space(SafetensorError("Error while deserializing header: HeaderTooLarge"))
    assert not is_out_of_space(ValueError("disk"))


def test_an_export_onto_a_full_disk_names_its_destination_and_leaves_nothing_there(store, sample_source, tmp_path,
                                                                                    monkeypatch):
    import flywheel.store.export
    from flywheel.store.export import export_version

    add_dataset(store, "D_a", sample_source)

    def full(reader, *, sink, progress=None):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(flywheel.store.export, "hash_stream", full)
    out = tmp_path / "elsewhere"
    out.mkdir()
    with pytest.raises(DiskFullError, match=rf"^{re.escape(str(out))}: no space left on device while exporting D_a@v1; free space on "
                                            "that disk"):  # it named the store's disk (or gave a traceback)
        export_version(store, "D_a", out / "D_a")
    assert list(out.iterdir()) == []  # the partial copy is gone
