"""`flywheel episodes`: list a version's episodes, and derive a version with edited episode metadata."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from flywheel.algebra.derive import matching
from flywheel.algebra.source import SourceVersion
from flywheel.episode_meta import METADATA_FILE, checked_value
from flywheel.errors import UsageError
from flywheel.store.records import EpisodeRecord, Lineage
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, commit, rewrite_metadata, staging
from flywheel.store.store import Store


def list_episodes(store: Store, reference: str, *, where: str | None = None) -> list[EpisodeRecord]:
    source = SourceVersion(store, store.resolve(reference))
    return [record for _, record in matching([source], where)]


def set_metadata(
    store: Store, reference: str, *, episodes: Sequence[int], values: Mapping[str, Any], into: str | None = None,
    message: str = "", user: str = "",
) -> CommitResult:
    """A new version (of the same name unless `into`) whose listed episodes carry the new values.

    Only the metadata file changes; every other file is shared with the source version.
    """
    source = SourceVersion(store, store.resolve(reference))
    if into is not None:
        validate_name(into)
    if not episodes:
        raise UsageError("episodes set needs --episode N (repeatable)")
    if not values:
        raise UsageError("episodes set needs at least one key=value")
    missing = sorted(set(episodes) - set(source.records))
    if missing:
        raise UsageError(f"--episode {missing[0]}: {source.version.key} has episodes 0..{len(source.records) - 1}")
    def edited(record: EpisodeRecord) -> EpisodeRecord:
        checked = {key: checked_value(key, value, length=record.length) for key, value in values.items()}
        return dataclasses.replace(record, metadata={**record.metadata, **checked})

    records = [edited(r) if r.index in episodes else r for r in sorted(source.records.values(), key=lambda r: r.index)]
    with staging(store) as area:
        for entry in source.files.values():
            if entry.path != METADATA_FILE:
                area.link(entry)
        rewrite_metadata(area, records)
        return commit(
            store, area, into or source.version.name, summary=source.version.summary, episodes=records,
            lineage=Lineage(operation="episodes-set", message=message, user=user,
                            params={"source": str(source.version.key), "episodes": sorted(episodes), "values": dict(values)}),
            parents=[source.version],
        )
