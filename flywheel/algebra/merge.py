"""`flywheel merge`: the union of versions, episodes renumbered, identical episodes kept once."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from flywheel.algebra.compat import check_compatible
from flywheel.algebra.derive import derive_version, matching
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.errors import UsageError
from flywheel.store.patterns import expand_patterns, is_pattern
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


@dataclass(frozen=True)
class MergeResult:
    commit: CommitResult
    skipped: list[tuple[str, int, str]]  # (version, episode, the version/episode it duplicates)


def merge_versions(
    store: Store,
    references: Sequence[str],
    *,
    into: str,
    where: str | None = None,
    keep_duplicates: bool = False,
    message: str = "",
    user: str = "",
) -> MergeResult:
    """The union of `references` (names, versions, tags, or name patterns such as `D_day*`) into `into`."""
    patterns = [reference for reference in references if is_pattern(reference)]
    references = expand_patterns(store, references, leave_out=into)
    if len(references) < 2:
        raise UsageError("merge needs at least two references, e.g. flywheel merge D_uni D_orient --into D_uni_orient"
                         f" (it got {', '.join(references) or 'none'})")
    sources = [SourceVersion(store, store.resolve(reference)) for reference in references]
    check_compatible(sources)
    seen: dict[str, tuple[str, int]] = {}
    picks, skipped = [], []
    for source, record in matching(sources, where):
        first = seen.get(record.content_hash)
        if first is not None and not keep_duplicates:
            skipped.append((str(source.version.key), record.index, f"{first[0]} episode {first[1]}"))
            continue
        seen.setdefault(record.content_hash, (str(source.version.key), record.index))
        picks.append(EpisodePick(source, record.index))
    if not picks:
        raise UsageError(f"--where {where!r} matches no episode of the inputs; nothing was created")
    params = {"sources": [str(s.version.key) for s in sources], "where": where, "keep_duplicates": keep_duplicates,
              "skipped_duplicates": len(skipped), **({"patterns": patterns} if patterns else {})}
    # every input is a parent, also one whose episodes were all duplicates
    unique_parents = list({s.version.key: s.version for s in sources}.values())
    result = derive_version(store, into, picks, operation="merge", params=params, message=message, user=user,
                            parents=unique_parents)
    return MergeResult(result, skipped)
