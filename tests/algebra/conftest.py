"""Fixtures of the dataset-operation tests: which stored files an operation reads."""

from __future__ import annotations

from pathlib import Path

import pytest

from flywheel import tables
from flywheel.algebra import writer


@pytest.fixture
def data_reads(monkeypatch):
    """The parquet files read, by operations and by the validation at registration: (inode, the columns
    read, None for all)."""
    from flywheel import lerobot_format

    read = []

    def spying(original):
        def spy(path, columns=None, **kwargs):
            inode = Path(path).stat().st_ino if Path(path).exists() else None  # staged links share the store's
            read.append((inode, columns))
            return original(path, columns, **kwargs)
        return spy

    for name in ("read_arrow_backed", "read_parquet"):
        spy = spying(getattr(tables, name))
        for module in (tables, writer, lerobot_format):
            monkeypatch.setattr(module, name, spy)
    return read


@pytest.fixture
def stored_data_reads():
    """`reads(store, version, data_reads)`: the reads of the version's data files, through its folder or through
    links staged from it."""

    def reads(store, version, found) -> list[tuple[int, list[str] | None]]:
        stored = {path.stat().st_ino for path in (store.path(version) / "data").rglob("*.parquet")}
        return [(inode, columns) for inode, columns in found if inode in stored]

    return reads
