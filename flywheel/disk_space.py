"""A full disk (or quota), said in one line: where, and what frees space."""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

from flywheel.errors import DiskFullError

NO_SPACE = frozenset({errno.ENOSPC, errno.EDQUOT})
# below this, an SQLite I/O error (it cannot grow its shared-memory file) is the disk being full
NEARLY_FULL_BYTES = 1 << 20


def is_out_of_space(error: BaseException) -> bool:
    return isinstance(error, OSError) and error.errno in NO_SPACE


def free_bytes(path: Path) -> int | None:
    """Free bytes on the filesystem holding `path` (its nearest existing folder); None if that cannot be read."""
    folder = Path(path)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def disk_full(where: Path | str | None, *, doing: str = "", store: Path | None = None) -> DiskFullError:
    """The one-line error for a write that found no space (`where` if the writer named it, else the store the
    command writes into); stored versions are never touched by one."""
    during = f" while {doing}" if doing else ""
    disk = "that disk" if where else f"the disk it writes to (the store is {store})" if store else "the disk it writes to"
    return DiskFullError(f"{f'{where}: ' if where else ''}no space left on device{during}; free space on {disk} and run "
                         "the command again (versions already stored are intact; `flywheel datasets gc` frees what no "
                         "version uses)")
