"""The SQLite catalog: versions, their manifests, lineage and tags."""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import quote

from flywheel.errors import ConflictError, NotFoundError
from flywheel.store.manifest import FileEntry
from flywheel.store.records import DatasetSummary, EpisodeRecord, Lineage, ParentRef, Version, VersionKey

SCHEMA_VERSION = 1
SCHEMA = """
CREATE TABLE IF NOT EXISTS versions (
    pk INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    seq INTEGER NOT NULL,
    id TEXT NOT NULL,
    created TEXT NOT NULL,
    user TEXT NOT NULL,
    flywheel_version TEXT NOT NULL,
    message TEXT NOT NULL,
    operation TEXT NOT NULL,
    params TEXT NOT NULL,
    summary TEXT NOT NULL,
    bytes INTEGER NOT NULL,
    files INTEGER NOT NULL,
    UNIQUE (name, seq),
    UNIQUE (name, id)
);
CREATE TABLE IF NOT EXISTS retired (
    name TEXT NOT NULL,
    seq INTEGER NOT NULL,
    id TEXT NOT NULL,
    PRIMARY KEY (name, seq)
);
CREATE TABLE IF NOT EXISTS parents (
    child INTEGER NOT NULL REFERENCES versions (pk) ON DELETE CASCADE,
    parent INTEGER NOT NULL REFERENCES versions (pk),
    position INTEGER NOT NULL,
    PRIMARY KEY (child, position)
);
CREATE INDEX IF NOT EXISTS parents_by_parent ON parents (parent);
CREATE TABLE IF NOT EXISTS files (
    version INTEGER NOT NULL REFERENCES versions (pk) ON DELETE CASCADE,
    path TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    size INTEGER NOT NULL,
    PRIMARY KEY (version, path)
);
CREATE INDEX IF NOT EXISTS files_by_hash ON files (sha256);
CREATE TABLE IF NOT EXISTS episodes (
    version INTEGER NOT NULL REFERENCES versions (pk) ON DELETE CASCADE,
    episode_index INTEGER NOT NULL,
    length INTEGER NOT NULL,
    tasks TEXT NOT NULL,
    content_hash TEXT NOT NULL,
    metadata TEXT NOT NULL,
    PRIMARY KEY (version, episode_index)
);
CREATE INDEX IF NOT EXISTS episodes_by_hash ON episodes (content_hash);
CREATE TABLE IF NOT EXISTS tags (
    name TEXT NOT NULL,
    tag TEXT NOT NULL,
    version INTEGER NOT NULL REFERENCES versions (pk) ON DELETE CASCADE,
    PRIMARY KEY (name, tag)
);
"""
_VERSION_COLUMNS = "pk, name, seq, id, created, user, flywheel_version, message, operation, params, summary, bytes, files"
BUSY_TIMEOUT_S = 120.0


def read_only_store(root: Path) -> ConflictError:
    return ConflictError(f"{root}: the store is read-only here (a read-only mount, or no write permission); it can "
                         "be read, and written where it is writable, or give --store a writable one")


def _read_only_connection(path: Path) -> sqlite3.Connection:
    """A catalog this process cannot write. On a read-only filesystem nobody writes through this mount and
    SQLite cannot make its WAL index there, so the file is read as immutable; elsewhere (no write permission)
    SQLite reads it alongside the writers' WAL index."""
    immutable = bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    uri = f"file:{quote(str(path))}?mode=ro{'&immutable=1' if immutable else ''}"
    try:
        connection = sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        connection.execute("SELECT count(*) FROM sqlite_master").fetchone()
    except sqlite3.OperationalError as error:
        raise ConflictError(f"{path}: the store is read-only for this user and its catalog cannot be read ({error}); "
                            "ask its owner for write access, or read it where it is writable") from None
    return connection


class Catalog:
    """One connection to the catalog; writes go through `transaction()`."""

    def __init__(self, path: Path, *, read_only: bool = False) -> None:
        self.path, self.read_only = path, read_only
        if read_only:
            self._db = _read_only_connection(path)
        else:
            self._db = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        try:
            if read_only:
                self._ensure_schema_version()
                return
            with self._full_disk_named("opening the catalog (SQLite needs room for its shared-memory file)",
                                       gc_can_run=False):  # gc too opens the catalog
                self._db.execute("PRAGMA foreign_keys = ON")
                self._db.execute("PRAGMA journal_mode = WAL")
                self._db.execute("PRAGMA synchronous = FULL")
                self._db.executescript(SCHEMA)
                self._ensure_schema_version()
        except BaseException:
            self._db.close()
            raise

    @contextmanager
    def _full_disk_named(self, doing: str, *, gc_can_run: bool = True) -> Iterator[None]:
        """SQLite's 'database or disk is full', or the I/O error it gives when a full disk cannot hold its
        shared-memory file, as the one-line full-disk error naming the catalog."""
        from flywheel.disk_space import NEARLY_FULL_BYTES, disk_full, free_bytes

        try:
            yield
        except sqlite3.OperationalError as error:
            name = getattr(error, "sqlite_errorname", "")
            free = free_bytes(self.path.parent)  # the catalog file itself may be what could not be made
            if name == "SQLITE_FULL" or (name.startswith("SQLITE_IOERR") and free is not None
                                         and free < NEARLY_FULL_BYTES):
                raise disk_full(self.path, doing=doing, gc_can_run=gc_can_run) from None
            raise

    def _ensure_schema_version(self) -> None:
        (found,) = self._db.execute("PRAGMA user_version").fetchone()
        if found == 0 and not self.read_only:
            self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        elif found != SCHEMA_VERSION:
            raise ConflictError(
                f"{self.path}: catalog schema {found} is not {SCHEMA_VERSION}; use the Flywheel version that wrote it"
            )

    def close(self) -> None:
        self._db.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """An immediate (write-locked) transaction: committed on success, rolled back on any error."""
        if self.read_only:
            raise read_only_store(self.path.parent.parent)
        with self._full_disk_named("writing the catalog"):
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise
            else:
                if self._db.in_transaction:
                    try:
                        self._db.execute("COMMIT")
                    except BaseException:  # e.g. a full disk: the transaction is still open
                        if self._db.in_transaction:
                            self._db.execute("ROLLBACK")
                        raise

    # -- reading ---------------------------------------------------------------------------
    def names(self) -> list[str]:
        return [row[0] for row in self._db.execute("SELECT DISTINCT name FROM versions ORDER BY name")]

    def versions(self, name: str | None = None) -> list[Version]:
        """Every version (of `name`, if given), oldest first."""
        if name is None:
            rows = self._db.execute(f"SELECT {_VERSION_COLUMNS} FROM versions ORDER BY name, seq")
        else:
            rows = self._db.execute(f"SELECT {_VERSION_COLUMNS} FROM versions WHERE name = ? ORDER BY seq", (name,))
        return [self._version(row) for row in rows.fetchall()]

    def latest(self, name: str) -> Version | None:
        row = self._db.execute(
            f"SELECT {_VERSION_COLUMNS} FROM versions WHERE name = ? ORDER BY seq DESC LIMIT 1", (name,)
        ).fetchone()
        return None if row is None else self._version(row)

    def by_seq(self, name: str, seq: int) -> Version | None:
        row = self._db.execute(
            f"SELECT {_VERSION_COLUMNS} FROM versions WHERE name = ? AND seq = ?", (name, seq)
        ).fetchone()
        return None if row is None else self._version(row)

    def by_tag(self, name: str, tag: str) -> Version | None:
        row = self._db.execute(
            f"SELECT {', '.join('v.' + c.strip() for c in _VERSION_COLUMNS.split(','))} FROM versions v "
            "JOIN tags t ON t.version = v.pk WHERE t.name = ? AND t.tag = ?",
            (name, tag),
        ).fetchone()
        return None if row is None else self._version(row)

    def by_id_prefix(self, name: str, prefix: str) -> list[Version]:
        rows = self._db.execute(
            f"SELECT {_VERSION_COLUMNS} FROM versions WHERE name = ? AND substr(id, 1, ?) = ? ORDER BY seq",
            (name, len(prefix), prefix),
        ).fetchall()
        return [self._version(row) for row in rows]

    def by_id(self, name: str, version_id: str) -> Version | None:
        found = [v for v in self.by_id_prefix(name, version_id) if v.id == version_id]
        return found[0] if found else None

    def files(self, key: VersionKey) -> list[FileEntry]:
        rows = self._db.execute(
            "SELECT f.path, f.sha256, f.size FROM files f JOIN versions v ON v.pk = f.version "
            "WHERE v.name = ? AND v.seq = ? ORDER BY f.path",
            (key.name, key.seq),
        )
        return [FileEntry(*row) for row in rows]

    def file(self, key: VersionKey, path: str) -> FileEntry | None:
        """One file of a version's manifest; None if the version holds no such file."""
        row = self._db.execute(
            "SELECT f.path, f.sha256, f.size FROM files f JOIN versions v ON v.pk = f.version "
            "WHERE v.name = ? AND v.seq = ? AND f.path = ?",
            (key.name, key.seq, path),
        ).fetchone()
        return None if row is None else FileEntry(*row)

    def episodes(self, key: VersionKey) -> list[EpisodeRecord]:
        rows = self._db.execute(
            "SELECT e.episode_index, e.length, e.tasks, e.content_hash, e.metadata FROM episodes e "
            "JOIN versions v ON v.pk = e.version WHERE v.name = ? AND v.seq = ? ORDER BY e.episode_index",
            (key.name, key.seq),
        )
        return [EpisodeRecord(row[0], row[1], tuple(json.loads(row[2])), row[3], json.loads(row[4])) for row in rows]

    def children(self, key: VersionKey) -> list[VersionKey]:
        rows = self._db.execute(
            "SELECT c.name, c.seq FROM parents p JOIN versions c ON c.pk = p.child "
            "JOIN versions v ON v.pk = p.parent WHERE v.name = ? AND v.seq = ? ORDER BY c.name, c.seq",
            (key.name, key.seq),
        )
        return [VersionKey(*row) for row in rows]

    def holders(self, sha256: str) -> list[tuple[VersionKey, str]]:
        """Every (version, path) whose manifest lists the body `sha256`."""
        rows = self._db.execute(
            "SELECT v.name, v.seq, f.path FROM files f JOIN versions v ON v.pk = f.version WHERE f.sha256 = ? "
            "ORDER BY v.name, v.seq, f.path",
            (sha256,),
        )
        return [(VersionKey(row[0], row[1]), row[2]) for row in rows]

    def referenced_hashes(self) -> set[str]:
        return {row[0] for row in self._db.execute("SELECT DISTINCT sha256 FROM files")}

    def keys(self) -> set[VersionKey]:
        return {VersionKey(*row) for row in self._db.execute("SELECT name, seq FROM versions")}

    def _version(self, row: sqlite3.Row) -> Version:
        parents = self._db.execute(
            "SELECT v.name, v.seq, v.id FROM parents p JOIN versions v ON v.pk = p.parent "
            "WHERE p.child = ? ORDER BY p.position",
            (row["pk"],),
        ).fetchall()
        tags = self._db.execute("SELECT tag FROM tags WHERE version = ? ORDER BY tag", (row["pk"],)).fetchall()
        return Version(
            key=VersionKey(row["name"], row["seq"]),
            id=row["id"],
            summary=DatasetSummary.from_json(json.loads(row["summary"])),
            lineage=Lineage(
                operation=row["operation"],
                params=json.loads(row["params"]),
                message=row["message"],
                user=row["user"],
                created=row["created"],
                flywheel_version=row["flywheel_version"],
            ),
            bytes=row["bytes"],
            files=row["files"],
            parents=tuple(ParentRef(VersionKey(p[0], p[1]), p[2]) for p in parents),
            tags=tuple(t[0] for t in tags),
        )

    # -- writing (call inside `transaction()`) ------------------------------------------------
    def next_seq(self, name: str) -> int:
        """One past the highest number `name` has used: a removed version's number is never given again."""
        (highest,) = self._db.execute("SELECT max(seq) FROM (SELECT seq FROM versions WHERE name = ? "
                                      "UNION ALL SELECT seq FROM retired WHERE name = ?)", (name, name)).fetchone()
        return (highest or 0) + 1

    def retired(self, name: str) -> dict[int, str]:
        """The numbers of `name`'s removed versions, with the id each named."""
        return dict(self._db.execute("SELECT seq, id FROM retired WHERE name = ?", (name,)).fetchall())

    def insert_version(
        self,
        key: VersionKey,
        *,
        version_id: str,
        summary: DatasetSummary,
        lineage: Lineage,
        entries: Sequence[FileEntry],
        parents: Sequence[VersionKey],
        episodes: Sequence[EpisodeRecord] = (),
    ) -> None:
        cursor = self._db.execute(
            f"INSERT INTO versions ({_VERSION_COLUMNS.split(', ', 1)[1]}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                key.name,
                key.seq,
                version_id,
                lineage.created,
                lineage.user,
                lineage.flywheel_version,
                lineage.message,
                lineage.operation,
                json.dumps(lineage.params, sort_keys=True),
                json.dumps(summary.to_json()),
                sum(entry.size for entry in entries),
                len(entries),
            ),
        )
        pk = cursor.lastrowid
        self._db.executemany(
            "INSERT INTO files (version, path, sha256, size) VALUES (?, ?, ?, ?)",
            [(pk, e.path, e.sha256, e.size) for e in entries],
        )
        self._db.executemany(
            "INSERT INTO episodes (version, episode_index, length, tasks, content_hash, metadata) VALUES (?, ?, ?, ?, ?, ?)",
            [(pk, e.index, e.length, json.dumps(list(e.tasks)), e.content_hash, json.dumps(e.metadata, sort_keys=True))
             for e in episodes],
        )
        for position, parent in enumerate(parents):
            self._db.execute(
                "INSERT INTO parents (child, parent, position) "
                "SELECT ?, pk, ? FROM versions WHERE name = ? AND seq = ?",
                (pk, position, parent.name, parent.seq),
            )

    def set_tag(self, key: VersionKey, tag: str) -> None:
        self._db.execute(
            "INSERT INTO tags (name, tag, version) SELECT name, ?, pk FROM versions WHERE name = ? AND seq = ? "
            "ON CONFLICT (name, tag) DO UPDATE SET version = excluded.version",
            (tag, key.name, key.seq),
        )

    def remove_tag(self, name: str, tag: str) -> bool:
        return self._db.execute("DELETE FROM tags WHERE name = ? AND tag = ?", (name, tag)).rowcount > 0

    def delete_version(self, key: VersionKey) -> None:
        """Remove a version's records; its number stays retired, with the id it named."""
        self._db.execute("INSERT OR REPLACE INTO retired (name, seq, id) SELECT name, seq, id FROM versions "
                         "WHERE name = ? AND seq = ?", (key.name, key.seq))
        if self._db.execute("DELETE FROM versions WHERE name = ? AND seq = ?", (key.name, key.seq)).rowcount != 1:
            raise NotFoundError(f"no version {key} to remove")
