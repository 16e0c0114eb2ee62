"""`flywheel merge`: the union of versions, episodes renumbered, identical episodes kept once."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from flywheel.algebra.compat import check_compatible, incompatibility
from flywheel.algebra.derive import derive_version, matching
from flywheel.algebra.select import ProjectedVersion
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.dataset_files import LEROBOT_COLUMNS
from flywheel.errors import ConflictError, UsageError
from flywheel.store.patterns import expand_patterns, is_pattern
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


@dataclass(frozen=True)
class MergeResult:
    commit: CommitResult
    skipped: list[tuple[str, int, str]]  # (version, episode, the version/episode it duplicates)
    dropped: dict[str, list[str]] = field(default_factory=dict)  # shared_features: version -> features left out


def merge_versions(
    store: Store,
    references: Sequence[str],
    *,
    into: str,
    where: str | None = None,
    keep_duplicates: bool = False,
    shared_features: bool = False,
    message: str = "",
    user: str = "",
) -> MergeResult:
    """The union of `references` (names, versions, tags, or name patterns such as `D_day*`) into `into`;
    with `shared_features`, of only the features every input has (a feature some lack is left out)."""
    patterns = [reference for reference in references if is_pattern(reference)]
    references = expand_patterns(store, references, leave_out=into)
    if len(references) < 2:
        raise UsageError("merge needs at least two references, e.g. flywheel merge D_uni D_orient --into D_uni_orient"
                         f" (it got {', '.join(references) or 'none'})")
    sources = [SourceVersion(store, store.resolve(reference)) for reference in references]
    views, dropped = _shared_views(sources) if shared_features else (sources, {})
    found = incompatibility(views)
    if found and not shared_features and _combine_on_shared(sources):
        raise ConflictError(f"{found[0]}; --shared-features merges only the features every input has")
    check_compatible(views)
    view_of = {id(source): view for source, view in zip(sources, views)}
    seen: dict[str, tuple[str, int]] = {}
    picks, skipped = [], []
    # duplicates by the inputs' own content hashes: episodes identical in all their features are identical
    # in those kept (episodes that differ only in a feature left out are both kept)
    for source, record in matching(sources, where):
        first = seen.get(record.content_hash)
        if first is not None and not keep_duplicates:
            skipped.append((str(source.version.key), record.index, f"{first[0]} episode {first[1]}"))
            continue
        seen.setdefault(record.content_hash, (str(source.version.key), record.index))
        picks.append(EpisodePick(view_of[id(source)], record.index))
    if not picks:
        raise UsageError(f"--where {where!r} matches no episode of the inputs; nothing was created")
    params = {"sources": [str(s.version.key) for s in sources], "where": where, "keep_duplicates": keep_duplicates,
              "skipped_duplicates": len(skipped), **({"patterns": patterns} if patterns else {}),
              **({"shared_features": True, "dropped_features": dropped} if shared_features else {})}
    # every input is a parent, also one whose episodes were all duplicates
    unique_parents = list({s.version.key: s.version for s in sources}.values())
    result = derive_version(store, into, picks, operation="merge", params=params, message=message, user=user,
                            parents=unique_parents)
    return MergeResult(result, skipped, dropped)


def _shared_views(sources: list[SourceVersion]) -> tuple[list[SourceVersion], dict[str, list[str]]]:
    """Each input seen with only the features all inputs have, and the features left out of each."""
    names = [list(source.info["features"]) for source in sources]
    shared = set(names[0]).intersection(*names[1:])
    if not shared - set(LEROBOT_COLUMNS):
        raise UsageError(f"{', '.join(s.label for s in sources)} share no feature beyond LeRobot's positional "
                         "columns; nothing to merge")
    views: list[SourceVersion] = []
    dropped: dict[str, list[str]] = {}
    for source, features in zip(sources, names):
        extra = [name for name in features if name not in shared]
        if not extra:
            views.append(source)
            continue
        views.append(ProjectedVersion(source.store, source.version, kept=frozenset(shared)))
        dropped[source.label] = extra
    return views, dropped


def _combine_on_shared(sources: list[SourceVersion]) -> bool:
    """Whether the inputs differ in which features they have, and combine on those they share."""
    if len({frozenset(source.info["features"]) for source in sources}) == 1:
        return False
    try:
        check_compatible(_shared_views(sources)[0])
    except (ConflictError, UsageError):
        return False
    return True
