"""Files written whole or not at all: a reader (another tool, a resumed run, a second worker) never sees half
of one, and a write that fails leaves the previous file and no partial one."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


@contextlib.contextmanager
def replaced(path: Path, mode: str = "wb", *, durable: bool = False) -> Iterator[IO[Any]]:
    """A handle on a partial file beside `path` that replaces it when the block ends without an error.

    Each writer has a partial file of its own, so two writing at once leave one whole file. `durable` syncs
    the contents to disk before the switch (records a crashed run is resumed from).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{uuid.uuid4().hex}.partial")
    try:
        with open(partial, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(partial, path)
    finally:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)


def replace_text(path: Path, text: str) -> None:
    """`text` into `path`, whole or not at all."""
    with replaced(path, "w") as handle:
        handle.write(text)
