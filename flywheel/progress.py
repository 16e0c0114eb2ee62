"""Progress bars for long operations: on for a terminal, off under `--quiet` or when piped."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

Advance = Callable[..., None]  # advance(n, note=None): n more units done; `note` shown beside the bar


def _noop(_: int, note: str | None = None) -> None:
    return None


@contextmanager
def progress_bar(*, total: int | None, description: str, enabled: bool, unit: str = "B") -> Iterator[Advance]:
    """Yield a function that advances a bar by n units; a no-op when disabled or not on a TTY."""
    if not enabled or not sys.stderr.isatty():
        yield _noop
        return
    from tqdm import tqdm  # only commands that show a bar pay for the import

    scale = unit == "B"
    with tqdm(total=total, desc=description, unit=unit, unit_scale=scale, unit_divisor=1024 if scale else 1000,
              leave=False, file=sys.stderr) as bar:
        def advance(count: int, note: str | None = None) -> None:
            bar.update(count)
            if note:
                bar.set_postfix_str(note, refresh=False)

        yield advance
