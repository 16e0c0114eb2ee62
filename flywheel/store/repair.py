"""`datasets repair`: bring back the damaged or missing files of stored versions from an intact copy.

Versions share each body by hard link, so bytes written through one version file (by a root process, which
read-only bits do not stop) damage every version holding them, and `verify` finds it. What is recorded in
the catalog says what the bytes must be; an intact copy of them may still be in this store (the object,
when only a version file was lost or is a damaged copy, or a version file that is a copy of its body) or in
another store (the team's remote, what `datasets push` filled). Each copy is hashed before it is used. The
restored body replaces the object in one rename and every version file holding it is linked to it again,
each in one rename, so a crash leaves the damaged file or the restored one. The catalog is not changed.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from flywheel.atomic_files import sync_folder
from flywheel.errors import ConflictError, IntegrityError, UsageError
from flywheel.progress import progress_bar
from flywheel.store.hash_state import HashState
from flywheel.store.layout import READ_ONLY_FILE, store_lock
from flywheel.store.manifest import hash_file, hash_stream
from flywheel.store.records import VersionKey
from flywheel.store.relink import inode_of, replace_with_link
from flywheel.store.store import Store
from flywheel.store.verify import Problem, verify

DAMAGE = ("changed", "missing", "unreadable")


@dataclass(frozen=True)
class Restoration:
    """One body that verify found damaged or missing, where an intact copy of it is, and the files it restores."""

    sha256: str
    size: int
    holders: tuple[tuple[VersionKey, str], ...]  # every version file the catalog lists with the body
    source: Path | None  # the intact copy; None when there is none

    @property
    def files(self) -> list[str]:
        return [f"{key}/{path}" for key, path in self.holders]


@dataclass(frozen=True)
class MovedExtra:
    """A file in a version folder that no manifest lists, moved out of it (`move_extra_to`)."""

    version: str
    path: str
    to: Path


@dataclass
class RepairReport:
    versions: list[str] = field(default_factory=list)  # the versions checked
    restored: list[Restoration] = field(default_factory=list)
    unrepaired: list[Restoration] = field(default_factory=list)  # no intact copy anywhere
    extra: list[Problem] = field(default_factory=list)  # files in version folders that no manifest lists: left
    moved: list[MovedExtra] = field(default_factory=list)  # such files moved out (would be, with dry_run)
    dry_run: bool = False

    @property
    def ok(self) -> bool:
        return not self.unrepaired and not self.extra


def repair(store: Store, references: Sequence[str] = (), *, donor: Store | None = None,
           dry_run: bool = False, quick: bool = False, move_extra_to: Path | None = None) -> RepairReport:
    """Verify the named versions (all when none is named; `quick` as `verify --quick` does) and restore every
    damaged or missing file from an intact copy in this store or in `donor`; with `move_extra_to`, move the
    files no manifest lists out of the version folders, into `move_extra_to/NAME/v<seq>/...` (nothing is
    deleted); with `dry_run`, only say what would be restored from where and moved where."""
    store.refuse_if_read_only()
    with store_lock(store.layout, exclusive=True):
        checked = verify(store, references, quick=quick)
        report = RepairReport(versions=checked.versions, dry_run=dry_run,
                              extra=[p for p in checked.problems if p.kind == "extra"])
        if move_extra_to is not None:
            report.moved = _move_extras(store, report.extra, move_extra_to, dry_run=dry_run)
            report.extra = []
        bodies = _damaged_bodies(store, checked.problems)
        state = HashState.of(store)
        with progress_bar(total=sum(bodies.values()), description="restoring", enabled=store.progress) as advance:
            for sha256, size in bodies.items():
                holders = tuple(store.catalog.holders(sha256))
                restoration = Restoration(sha256, size, holders, _intact_copy(store, sha256, size, donor, advance))
                if restoration.source is None:
                    report.unrepaired.append(restoration)
                    continue
                if not dry_run:
                    _restore(store, restoration)
                    state.remember(os.stat(store.layout.object_path(sha256)), sha256)  # hashed as it was placed
                report.restored.append(restoration)
        state.save()
    return report


def _move_extras(store: Store, extras: Sequence[Problem], destination: Path, *, dry_run: bool) -> list[MovedExtra]:
    """Move each extra file to `destination/NAME/v<seq>/PATH` (checked first for all: never over a file there),
    and remove the folders it leaves empty that no file of the version needs."""
    import shutil

    destination = Path(destination).absolute()
    if destination.is_relative_to(store.root):
        raise UsageError(f"--move-extra {destination}: inside the store {store.root}; give a folder outside it")
    moves = []
    for problem in extras:
        key = store.resolve(problem.version).key
        target = destination / key.name / f"v{key.seq}" / problem.path
        if target.exists() or target.is_symlink():
            raise ConflictError(f"{target}: exists already; move it away or give --move-extra another folder")
        moves.append((key, problem, target))
    for key, problem, target in [] if dry_run else moves:
        folder = store.layout.version_path(key)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(folder / problem.path, target)  # a rename where both are on one disk
        needed = {parent for entry in store.catalog.files(key) for parent in Path(entry.path).parents}
        for parent in Path(problem.path).parents:
            if parent in needed or any((folder / parent).iterdir()):
                break
            (folder / parent).rmdir()
    return [MovedExtra(problem.version, problem.path, target) for _, problem, target in moves]


def _damaged_bodies(store: Store, problems: Sequence[Problem]) -> dict[str, int]:
    """sha256 -> size of each body a damaged, missing or unreadable version file should hold."""
    bodies: dict[str, int] = {}
    for problem in problems:
        entry = store.catalog.file(store.resolve(problem.version).key, problem.path) if problem.kind in DAMAGE else None
        if entry is not None:
            bodies[entry.sha256] = entry.size
    return bodies


def _intact_copy(store: Store, sha256: str, size: int, donor: Store | None, advance) -> Path | None:
    """A file holding exactly the body: this store's object or a version file apart from it, else the donor's."""
    for where in (store, donor) if donor is not None else (store,):
        for candidate in _candidates(where, sha256):
            if _holds(candidate, sha256, size, advance):
                return candidate
    return None


def _candidates(store: Store, sha256: str) -> list[Path]:
    """The object and the version files listed with `sha256`, one path per file on disk."""
    seen, found = set(), []
    paths = [store.layout.object_path(sha256)]
    paths += [store.layout.version_path(key) / path for key, path in store.catalog.holders(sha256)]
    for path in paths:
        inode = inode_of(path)
        if inode is not None and inode not in seen:
            seen.add(inode)
            found.append(path)
    return found


def _holds(path: Path, sha256: str, size: int, advance) -> bool:
    try:
        return os.stat(path).st_size == size and hash_file(path, progress=advance) == (sha256, size)
    except OSError:
        return False


def _restore(store: Store, restoration: Restoration) -> None:
    """Make the intact copy the object, then link every version file holding the body to it (each in one
    rename). A copy in this store becomes the object by hard link; another store's is copied, and checked
    again as it is written."""
    layout = store.layout
    stored = layout.object_path(restoration.sha256)
    source = restoration.source
    assert source is not None
    layout.staging.mkdir(parents=True, exist_ok=True)
    if source != stored:
        stored.parent.mkdir(parents=True, exist_ok=True)
        if source.is_relative_to(store.root):
            replace_with_link(stored, source, layout.staging)
        else:
            fresh = layout.staging / f"repair-{uuid.uuid4().hex}"
            try:
                _copy_checked(source, fresh, restoration)
                os.replace(fresh, stored)
            finally:
                fresh.unlink(missing_ok=True)
        os.chmod(stored, READ_ONLY_FILE)
        sync_folder(stored.parent)
    body = inode_of(stored)
    folders = set()
    for key, path in restoration.holders:
        target = layout.version_path(key) / path
        if inode_of(target) == body:
            continue
        if not target.parent.is_dir():  # its folders, too, may be gone: each made one needs its name synced
            target.parent.mkdir(parents=True)
            folders.update(folder for folder in target.parents if folder.is_relative_to(store.root))
        replace_with_link(target, stored, layout.staging)
        folders.add(target.parent)
    for folder in sorted(folders):
        sync_folder(folder)


def _copy_checked(source: Path, destination: Path, restoration: Restoration) -> None:
    with open(source, "rb") as reader, open(destination, "xb") as writer:
        written = hash_stream(reader, sink=writer)
        writer.flush()
        os.fsync(writer.fileno())
    if written != (restoration.sha256, restoration.size):
        raise IntegrityError(f"{source}: changed while it was copied; run the repair again")
    os.chmod(destination, READ_ONLY_FILE)
