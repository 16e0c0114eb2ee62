"""Where a store keeps things on disk, and the process-level locks that order its writers.

    <root>/NAME/v<seq>/          a registered version: a complete LeRobot dataset folder of read-only links
    <root>/.flywheel/catalog.sqlite
    <root>/.flywheel/objects/ab/cdef…   content-addressed file bodies, one per distinct sha256
    <root>/.flywheel/staging/<uuid>/    versions being built; invisible until renamed into place
    <root>/.flywheel/trash/             folders on their way out
    <root>/.flywheel/cache/             derived data keyed by version id (decoded frames, statistics
                                        summaries); safe to delete
    <root>/.flywheel/sessions/<uuid>/   collection sessions in progress: their finished episodes, until registered
    <root>/.flywheel/lock               shared by writers, exclusive for recovery and garbage collection
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from flywheel.store.records import VersionKey

READ_ONLY_FILE = 0o444
FRAMES_FOLDER = "frames"  # in a store's cache: <version id>/<camera>-<size>.npy, decoded for training


def frame_files(frames_root: Path) -> list[tuple[float, int, Path]]:
    """(modification time, size, path) of each decoded-frame file under `frames_root`; a file another run
    removes while they are listed is left out."""
    found = []
    for path in frames_root.glob("*/*.npy"):
        try:
            stat = path.stat()
        except FileNotFoundError:
            continue
        found.append((stat.st_mtime, stat.st_size, path))
    return found


@dataclass(frozen=True)
class StoreLayout:
    """The paths of one store rooted at `root` (a workspace's `datasets/` by default)."""

    root: Path

    @property
    def meta(self) -> Path:
        return self.root / ".flywheel"

    @property
    def catalog(self) -> Path:
        return self.meta / "catalog.sqlite"

    @property
    def objects(self) -> Path:
        return self.meta / "objects"

    @property
    def staging(self) -> Path:
        return self.meta / "staging"

    @property
    def trash(self) -> Path:
        return self.meta / "trash"

    @property
    def cache(self) -> Path:
        return self.meta / "cache"

    @property
    def sessions(self) -> Path:
        return self.meta / "sessions"

    @property
    def lock(self) -> Path:
        return self.meta / "lock"

    def object_path(self, sha256: str) -> Path:
        return self.objects / sha256[:2] / sha256[2:]

    def version_path(self, key: VersionKey) -> Path:
        return self.root / key.name / key.label

    def create(self) -> None:
        for folder in (self.objects, self.staging, self.trash):
            folder.mkdir(parents=True, exist_ok=True)
        self.lock.touch(exist_ok=True)

    def cache_entries(self) -> list[tuple[str, Path]]:
        """(version id, folder) of everything derived in `cache/` (each kind of data keeps one folder per id)."""
        if not self.cache.is_dir():
            return []
        return [(entry.name, entry) for kind in sorted(self.cache.iterdir()) if kind.is_dir()
                for entry in sorted(kind.iterdir()) if entry.is_dir()]

    def read_only(self) -> bool:
        """An existing store this process cannot write to (a read-only mount, or no write permission)."""
        return self.catalog.is_file() and not os.access(self.meta, os.W_OK)


@contextmanager
def store_lock(layout: StoreLayout, *, exclusive: bool, blocking: bool = True) -> Iterator[bool]:
    """Hold the store lock; yields False (holding nothing) when non-blocking and it is taken."""
    # a read-only store's lock is still shared with its writers elsewhere (flock needs no write access)
    fd = os.open(layout.lock, os.O_RDONLY) if layout.read_only() else os.open(layout.lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
        try:
            fcntl.flock(fd, mode if blocking else mode | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)  # closing releases the lock, also when the process is killed
