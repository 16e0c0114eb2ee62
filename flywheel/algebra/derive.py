"""The shared path of every dataset operation: write picked episodes, validate, commit with lineage."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from flywheel.algebra.append import commit_written
from flywheel.algebra.expr import compile_where
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick, write_dataset
from flywheel.episode_meta import FIELD_KINDS
from flywheel.store.records import BUILTIN_EPISODE_FIELDS, STANDARD_EPISODE_FIELDS, EpisodeRecord, Lineage, Version
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, staging
from flywheel.store.store import Store


def known_fields(sources: Sequence[SourceVersion]) -> set[str]:
    """Fields a `--where` may use over these sources: standard, built-in and any free-form keys present."""
    found = set(STANDARD_EPISODE_FIELDS) | set(BUILTIN_EPISODE_FIELDS)
    for source in sources:
        for record in source.records.values():
            found.update(record.metadata)
    return found


def matching(sources: Sequence[SourceVersion], where: str | None) -> list[tuple[SourceVersion, EpisodeRecord]]:
    """Every (source, episode) in order, kept when `where` holds (all when it is None)."""
    keep = compile_where(where, known_fields(sources), FIELD_KINDS) if where else (lambda _row: True)
    return [(s, r) for s in sources for r in sorted(s.records.values(), key=lambda r: r.index) if keep(r.fields())]


def derive_version(
    store: Store,
    name: str,
    picks: Sequence[EpisodePick],
    *,
    operation: str,
    params: dict[str, Any],
    message: str = "",
    user: str = "",
    fps: float | None = None,
    frame_step: int = 1,
    parents: Sequence[Version] | None = None,
) -> CommitResult:
    """Build a version of `name` from `picks`; its parents are `parents`, by default every version the picks read."""
    validate_name(name)
    if parents is None:
        parents = list({id(p.source): p.source.version for p in picks}.values())
    with staging(store) as area:
        written = write_dataset(area, picks, fps=fps, frame_step=frame_step)
        carried = written.content_hashes
        known = dict(enumerate(carried)) if all(h is not None for h in carried) else None
        return commit_written(store, area, name, metadata=written.metadata, content_hashes=known, parents=parents,
                              lineage=Lineage(operation=operation, params=params, message=message, user=user),
                              summaries=written.summaries, linked_rows=written.linked_rows)
