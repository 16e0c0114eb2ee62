"""Which stored bodies were last found intact, by file identity and stat, so `verify --quick` reads only what
changed since (the idea of DVC's state database).

A body is one file (inode) linked into every version holding it; bytes written through any link change its
modification time. Each time a body is hashed and matches the catalog (by `verify`, or when a commit stores
it), its (device, inode) is remembered with its size and modification time in nanoseconds; a file whose
identity, size and time still match is taken as intact without reading it. What this misses, and a plain
`verify` does not: a change that restores the modification time afterwards (`touch -d`, `rsync -t` over
it), or bit rot under an unchanged inode. The state is derived data in the store's cache: lost or
unreadable, every file is simply hashed again.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from urllib.parse import quote

from flywheel.store.layout import StoreLayout
from flywheel.store.store import Store

FILE_NAME = "hashed.sqlite"
_SCHEMA = ("CREATE TABLE IF NOT EXISTS intact (dev INTEGER NOT NULL, ino INTEGER NOT NULL, size INTEGER NOT NULL, "
           "mtime_ns INTEGER NOT NULL, sha256 TEXT NOT NULL, PRIMARY KEY (dev, ino))")


class HashState:
    """The remembered stats of bodies found intact; `remember` and `save` write nothing where it is read-only."""

    def __init__(self, path: Path, *, writable: bool) -> None:
        self.path, self.writable = path, writable
        self._known: dict[tuple[int, int], tuple[int, int, str]] | None = None  # read on first use
        self._pending: dict[tuple[int, int], tuple[int, int, str]] = {}
        self._forgotten: set[tuple[int, int]] = set()

    def _read(self) -> dict[tuple[int, int], tuple[int, int, str]]:
        if self._known is None:
            self._known = {}
            try:
                with _connect(self.path, writable=False) as db:
                    rows = db.execute("SELECT dev, ino, size, mtime_ns, sha256 FROM intact").fetchall()
                self._known = {(dev, ino): (size, mtime, sha) for dev, ino, size, mtime, sha in rows}
            except (sqlite3.Error, OSError):
                pass  # derived data: without it every file is hashed, as a plain verify does
        return self._known

    @classmethod
    def of(cls, store: Store) -> HashState:
        return cls.at(store.layout, writable=not store.read_only)

    @classmethod
    def at(cls, layout: StoreLayout, *, writable: bool) -> HashState:
        return cls(layout.cache / FILE_NAME, writable=writable)

    def intact(self, stat: os.stat_result) -> str | None:
        """The sha256 the file with `stat` held when it was last found intact, if it is unchanged since."""
        known = self._pending.get((stat.st_dev, stat.st_ino)) or self._read().get((stat.st_dev, stat.st_ino))
        if known is not None and known[:2] == (stat.st_size, stat.st_mtime_ns):
            return known[2]
        return None

    def remember(self, stat: os.stat_result, sha256: str) -> None:
        """The file with `stat` was just hashed and holds `sha256`, the catalog's content for it."""
        if self.writable:
            self._pending[(stat.st_dev, stat.st_ino)] = (stat.st_size, stat.st_mtime_ns, sha256)

    def forget(self, stat: os.stat_result) -> None:
        """The file with `stat` was just hashed and is not what the catalog records: never take it as intact."""
        self._read().pop((stat.st_dev, stat.st_ino), None)
        self._pending.pop((stat.st_dev, stat.st_ino), None)
        if self.writable:
            self._forgotten.add((stat.st_dev, stat.st_ino))

    def keep_only(self, inodes: set[tuple[int, int]]) -> int:
        """Drop what is remembered of every file but `inodes` (the bodies still stored); how many were dropped."""
        gone = [key for key in self._read() if key not in inodes]
        for key in gone:
            del self._known[key]
            self._forgotten.add(key)
        return len(gone)

    def save(self) -> None:
        """Write what was remembered, in one transaction; a failure loses only that (files are hashed again)."""
        if not self._pending and not self._forgotten:
            return
        for attempt in range(2):
            try:
                self._write()
                return
            except sqlite3.OperationalError:
                return  # busy or out of room: another time
            except sqlite3.DatabaseError:
                if attempt == 0:  # not a database (damaged): derived data, so it starts again from what is known
                    self.path.unlink(missing_ok=True)
                    self._pending.update({key: value for key, value in (self._known or {}).items()
                                          if key not in self._pending})
            except OSError:
                return

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with _connect(self.path, writable=True) as db:
            db.executemany("DELETE FROM intact WHERE dev = ? AND ino = ?", sorted(self._forgotten))
            db.executemany("INSERT OR REPLACE INTO intact VALUES (?, ?, ?, ?, ?)",
                           [(*key, *value) for key, value in self._pending.items()])
        if self._known is not None:
            self._known.update(self._pending)
        self._pending.clear()
        self._forgotten.clear()


class _connect:
    """A short-lived connection, committed and closed on leaving (sqlite3's own context manager only commits)."""

    def __init__(self, path: Path, *, writable: bool) -> None:
        if not writable and not path.is_file():
            raise OSError(f"{path}: no hash state yet")
        uri = f"file:{quote(str(path))}?mode={'rwc' if writable else 'ro'}"
        self.db = sqlite3.connect(uri, uri=True, timeout=5.0)
        if writable:
            self.db.execute(_SCHEMA)

    def __enter__(self) -> sqlite3.Connection:
        return self.db

    def __exit__(self, kind, *_) -> None:
        try:
            if kind is None:
                self.db.commit()
        finally:
            self.db.close()
