"""`policies tag` / `untag`: movable names for policy versions (`pi_uni@deployed`), as datasets have.

A policy's tags live beside its versions, in `policies/NAME/.tags.json` ({tag: version number}), not in
the cards: a card is part of what a version is (pushed, fingerprinted), and a tag moves. Whatever a
tagged reference reaches records the exact version it resolved to (`NAME@vN`), never the tag.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from flywheel.atomic_files import replaced
from flywheel.errors import IntegrityError, NotFoundError
from flywheel.store.refs import validate_name, validate_tag

if TYPE_CHECKING:
    from flywheel.policies.registry import PolicyRegistry, PolicyVersion

TAGS_FILE = ".tags.json"


class TagMove(NamedTuple):
    """The version a tag now names, and the one it left (None when it is new or already named this one)."""

    version: PolicyVersion
    previous: PolicyVersion | None


def read_tags(root: Path, name: str) -> dict[str, int]:
    """`name`'s tags and the version numbers they name; empty when it has none."""
    path = Path(root) / name / TAGS_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except OSError as error:
        raise IntegrityError(f"{path}: unreadable policy tags ({error})") from None
    try:
        tags = json.loads(text)
        valid = isinstance(tags, dict) and all(isinstance(seq, int) and not isinstance(seq, bool) and seq > 0
                                               for seq in tags.values())
    except ValueError:
        valid = False
    if not valid:
        raise IntegrityError(f"{path}: damaged policy tags (expected {{\"TAG\": VERSION_NUMBER}}); fix or remove "
                             f"the file, then tag again with `flywheel policies tag`")
    return tags


def write_tags(root: Path, name: str, tags: dict[str, int]) -> None:
    """Replace `name`'s tags whole (call under the registry's lock)."""
    with replaced(Path(root) / name / TAGS_FILE, "w", durable=True) as handle:
        handle.write(json.dumps(dict(sorted(tags.items())), indent=2) + "\n")


def tag_policy(registry: PolicyRegistry, reference: str, tag: str) -> TagMove:
    """Point `tag` at the policy version `reference` names."""
    validate_tag(tag)
    version = registry.resolve(reference)
    with registry.locked():
        if not version.path.is_dir():  # removed (`policies rm` holds the lock) since it was resolved
            raise NotFoundError(f"{version.label} was removed while it was being tagged; see `flywheel policies list`")
        tags = read_tags(registry.root, version.name)
        before = tags.get(tag)
        tags[tag] = version.seq
        write_tags(registry.root, version.name, tags)
    moved_from = None
    if before is not None and before != version.seq:
        moved_from = next((v for v in registry.versions(version.name) if v.seq == before), None)
    return TagMove(registry.resolve(version.label), moved_from)


def untag_policy(registry: PolicyRegistry, name: str, tag: str) -> int:
    """Remove `name`'s tag `tag`; returns the version number it named."""
    validate_name(name, what="policy name")
    validate_tag(tag)
    with registry.locked():
        tags = read_tags(registry.root, name)
        if tag not in tags:
            held = ", ".join(sorted(tags)) or "none"
            raise NotFoundError(f"{name} has no tag {tag!r} (its tags: {held}); `flywheel policies list` shows them")
        seq = tags.pop(tag)
        write_tags(registry.root, name, tags)
    return seq
