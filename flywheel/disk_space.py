"""A full disk (or quota), said in one line: where, and what frees space."""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from flywheel.errors import DiskFullError

NO_SPACE = frozenset({errno.ENOSPC, errno.EDQUOT})
# below this, an SQLite I/O error (it cannot grow its shared-memory file) is the disk being full
NEARLY_FULL_BYTES = 1 << 20


def is_out_of_space(error: BaseException) -> bool:
    """An OSError with ENOSPC or EDQUOT, or a library's own error that carries the OS's words for them
    (safetensors' SafetensorError: 'I/O error: No space left on device (os error 28)')."""
    if isinstance(error, OSError):
        return error.errno in NO_SPACE
    if isinstance(error, DiskFullError):
        return False  # already says so, naming the place
    return any(os.strerror(number) in str(error) for number in NO_SPACE)


def free_bytes(folder: Path) -> int | None:
    """Free bytes on the filesystem holding `folder`; None if that cannot be read."""
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def disk_full(where: Path | str | None, *, doing: str = "", store: Path | None = None,
              policies: Path | None = None, gc_can_run: bool = True) -> DiskFullError:
    """The one-line error for a write that found no space: at `where` if the writer named it, else on the
    disks of the workspace's store and policies; stored versions are never touched by one."""
    during = f" while {doing}" if doing else ""
    folders = "; ".join(f"{what} {folder}" for what, folder in (("the store is", store), ("policies are in", policies))
                        if folder is not None)
    disk = "that disk" if where else f"the disk it writes to ({folders})" if folders else "the disk it writes to"
    gc = "; `flywheel datasets gc` frees what no version uses" if gc_can_run else ""
    return DiskFullError(f"{f'{where}: ' if where else ''}no space left on device{during}; free space on {disk} and run "
                         f"the command again (versions already stored are intact{gc})")


@contextmanager
def writing_into(folder: Path, *, doing: str) -> Iterator[None]:
    """Name `folder` in the full-disk error of a write the block makes (one that goes to another disk than
    the workspace's: an export's destination, the other end of a push or pull)."""
    try:
        yield
    except Exception as error:  # noqa: BLE001 - only a full disk is turned into another error
        if is_out_of_space(error):
            raise disk_full(folder, doing=doing) from None
        raise
