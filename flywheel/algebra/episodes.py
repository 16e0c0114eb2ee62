"""`flywheel episodes`: list the episodes of versions (one, several, or every dataset a name pattern matches), and
derive a version with edited episode metadata."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from flywheel.algebra.derive import known_fields, matching
from flywheel.algebra.edit_stats import EDIT_OPERATION, STATS_FILE, kept_statistics
from flywheel.algebra.expr import FIELD_NAME_RULE, is_field_name, unknown_field
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.summary_cache import save_summaries
from flywheel.dataset_files import write_json
from flywheel.episode_meta import METADATA_FILE, RESERVED, checked_value
from flywheel.errors import UsageError
from flywheel.store.records import BUILTIN_EPISODE_FIELDS, STANDARD_EPISODE_FIELDS, EpisodeRecord, Lineage, success_counts
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult, commit, rewrite_metadata, staging
from flywheel.store.store import Store


class EpisodeGroup(NamedTuple):
    """The episodes that share one value of a field: how many, their frames, how their success is labelled."""

    value: Any
    episodes: int
    frames: int
    succeeded: int
    failed: int
    unlabelled: int


class FoundEpisode(NamedTuple):
    """An episode and the version holding it."""

    version: str  # NAME@vN
    record: EpisodeRecord


def listed_sources(store: Store, references: Sequence[str]) -> list[SourceVersion]:
    """The versions the references name, name patterns expanded (`D_day*`), each version once, in order."""
    from flywheel.store.patterns import expand_patterns

    if isinstance(references, str) or not references:
        raise TypeError("references is a non-empty sequence of reference strings")
    versions = {}
    for reference in expand_patterns(store, references):
        version = store.resolve(reference)
        versions.setdefault(version.key, version)
    return [SourceVersion(store, version) for version in versions.values()]


class EpisodeListing(NamedTuple):
    """The versions searched (NAME@vN, in order) and the episodes found in them."""

    versions: list[str]
    episodes: list[FoundEpisode]


def find_episodes(store: Store, references: Sequence[str], *, where: str | None = None,
                  fields: Sequence[str] | None = None, sort: str | None = None, descending: bool = False,
                  limit: int | None = None) -> EpisodeListing:
    """The episodes of these versions that `where` keeps (over the fields any of them has), ordered by the field
    `sort` (largest first if `descending`; episodes without it last, ties in listing order) and cut to the first
    `limit`; with `fields`, their metadata cut to those fields (built-in ones stay)."""
    sources = listed_sources(store, references)
    known = known_fields(sources)
    if fields is not None:
        _check_known(fields, known, option="--fields")
    if limit is not None and limit < 1:
        raise UsageError(f"--limit {limit}: give a count of 1 or more")
    kept = [FoundEpisode(str(source.version.key), record) for source, record in matching(sources, where)]
    if sort is not None:
        _check_known([sort], known, option="--sort")
        kept = _sorted_by(kept, sort, descending=descending)
    kept = kept[:limit]
    if fields is not None:
        kept = [found._replace(record=dataclasses.replace(found.record, metadata={
            key: found.record.metadata.get(key) for key in fields if key not in BUILTIN_EPISODE_FIELDS}))
            for found in kept]
    return EpisodeListing([str(source.version.key) for source in sources], kept)


def _sorted_by(found: list[FoundEpisode], name: str, *, descending: bool) -> list[FoundEpisode]:
    """`found` in the order of field `name`; values of different kinds (booleans, numbers, text) order by kind
    first, and episodes without the field come last either way."""
    def key(value: Any) -> tuple[int, Any]:
        if isinstance(value, bool):
            return 0, value
        if isinstance(value, (int, float)):
            return 1, value
        return 2, value if isinstance(value, str) else json.dumps(value, sort_keys=True)  # lists: ranges, ...

    values = [(item.record.fields().get(name), item) for item in found]
    present = sorted(((key(value), item) for value, item in values if value is not None),
                     key=lambda pair: pair[0], reverse=descending)  # stable: ties keep the listing's order
    return [item for _, item in present] + [item for value, item in values if value is None]


def list_episodes(store: Store, reference: str, *, where: str | None = None,
                  fields: Sequence[str] | None = None) -> list[EpisodeRecord]:
    """The episodes of one version that `where` keeps (`find_episodes` of that version alone)."""
    return [found.record for found in find_episodes(store, [reference], where=where, fields=fields).episodes]


def group_episodes(store: Store, references: Sequence[str], *, by: str, where: str | None = None) -> list[EpisodeGroup]:
    """The episodes of these versions that `where` keeps, counted by their value of `by`: the most frequent first."""
    sources = listed_sources(store, references)
    _check_known([by], known_fields(sources), option="--by")
    groups: dict[str, tuple[Any, list[EpisodeRecord]]] = {}
    for _, record in matching(sources, where):
        value = record.fields().get(by)
        groups.setdefault(json.dumps(value, sort_keys=True), (value, []))[1].append(record)
    counted = [EpisodeGroup(value, len(records), sum(r.length for r in records), *success_counts(records))
               for value, records in groups.values()]
    return sorted(counted, key=lambda group: (-group.episodes, json.dumps(group.value, sort_keys=True)))


def _check_known(fields: Sequence[str], known: set[str], *, option: str) -> None:
    unknown = [field for field in fields if field not in known]
    if not fields or unknown:
        what = unknown_field(unknown[0], known) if unknown else f"no field given; known fields: {', '.join(sorted(known))}"
        raise UsageError(f"{option} {','.join(fields)!r}: {what}")


def set_metadata(
    store: Store, reference: str, *, episodes: Sequence[int] = (), where: str | None = None,
    values: Mapping[str, Any], unset: Sequence[str] = (), into: str | None = None, message: str = "",
    user: str = "",
) -> CommitResult:
    """A new version (of the same name unless `into`) whose listed episodes, or those `where` keeps, carry the
    new values and no longer carry the free-form fields in `unset`.

    Only the metadata file changes, and the statistics where the source's are LeRobot's averaged ones (an
    added folder's: see `edit_stats`); every other file is shared with the source version.
    """
    source = SourceVersion(store, store.resolve(reference))
    if into is not None:
        validate_name(into)
    if bool(episodes) == (where is not None):
        raise UsageError("episodes set needs --episode N (repeatable) or --where EXPR, not both")
    if where is not None:
        episodes = [record.index for _, record in matching([source], where)]
        if not episodes:
            raise UsageError(f"--where {where!r} matches no episode of {source.version.key}; nothing was created")
    if not values and not unset:
        raise UsageError("episodes set needs at least one key=value (episodes unset: at least one KEY)")
    missing = sorted(set(episodes) - set(source.records))
    if missing:
        raise UsageError(f"--episode {missing[0]}: {source.version.key} has episodes 0..{len(source.records) - 1}")
    unnamed = [key for key in values if not is_field_name(key)]
    if unnamed:
        raise UsageError(f"{unnamed[0]!r}: a metadata field is named with {FIELD_NAME_RULE}, so --where can name it")
    _check_unset(unset, values, [source.records[index] for index in episodes])

    def edited(record: EpisodeRecord) -> EpisodeRecord:
        checked = {key: checked_value(key, value, length=record.length) for key, value in values.items()}
        kept = {key: value for key, value in record.metadata.items() if key not in unset}
        return dataclasses.replace(record, metadata={**kept, **checked})

    records = [edited(r) if r.index in episodes else r for r in sorted(source.records.values(), key=lambda r: r.index)]
    kept = kept_statistics(store, source)
    with staging(store) as area:
        for entry in source.files.values():
            if entry.path != METADATA_FILE and not (entry.path == STATS_FILE and kept.stats_json is not None):
                area.link(entry)
        if kept.stats_json is not None:
            write_json(kept.stats_json, area.path / STATS_FILE)
        rewrite_metadata(area, records)
        result = commit(
            store, area, into or source.version.name, summary=source.version.summary, episodes=records,
            lineage=Lineage(operation=EDIT_OPERATION, message=message, user=user,
                            params={"source": str(source.version.key), "episodes": sorted(episodes), "where": where,
                                    "values": dict(values), **({"unset": sorted(unset)} if unset else {})}),
            parents=[source.version],
        )
    save_summaries(store, result.version, kept.summaries)
    return result


def _check_unset(unset: Sequence[str], values: Mapping[str, Any], chosen: Sequence[EpisodeRecord]) -> None:
    """Refuse removing what is not a free-form field the chosen episodes hold (a typo would remove nothing)."""
    for key in unset:
        if key in values:
            raise UsageError(f"{key!r} is both set and unset; give it once")
        if key in BUILTIN_EPISODE_FIELDS or key in RESERVED:
            raise UsageError(f"{key} is computed from the data and cannot be removed")
        if key in STANDARD_EPISODE_FIELDS:
            hint = "success=unknown" if key == "success" else f"{key}=null"
            raise UsageError(f"{key}: a standard field every episode has; `flywheel episodes set ... {hint}` clears it")
        if not any(key in record.metadata for record in chosen):
            held = sorted({field for record in chosen for field in record.metadata} - set(STANDARD_EPISODE_FIELDS))
            raise UsageError(f"{key}: no chosen episode has it; their free-form fields: "
                             f"{', '.join(held) or 'none'}")
