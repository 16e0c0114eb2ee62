"""Which recordings a dataset already holds, by content hash (sha256) and size, so a repeat is skipped."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flywheel.errors import InvalidDatasetError
from flywheel.store.manifest import hash_file_beside


def recording_hash(path: Path) -> str:
    """sha256 of a file, or of a ROS 2 bag folder's files in order."""
    if path.is_file():
        return hash_file_beside(path)[0]
    digest = hashlib.sha256()
    for member in sorted(p for p in path.rglob("*") if p.is_file()):
        digest.update(member.relative_to(path).as_posix().encode())
        digest.update(hash_file_beside(member)[0].encode())
    return digest.hexdigest()


def recording_size(path: Path) -> int | None:
    """Bytes in a file, or in a ROS 2 bag folder's files; None when it cannot be read (the reader says why)."""
    try:
        return path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    except OSError:
        return None


@dataclass
class KnownRecordings:
    """The recordings a dataset already holds, and this import's, to skip a file imported before.

    A file whose size no known recording has cannot be one of them, so its hash (0.8 to 1 s per GB here, in a
    thread) is only waited for when the version is registered, overlapping decoding and writing.
    """

    digests: dict[Path, Any]  # this import's files -> their hash, pending
    files: dict[str, str]  # content hash -> file it was imported from
    sizes: set[int] | None  # None: a recording's size was not recorded (older versions), so any may match
    unhashed: dict[int, list[tuple[Path, list]]] = field(default_factory=dict)  # size -> (file, its episodes)

    @classmethod
    def of(cls, records, digests) -> KnownRecordings:
        imported = [r.metadata for r in records if r.metadata.get("source_hash")]
        sizes = {m.get("source_size") for m in imported}
        return cls(digests, {m["source_hash"]: m.get("source_file") for m in imported}, None if None in sizes else sizes)

    def duplicate_of(self, path: Path, size: int | None) -> tuple[str | None, str | None]:
        """(hash, earlier file) when `path` may repeat a known recording, else (None, None): hash it later."""
        if size is None or (self.sizes is not None and size not in self.sizes):
            return None, None
        for earlier, episodes in self.unhashed.pop(size, []):
            self._hashed(earlier, episodes)
        digest = _digest(path, self.digests[path])
        return digest, self.files.get(digest)

    def add(self, path: Path, size: int, digest: str | None, episodes: list) -> None:
        for episode in episodes:
            episode.metadata.update(source_hash=digest, source_size=size)
        if digest is None:
            self.unhashed.setdefault(size, []).append((path, episodes))
        else:
            self.files[digest] = str(path)
        if self.sizes is not None:
            self.sizes.add(size)

    def hash_the_rest(self) -> None:
        """Give every imported file's episodes their hash (before the version is registered)."""
        while self.unhashed:
            for path, episodes in self.unhashed.popitem()[1]:
                self._hashed(path, episodes)

    def _hashed(self, path: Path, episodes: list) -> None:
        digest = _digest(path, self.digests[path])
        for episode in episodes:
            episode.metadata["source_hash"] = digest
        self.files[digest] = str(path)


def _digest(path: Path, pending) -> str:
    try:
        return pending.result()
    except OSError as error:
        # before decoding this is a bad file like any other; at registration it means a file that decoded
        # fine failed to read part-way (a failing disk), and the import stops whole, even with --skip-bad,
        # since the file's episodes are already written
        raise InvalidDatasetError(f"{path}: unreadable ({error.strerror or error})") from None
