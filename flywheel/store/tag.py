"""`datasets tag` / `untag`: movable names for versions (a version itself never changes)."""

from __future__ import annotations

from flywheel.errors import NotFoundError
from flywheel.store.records import Version
from flywheel.store.refs import validate_name, validate_tag
from flywheel.store.store import Store


def tag_version(store: Store, reference: str, tag: str) -> tuple[Version, Version | None]:
    """Point `tag` at the version `reference` names; returns it and the version the tag left, if any."""
    validate_tag(tag)
    version = store.resolve(reference)
    previous = store.catalog.by_tag(version.name, tag)
    with store.catalog.transaction():
        store.catalog.set_tag(version.key, tag)
    return store.resolve(str(version.key)), (previous if previous and previous.key != version.key else None)


def untag(store: Store, name: str, tag: str) -> Version:
    """Remove a tag; returns the version it pointed at."""
    validate_name(name)
    validate_tag(tag)
    version = store.catalog.by_tag(name, tag)
    if version is None:
        raise NotFoundError(f"{name} has no tag {tag!r}; `flywheel datasets log {name}` shows its tags")
    with store.catalog.transaction():
        store.catalog.remove_tag(name, tag)
    return version
