"""Files written whole or not at all: a reader (another tool, a resumed run, a second worker) never sees half
of one, and a write that fails leaves the previous file and no partial one."""

from __future__ import annotations

import contextlib
import errno
import os
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


PARTIAL_SUFFIX = ".partial"
# a partial file nobody has written to for this long was left by a writer that died (SIGKILL, power loss):
# writers write theirs continuously and replace or remove it within the write
ABANDONED_AFTER_S = 3600.0


@contextlib.contextmanager
def replaced(path: Path, mode: str = "wb", *, durable: bool = False) -> Iterator[IO[Any]]:
    """A handle on a partial file beside `path` that replaces it when the block ends without an error.

    Each writer has a partial file of its own, so two writing at once leave one whole file. `durable` syncs
    the contents to disk before the switch (records a crashed run is resumed from).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{uuid.uuid4().hex}{PARTIAL_SUFFIX}")
    try:
        with open(partial, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(partial, path)
        if durable:
            sync_folder(path.parent)  # the new name, too, survives a power loss
    finally:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)


# what a filesystem that cannot sync (some network and FUSE mounts, mostly for folders) answers: the sync is
# skipped there, as SQLite skips it; an I/O error is never among them, and it is raised
_CANNOT_SYNC = {errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EBADF}


def sync_file(path: Path) -> None:
    """Put `path`'s bytes on disk (what a power loss or an OS crash would otherwise lose of recent writes)."""
    _sync(path, os.O_RDONLY)


def sync_folder(path: Path) -> None:
    """Put the entries of folder `path` on disk: names created, linked or renamed into it."""
    _sync(path, os.O_RDONLY | os.O_DIRECTORY)


def _sync(path: Path, flags: int) -> None:
    descriptor = os.open(path, flags)
    try:
        os.fsync(descriptor)
    except OSError as error:
        if error.errno not in _CANNOT_SYNC:
            raise
    finally:
        os.close(descriptor)


def sync_tree(folder: Path) -> None:
    """`sync_file` for every file under `folder`, then `sync_folder` for it and every folder in it."""
    for parent, folders, files in os.walk(folder):
        for name in files:
            sync_file(Path(parent, name))
        sync_folder(Path(parent))


def replace_text(path: Path, text: str) -> None:
    """`text` into `path`, whole or not at all."""
    with replaced(path, "w") as handle:
        handle.write(text)


def abandoned_partials(folder: Path) -> list[tuple[Path, int]]:
    """(path, size) of each partial file under `folder` untouched for `ABANDONED_AFTER_S`: a killed writer's."""
    now = time.time()
    found = []
    for path in Path(folder).rglob(f".*{PARTIAL_SUFFIX}") if Path(folder).is_dir() else ():
        with contextlib.suppress(OSError):  # a live writer may replace it meanwhile
            stat = path.stat()
            if path.is_file() and now - stat.st_mtime > ABANDONED_AFTER_S:
                found.append((path, stat.st_size))
    return found
