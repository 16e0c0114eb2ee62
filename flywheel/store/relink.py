"""Version files that are copies of their stored body instead of links to it, and linking them again.

A store is one body per distinct content, hard-linked into every version that holds it. Copying a store
with a tool that does not keep hard links (`cp -r`, `rsync -a` without `-H`, most cloud copies, many
backups) leaves every file its own copy: the data is intact, but the store takes as many times the space
as versions share a body. `du` counts those copies; `gc` links them back once their bytes are checked.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from flywheel.progress import progress_bar
from flywheel.store.manifest import FileEntry, hash_file
from flywheel.store.records import VersionKey
from flywheel.store.store import Store


@dataclass(frozen=True)
class Copies:
    """The files that hold one body (its object first), when they are not all one file on disk."""

    sha256: str
    size: int
    paths: tuple[Path, ...]  # the object (if it exists), then each version file that is not a link to it


@dataclass(frozen=True)
class RelinkReport:
    """What linking copies back did: files now links, bytes that freed, and copies whose bytes differ."""

    files: int = 0
    freed_bytes: int = 0
    changed: tuple[Path, ...] = ()  # not the recorded content: left alone (`flywheel datasets verify` names them)


def find_copies(store: Store, manifests: Mapping[VersionKey, Sequence[FileEntry]] | None = None) -> Iterator[Copies]:
    """Each stored body whose versions' files are not all links to its object (stat calls only, no reading);
    `manifests`, every version's files, when the caller has read them from the catalog already."""
    if manifests is None:
        manifests = {version.key: store.catalog.files(version.key) for version in store.catalog.versions()}
    holders: dict[str, list[Path]] = {}
    sizes: dict[str, int] = {}
    for key, entries in manifests.items():
        folder = store.layout.version_path(key)
        for entry in entries:
            holders.setdefault(entry.sha256, []).append(folder / entry.path)
            sizes[entry.sha256] = entry.size
    for sha256, paths in holders.items():
        stored = store.layout.object_path(sha256)
        inode = inode_of(stored)
        apart = [path for path in paths if inode_of(path) not in (None, inode)]
        if inode is None:
            present = [path for path in paths if inode_of(path) is not None]
            if present:  # the body lost from objects/: its versions' files are what is left of it
                yield Copies(sha256, sizes[sha256], tuple(present))
        elif apart:
            yield Copies(sha256, sizes[sha256], (stored, *apart))


def copied_bytes(store: Store, manifests: Mapping[VersionKey, Sequence[FileEntry]] | None = None) -> int:
    """Bytes on disk beyond one body per content: what `relink_copies` would free."""
    return sum(_excess_bytes(copies) for copies in find_copies(store, manifests))


def _excess_bytes(copies: Copies) -> int:
    return copies.size * (len({inode_of(path) for path in copies.paths}) - 1)


def estimate_relink(store: Store) -> RelinkReport:
    """What `relink_copies` would do if every copy checked out (stat calls only: bytes are read when it runs)."""
    files = freed = 0
    for copies in find_copies(store):
        first = inode_of(copies.paths[0])  # the object, or the file that becomes it
        files += sum(inode_of(path) != first for path in copies.paths)
        freed += _excess_bytes(copies)
    return RelinkReport(files=files, freed_bytes=freed)


def relink_copies(store: Store) -> RelinkReport:
    """Make every version file a link to its stored body again, reading each copy once to check its bytes.

    The caller holds the store lock exclusively. A copy whose bytes are not the recorded content is left
    where it is; when the object itself is damaged or missing, a version file that checks out becomes it.
    """
    found = list(find_copies(store))
    if found:
        store.layout.staging.mkdir(parents=True, exist_ok=True)
    linked = freed = 0
    changed: list[Path] = []
    total = sum(copies.size * len({inode_of(path) for path in copies.paths}) for copies in found)
    with progress_bar(total=total, description="checking copies", enabled=store.progress) as advance:
        for copies in found:
            good, bad = _check(copies, advance)
            stored = store.layout.object_path(copies.sha256)
            changed.extend(path for path in bad if path != stored or not good)
            if not good:
                continue
            keeper, *others = good
            if keeper != stored:
                stored.parent.mkdir(parents=True, exist_ok=True)
                replace_with_link(stored, keeper, store.layout.staging)
            for path in others:
                if inode_of(path) == inode_of(stored):
                    continue
                alone = os.stat(path).st_nlink == 1
                replace_with_link(path, stored, store.layout.staging)
                linked += 1
                freed += copies.size if alone else 0
    return RelinkReport(files=linked, freed_bytes=freed, changed=tuple(changed))


def _check(copies: Copies, advance) -> tuple[list[Path], list[Path]]:
    """The paths whose bytes hash to the body (the object first when it does), and those that do not."""
    good, bad = [], []
    digests: dict[tuple[int, int] | None, tuple[str, int]] = {}
    for path in copies.paths:
        inode = inode_of(path)
        if inode not in digests:
            digests[inode] = hash_file(path, progress=advance)
        (good if digests[inode] == (copies.sha256, copies.size) else bad).append(path)
    return good, bad


def replace_with_link(path: Path, body: Path, staging: Path) -> None:
    """Swap `path` for a hard link to `body` in one rename, so a crash leaves one or the other, never neither
    (the link is made in `staging`, whose leftovers recovery removes, not beside `path`)."""
    spare = staging / f"relink-{uuid.uuid4().hex}"
    os.link(body, spare)
    os.replace(spare, path)


def inode_of(path: Path) -> tuple[int, int] | None:
    try:
        stat = os.stat(path)
    except FileNotFoundError:
        return None
    return stat.st_dev, stat.st_ino
