"""`flywheel filter`: the episodes of one version for which an expression holds."""

from __future__ import annotations

from flywheel.algebra.derive import derive_version, matching
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.errors import UsageError
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


def filter_version(store: Store, reference: str, *, where: str, into: str, message: str = "", user: str = "") -> CommitResult:
    source = SourceVersion(store, store.resolve(reference))
    kept = matching([source], where)
    if not kept:
        raise UsageError(f"--where {where!r} matches no episode of {source.version.key}; nothing was created")
    picks = [EpisodePick(source, record.index) for _, record in kept]
    return derive_version(store, into, picks, operation="filter", message=message, user=user,
                          params={"source": str(source.version.key), "where": where})
