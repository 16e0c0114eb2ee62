"""Dataset names, tags and references (`NAME`, `NAME@v3`, `NAME@<id prefix>`, `NAME@<tag>`, each with an
optional `~N`: N versions before it)."""

from __future__ import annotations

import re
from typing import NamedTuple

from flywheel.errors import NotFoundError, UsageError

MAX_NAME_LENGTH = 100
MIN_ID_PREFIX = 4
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*")
_SEQUENCE = re.compile(r"v([0-9]+)")
_HEX = re.compile(r"[0-9a-f]+")
_BACK = re.compile(r"~([0-9]*)")


class Reference(NamedTuple):
    """A parsed reference; `selector` is None for the latest version, `back` counts versions before it (`~N`)."""

    name: str
    selector: str | None
    back: int = 0

    def __str__(self) -> str:
        base = self.name if self.selector is None else f"{self.name}@{self.selector}"
        return f"{base}~{self.back}" if self.back else base

    @property
    def base(self) -> Reference:
        """The reference `~N` counts back from."""
        return Reference(self.name, self.selector)


def validate_name(name: str, *, what: str = "dataset name") -> str:
    """Return `name` if it is a safe store name (letters, digits, `_ . -`, not starting with a symbol)."""
    if not name:
        raise UsageError(f"empty {what}: use letters, digits, '_', '.' or '-', e.g. D_uni")
    if len(name) > MAX_NAME_LENGTH:
        raise UsageError(f"{what} {name[:20]!r}... is longer than {MAX_NAME_LENGTH} characters")
    if not _NAME.fullmatch(name):
        raise UsageError(
            f"invalid {what} {name!r}: use letters, digits, '_', '.' or '-' and start with a letter or digit"
        )
    return name


LATEST = "latest"  # NAME@latest is NAME: the newest version, never a tag that could lag behind it


def validate_tag(tag: str) -> str:
    """Return `tag` if usable as a tag: a valid name that cannot be read as a sequence number."""
    validate_name(tag, what="tag")
    if _SEQUENCE.fullmatch(tag):
        raise UsageError(f"invalid tag {tag!r}: 'v<number>' is reserved for version numbers")
    if tag == LATEST:
        raise UsageError(f"invalid tag {tag!r}: NAME@{LATEST} always means the newest version; choose another tag")
    return tag


def parse_reference(text: str, *, what: str = "dataset name") -> Reference:
    """Parse `NAME[@SELECTOR][~N]` (`~` alone is `~1`, as in git); the selector is checked for syntax only."""
    base, tilde, count = text.partition("~")
    if tilde and not _BACK.fullmatch(tilde + count):
        raise UsageError(f"invalid reference {text!r}: '~' is followed by a number of versions back, e.g. D_uni~1")
    back = (int(count) if count else 1) if tilde else 0
    name, sep, selector = base.partition("@")
    validate_name(name, what=what)
    if not sep:
        return Reference(name, None, back)
    if not selector:
        raise UsageError(f"empty version in reference {text!r}: use NAME@v3, NAME@<id prefix> or NAME@<tag>")
    validate_name(selector, what="version selector")
    return Reference(name, None if selector == LATEST else selector, back)


def count_back(ref: Reference, selected_seq: int, sequences: list[int], *, listing: str) -> int:
    """The sequence number `ref.back` versions before `selected_seq` among those that exist (`sequences`);
    `listing` is the command that lists them, for the error."""
    earlier = sorted(seq for seq in sequences if seq < selected_seq)
    if ref.back > len(earlier):
        held = f"{len(earlier)} version{'' if len(earlier) == 1 else 's'}"
        raise NotFoundError(f"{ref}: {ref.name} has {held} before v{selected_seq}; see `{listing}`")
    return earlier[-ref.back] if ref.back else selected_seq


def sequence_number(selector: str) -> int | None:
    """The number in a `v<number>` selector, or None when the selector is something else."""
    match = _SEQUENCE.fullmatch(selector)
    return int(match.group(1)) if match else None


def looks_like_id_prefix(selector: str) -> bool:
    """Whether the selector could be a prefix of a version id (lower-case hex, long enough)."""
    return len(selector) >= MIN_ID_PREFIX and bool(_HEX.fullmatch(selector))
