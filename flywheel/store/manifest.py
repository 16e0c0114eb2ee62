"""Content hashes of files and the manifest whose hash identifies a version."""

from __future__ import annotations

import hashlib
import mmap
import os
from collections.abc import Callable, Collection, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO, NamedTuple

CHUNK = 1 << 20
BESIDE_CHUNK = 32 << 20


class FileEntry(NamedTuple):
    """One file of a version: its path inside the dataset folder, sha256 and size."""

    path: str
    sha256: str
    size: int


def hash_stream(stream: BinaryIO, *, sink: BinaryIO | None = None, progress: Callable[[int], None] | None = None) -> tuple[str, int]:
    """sha256 and size of a stream, optionally copying the bytes to `sink` in the same pass."""
    digest = hashlib.sha256()
    size = 0
    while chunk := stream.read(CHUNK):
        digest.update(chunk)
        if sink is not None:
            sink.write(chunk)
        size += len(chunk)
        if progress is not None:
            progress(len(chunk))
    return digest.hexdigest(), size


def hash_file(path: Path, *, progress: Callable[[int], None] | None = None) -> tuple[str, int]:
    """sha256 and size of one file."""
    with open(path, "rb") as stream:
        return hash_stream(stream, progress=progress)


def hash_file_beside(path: Path) -> tuple[str, int]:
    """sha256 and size of one file, for a thread hashing beside busy Python code: mapped a window at a time.

    Each window needs the GIL back once, and a thread waiting for a busy interpreter's GIL waits its switch
    interval (5 ms), so 1 MiB reads doubled a 1 GB import. Mapping instead of reading saves copying the
    file (about 0.25 s of kernel time per GB here). One window at a time keeps the resident size bounded,
    since mapped pages count as resident. A file cut short while a window is mapped would end the process
    with SIGBUS, so the size is checked again after hashing and a change is an error.
    """
    digest = hashlib.sha256()
    with open(path, "rb", buffering=0) as stream:
        size = os.fstat(stream.fileno()).st_size
        for start in range(0, size, BESIDE_CHUNK):
            length = min(BESIDE_CHUNK, size - start)
            with mmap.mmap(stream.fileno(), length, access=mmap.ACCESS_READ, offset=start) as window:
                window.madvise(mmap.MADV_SEQUENTIAL)
                digest.update(window)
        if os.fstat(stream.fileno()).st_size != size:
            raise OSError("the file changed size while it was hashed; import it once it is complete")
    return digest.hexdigest(), size


def walk_files(root: Path, *, follow_links: bool = False, skip: Collection[str] = ()) -> Iterator[str]:
    """Every regular file under `root`, as sorted POSIX paths relative to it, leaving out the top-level
    folders named in `skip`. Links are refused unless `follow_links`, which lists a link to a regular file
    as that file (the Hugging Face hub's cache links every file of a download to its blob)."""
    for directory, subdirs, files in os.walk(root):
        if Path(directory) == root:
            subdirs[:] = [name for name in subdirs if name not in skip]
        linked = next((name for name in subdirs if (Path(directory) / name).is_symlink()), None)
        if linked is not None:  # os.walk would pass over it: its files would be left out without a word
            raise OSError(f"{Path(directory) / linked}: a link to a folder (copy the folder itself in its place)")
        subdirs.sort()
        for name in sorted(files):
            full = Path(directory) / name
            relative = full.relative_to(root).as_posix()
            if "\n" in relative or "\r" in relative:
                raise OSError(f"{full!r}: file names with line breaks cannot be stored")
            if (full.is_symlink() and not follow_links) or not full.is_file():
                raise OSError(f"{full}: not a regular file (links and special files cannot be stored)")
            yield relative


def manifest_text(entries: Iterable[FileEntry]) -> str:
    """Canonical text of a manifest: one `sha256 size path` line per file, sorted by path."""
    lines = [f"{entry.sha256} {entry.size} {entry.path}\n" for entry in sorted(entries, key=lambda e: e.path)]
    return "".join(lines)


def version_id(entries: Iterable[FileEntry]) -> str:
    """The version id: sha256 of the canonical manifest text."""
    return hashlib.sha256(manifest_text(entries).encode("utf-8")).hexdigest()
