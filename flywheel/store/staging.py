"""Building a version: stage files into a private folder, then commit it atomically.

A version becomes visible in one step: its staged folder is renamed into place and its catalog row
inserted inside a single write transaction. A crash before the commit leaves only a staged folder or
an uncatalogued version folder, which recovery removes; readers never see either. The bytes a version
brings and the names of its files are on disk before its catalog row is (the catalog commits with
SQLite's `synchronous = FULL`), so a power loss or an OS crash after a commit loses nothing it lists.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path, PurePosixPath

from flywheel import __version__
from flywheel.atomic_files import sync_file, sync_folder
from flywheel.errors import ConflictError, IntegrityError
from flywheel.progress import Advance, progress_bar
from flywheel.store.hash_state import HashState
from flywheel.store.layout import READ_ONLY_FILE, StoreLayout, store_lock
from flywheel.store.manifest import FileEntry, hash_file, hash_file_beside, hash_stream, version_id, walk_files
from flywheel.store.records import DatasetSummary, EpisodeRecord, Lineage, Version, VersionKey
from flywheel.store.recovery import recover_if_alone
from flywheel.store.store import Store

CRASH_ENV = "FLYWHEEL_TEST_CRASH_AT"


def crashpoint(name: str) -> None:
    """Die like `kill -9` here when the crash-test hook names this point (used by the crash tests)."""
    if os.environ.get(CRASH_ENV) == name:
        os.kill(os.getpid(), 9)


@dataclass
class StagingArea:
    """A private folder where one version is assembled; file bodies go to the object store as they land."""

    layout: StoreLayout
    path: Path
    known: dict[str, FileEntry] = field(default_factory=dict)
    hashing: dict[str, Future] = field(default_factory=dict)
    _hasher: ThreadPoolExecutor | None = None
    _folders_made: set[Path] = field(default_factory=set)
    _bodies: list[Path] = field(default_factory=list)  # the objects of files staged here, not linked in
    _fresh: list[Path] = field(default_factory=list)  # of those, the ones this area's own bytes became
    hash_state: HashState = field(init=False)

    def __post_init__(self) -> None:
        self.hash_state = HashState.at(self.layout, writable=True)

    def ingest(self, source: Path, relative: str, *, advance: Advance | None = None,
               expected: str | None = None) -> FileEntry:
        """Copy one file into the version (hashing in the same pass) and store its body once. With `expected`
        (a sha256), bytes that hash otherwise raise IntegrityError and are not stored."""
        target = self._target(relative)
        with open(source, "rb") as reader, open(target, "xb") as writer:
            sha256, size = hash_stream(reader, sink=writer, progress=advance)
        if expected is not None and sha256 != expected:
            target.unlink()
            raise IntegrityError(f"{source}: content changed since it was stored; "
                                 "run `flywheel datasets verify` in the store it came from")
        crashpoint("ingest")
        self._adopt(target, sha256, size)
        return self._remember(relative, sha256, size)

    def link(self, entry: FileEntry, relative: str | None = None) -> FileEntry:
        """Place an already stored body into the version without reading it (how derived versions share bytes)."""
        target = self._target(relative or entry.path)
        os.link(self.layout.object_path(entry.sha256), target)
        return self._remember(relative or entry.path, entry.sha256, entry.size)

    def link_file(self, path: Path, relative: str, entry: FileEntry | None = None) -> None:
        """Place an existing file into the version by hard link; `entry` when its body is already stored."""
        os.link(path, self._target(relative))
        if entry is not None:
            self._remember(relative, entry.sha256, entry.size)

    def hash_beside(self, relative: str) -> None:
        """Start hashing a file that is complete, in a thread, while the caller writes the rest (see `finish`)."""
        if self._hasher is None:
            self._hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flywheel-hash")
        self.hashing[relative] = self._hasher.submit(hash_file_beside, self.path / relative)

    def finish(self, *, advance: Advance | None = None) -> list[FileEntry]:
        """Hash and store every file written into the folder directly; the complete, sorted manifest."""
        entries = []
        for relative in walk_files(self.path):
            entry = self.known.get(relative)
            if entry is None:
                target = self.path / relative
                pending = self.hashing.pop(relative, None)
                sha256, size = pending.result() if pending is not None else (None, -1)
                if size != target.stat().st_size:  # not hashed beside, or written to since: hash it now
                    sha256, size = hash_file(target, progress=advance)
                self._adopt(target, sha256, size)
                entry = self._remember(relative, sha256, size)
            entries.append(entry)
        return entries

    def make_durable(self) -> None:
        """Sync to disk the bodies of the files staged here and every folder entry made, before the catalog
        may list the version. Bodies linked in are a committed version's, synced when it was committed; one
        found stored already by a staged file's hash may be an abandoned staging's, so it is synced again."""
        for body in self._bodies:
            sync_file(body)
        for folder in sorted({body.parent for body in self._bodies}):
            sync_folder(folder)
        if self._bodies:
            sync_folder(self.layout.objects)  # a new fan-out folder's own name
        for parent, _, _ in os.walk(self.path):
            sync_folder(Path(parent))

    def remember_intact(self) -> None:
        """Record the bodies this area's bytes became as intact (they were hashed as they were written), so
        the next `verify --quick` need not read them."""
        for body in self._fresh:
            self.hash_state.remember(os.stat(body), body.parent.name + body.name)
        self.hash_state.save()

    def close(self) -> None:
        """Stop the hashing thread (a file it still hashes is not needed any more)."""
        if self._hasher is not None:
            self._hasher.shutdown(wait=True, cancel_futures=True)
            self._hasher = None
        self.hashing.clear()

    def _target(self, relative: str) -> Path:
        """Where `relative` goes, its folder made. Checked by its parts, not resolved: the area is private and
        holds no links to folders (copies and hard links only), and an append links thousands of files."""
        parts = PurePosixPath(relative).parts
        if not parts or parts[0] == "/" or ".." in parts:
            raise ValueError(f"{relative!r} points outside the version folder")
        target = self.path.joinpath(*parts)
        if target.parent not in self._folders_made:
            target.parent.mkdir(parents=True, exist_ok=True)
            self._folders_made.add(target.parent)
        return target

    def _remember(self, relative: str, sha256: str, size: int) -> FileEntry:
        entry = FileEntry(relative, sha256, size)
        self.known[relative] = entry
        return entry

    def _adopt(self, staged: Path, sha256: str, size: int) -> None:
        """Make `staged` and the object for `sha256` one file: new bytes become the object, known bytes are shared."""
        os.chmod(staged, READ_ONLY_FILE)
        stored = self.layout.object_path(sha256)
        stored.parent.mkdir(parents=True, exist_ok=True)
        self._bodies.append(stored)
        try:
            os.link(staged, stored)
            self._fresh.append(stored)
            return
        except FileExistsError:
            pass
        spare = staged.with_name(f".{staged.name}.{uuid.uuid4().hex}")
        if not self._intact(stored, sha256, size):
            # a damaged object (written to through a version): the fresh, verified copy replaces it
            os.link(staged, spare)
            os.replace(spare, stored)
            self._fresh.append(stored)
            return
        os.link(stored, spare)
        os.replace(spare, staged)

    def _intact(self, stored: Path, sha256: str, size: int) -> bool:
        """Whether a stored body still holds its content: by the hash state where it is unchanged since last
        found intact, else by reading it (a same-size write through a version was once shared unseen)."""
        stat = os.stat(stored)
        if stat.st_size != size:
            return False
        if self.hash_state.intact(stat) == sha256:
            return True
        if hash_file(stored) != (sha256, size):
            self.hash_state.forget(stat)
            return False
        self.hash_state.remember(stat, sha256)
        return True


@contextmanager
def staging(store: Store) -> Iterator[StagingArea]:
    """A staging area under the shared store lock; whatever is left uncommitted is removed on exit.

    Commit inside this block: recovery, which needs the lock exclusively, then never mistakes a
    version being committed for a crashed writer's leftover.
    """
    store.refuse_if_read_only()
    recover_if_alone(store)
    with store_lock(store.layout, exclusive=False):
        area = StagingArea(layout=store.layout, path=store.layout.staging / uuid.uuid4().hex)
        area.path.mkdir(parents=True)
        try:
            yield area
        finally:
            area.close()
            if area.path.exists():
                shutil.rmtree(area.path, ignore_errors=True)


@dataclass(frozen=True)
class CommitResult:
    """The committed version; `created` is False when identical content already was that name's version."""

    version: Version
    created: bool


def commit(
    store: Store,
    area: StagingArea,
    name: str,
    *,
    summary: DatasetSummary,
    episodes: Sequence[EpisodeRecord],
    lineage: Lineage,
    parents: Sequence[Version] = (),
    seq: int | None = None,
) -> CommitResult:
    """Register the staged folder as the next version of `name` (or as `name@v<seq>`), atomically."""
    with progress_bar(total=None, description="hashing", enabled=store.progress) as advance:
        entries = area.finish(advance=advance)
    vid = version_id(entries)
    existing = store.catalog.by_id(name, vid)
    if existing is not None:
        area.hash_state.save()  # the stored bodies it checked
        return CommitResult(existing, created=False)
    area.make_durable()
    stamped = Lineage(
        operation=lineage.operation,
        params=lineage.params,
        message=lineage.message,
        user=lineage.user or _user(),
        created=lineage.created or datetime.now(timezone.utc).isoformat(timespec="seconds"),
        flywheel_version=lineage.flywheel_version or __version__,
    )
    (store.root / name).mkdir(exist_ok=True)
    destination = None
    try:
        with store.catalog.transaction():
            key = VersionKey(name, store.catalog.next_seq(name) if seq is None else seq)
            if seq is not None and store.catalog.by_seq(name, seq) is not None:
                raise ConflictError(f"{key} already exists in {store.root}; it was written while this one was being "
                                    "built")
            target = store.layout.version_path(key)
            if target.exists():
                # left by a writer killed between rename and commit; uncatalogued, so nobody reads it
                os.rename(target, store.layout.trash / uuid.uuid4().hex)
            os.rename(area.path, target)
            destination = target
            sync_folder(target.parent)
            sync_folder(store.root)  # the name's folder may be new
            crashpoint("after-rename")
            store.catalog.insert_version(
                key, version_id=vid, summary=summary, lineage=stamped, entries=entries,
                parents=[parent.key for parent in parents], episodes=episodes,
            )
    except BaseException:  # also a COMMIT that failed (a full disk): the folder goes back to staging
        if destination is not None:
            os.rename(destination, area.path)
        raise
    crashpoint("after-commit")
    area.remember_intact()
    version = store.catalog.by_seq(name, key.seq)
    assert version is not None
    return CommitResult(version, created=True)


def rewrite_metadata(area: StagingArea, episodes: Sequence[EpisodeRecord]) -> None:
    """(Re)write the staged version's episode metadata file from `episodes`."""
    from flywheel.episode_meta import METADATA_FILE, write_metadata

    staged = area.path / METADATA_FILE
    if staged.exists():
        staged.unlink()  # a link to a stored body: replace, never write through it
        area.known.pop(METADATA_FILE, None)
    write_metadata(area.path, episodes)


def _user() -> str:
    import getpass

    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"
