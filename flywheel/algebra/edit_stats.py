"""The global statistics of a version that keeps another's frames as they are (a metadata edit).

A version our writing made has its frames' own `stats.json`: the edit links it, and keeps the summaries it
was made from for the new version (`summary_cache`), so the next append or merge reads none of its frames.
An added LeRobot folder's `stats.json` averages its episodes' quantiles (LeRobot's aggregation); an edited
version is an output like any other, so the edit writes its numeric statistics from the frames: from the
summaries the add left, or, where there are none, from the values read again.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from flywheel.algebra import stats as S
from flywheel.algebra.frame_stats import FeatureSummary, FrameValues
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.summary_cache import load_summaries
from flywheel.store.records import Version
from flywheel.store.store import Store

STATS_FILE = "meta/stats.json"
EDIT_OPERATION = "episodes-set"


@dataclass(frozen=True)
class KeptStatistics:
    """What an edit of `source` stores: a new `stats.json` (None: the source's is linked) and the summaries
    the new version keeps (empty where none could be made)."""

    stats_json: dict[str, Any] | None
    summaries: dict[str, FeatureSummary] = field(default_factory=dict)


def kept_statistics(store: Store, source: SourceVersion) -> KeptStatistics:
    numeric = S.numeric_features(source.info["features"])
    origin = stats_origin(store, source.version)
    summaries = load_summaries(store, origin, numeric) if origin is not None else None
    if origin is not None and origin.lineage.operation != "add":
        return KeptStatistics(None, summaries or {})
    with FrameValues(store.layout.staging, base=summaries) as values:
        if summaries is None:
            data_files = dict.fromkeys(source.data_path(episode) for episode in sorted(source.records))
            for part in source.file_values(data_files, numeric):
                for key, array in part.items():
                    values.add(key, array)
        numeric_stats = values.statistics()
        kept = dict(values.summaries)
    stored = json.loads((source.root / STATS_FILE).read_text(encoding="utf-8"))
    return KeptStatistics({**stored, **S.to_jsonable(numeric_stats)}, kept)


def stats_origin(store: Store, version: Version) -> Version | None:
    """The version whose writing made `version`'s stats.json: itself, or the version an edit (of an edit...)
    linked it from; None where that version is no longer in the catalog."""
    digest = _stats_digest(store, version)
    while version.lineage.operation == EDIT_OPERATION:
        parents = [store.catalog.by_id(parent.key.name, parent.id) for parent in version.parents]
        if len(parents) != 1 or parents[0] is None:
            return None
        if _stats_digest(store, parents[0]) != digest:  # the edit wrote its own
            return version
        version = parents[0]
    return version


def _stats_digest(store: Store, version: Version) -> str | None:
    entry = store.catalog.file(version.key, STATS_FILE)
    return None if entry is None else entry.sha256
