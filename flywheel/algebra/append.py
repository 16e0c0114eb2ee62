"""Registering freshly written episodes: as NAME's first version, or appended to its latest version."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from flywheel.algebra.frame_stats import FeatureSummary
from flywheel.algebra.summary_cache import save_summaries
from flywheel.lerobot_format import DatasetScan, inspect_dataset
from flywheel.store.records import Lineage, Version
from flywheel.store.staging import CommitResult, StagingArea, commit, rewrite_metadata, staging
from flywheel.store.store import Store


@dataclasses.dataclass(frozen=True)
class WrittenPart:
    """A LeRobot dataset folder just written (by an import or one session worker) and its episodes' metadata."""

    root: Path
    metadata: list[dict[str, Any]]
    label: str
    scan: DatasetScan | None = None  # its inspection (content hashes included), where it was made as it arrived
    summaries: Mapping[str, FeatureSummary] | None = None  # of its numeric values, where its writer computed them


def inspected(part: WrittenPart) -> WrittenPart:
    """`part` with its inspection, made now; a part that does not inspect is left for commit_episodes to report."""
    from flywheel.errors import FlywheelError

    try:
        return dataclasses.replace(part, scan=inspect_dataset(part.root))
    except FlywheelError:
        return part


def commit_written(store: Store, area: StagingArea, into: str, *, metadata: Sequence[dict[str, Any]], lineage: Lineage,
                   parents: Sequence[Version] = (), content_hashes: dict[int, str] | None = None,
                   summaries: Mapping[str, FeatureSummary] | None = None,
                   linked_rows: Mapping[str, int] | None = None) -> CommitResult:
    """Register the complete dataset written at `area`'s root as the next version of `into`, episode i with
    `metadata[i]`; `content_hashes` are those already known (by episode) and not recomputed; `summaries`, of
    the numeric features' values as written, are kept for the next version that carries this one;
    `linked_rows` as for `inspect_dataset`."""
    scan = inspect_dataset(area.path, content_hashes=content_hashes, linked_rows=linked_rows)
    episodes = [dataclasses.replace(e, metadata=metadata[i]) for i, e in enumerate(scan.episodes)]
    rewrite_metadata(area, episodes)
    result = commit(store, area, into, summary=scan.summary, episodes=episodes, lineage=lineage, parents=parents)
    if summaries:
        save_summaries(store, result.version, summaries)
    return result


def commit_episodes(store: Store, area: StagingArea, parts: Sequence[WrittenPart], *, latest: Version | None,
                    into: str, lineage: Lineage, order: Sequence[tuple[int, int]] | None = None) -> CommitResult:
    """One new version of `into`: the latest version's episodes (when there is one) followed by the parts'.

    `order` lists (part, episode) pairs when the parts' episodes interleave (session workers); by default
    each part's episodes follow the previous part's. A single part written at the root of `area` with
    nothing before it is committed as it is.
    """
    if latest is None and len(parts) == 1 and parts[0].root == area.path:
        return commit_written(store, area, into, metadata=parts[0].metadata, lineage=lineage,
                              summaries=parts[0].summaries)
    from flywheel.algebra.source import FolderSource, SourceVersion
    from flywheel.algebra.writer import EpisodePick, write_dataset

    picks = []
    if latest is not None:
        previous = SourceVersion(store, latest)
        picks += [EpisodePick(previous, i) for i in sorted(previous.records)]
    sources = []
    for part in parts:
        scan = part.scan if part.scan is not None else inspect_dataset(part.root)
        records = {e.index: dataclasses.replace(e, metadata=part.metadata[e.index]) for e in scan.episodes}
        sources.append(FolderSource(root=part.root, label=part.label, records=records))
    if order is None:
        order = [(p, index) for p, source in enumerate(sources) for index in sorted(source.records)]
    picks += [EpisodePick(sources[p], index) for p, index in order]
    with staging(store) as combined:
        written = write_dataset(combined, picks)
        return commit_written(store, combined, into, metadata=written.metadata, lineage=lineage,
                              parents=[latest] if latest is not None else [],
                              content_hashes=dict(enumerate(written.content_hashes)), summaries=written.summaries,
                              linked_rows=written.linked_rows)
