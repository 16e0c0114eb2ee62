"""Advisory file locks (flock) that say a live process is at work: released by the kernel when it dies.

Commands that must not run twice on the same thing (an `iterate` turn, a training run) hold one while they
work, and `flywheel status` asks whether it is held to tell running work from work that was cut short.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from flywheel.errors import ConflictError


@contextmanager
def held_exclusively(path: Path, *, busy: str, remove: bool = False) -> Iterator[None]:
    """Hold the lock on `path` for the block; ConflictError(`busy`) at once when a live process holds it.

    With `remove`, the file is deleted as the block ends, while still held: a process that opened the old
    file meanwhile sees, once it gets the lock, that the path is no longer that file, and locks the new one.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConflictError(busy) from None
        if not remove or _is_file(path, fd):
            break
        os.close(fd)
    try:
        yield
    finally:
        if remove:
            path.unlink(missing_ok=True)
        os.close(fd)


def is_held(path: Path) -> bool:
    """Whether a live process holds the lock on `path` (taken and released at once when none does)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def _is_file(path: Path, fd: int) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False
