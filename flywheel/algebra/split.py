"""`flywheel split`: deterministic, episode-level partition of one version into named parts."""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

from flywheel.algebra.derive import derive_version, known_fields
from flywheel.algebra.expr import unknown_field
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.errors import UsageError
from flywheel.store.refs import validate_name
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store

FRACTION_SLACK = 1e-9


@dataclass(frozen=True)
class Part:
    name: str
    fraction: float


def parse_part(text: str) -> Part:
    """`NAME=FRACTION`, e.g. D_uni_train=0.8."""
    name, sep, raw = text.partition("=")
    if not sep:
        raise UsageError(f"--into {text!r}: expected NAME=FRACTION, e.g. D_uni_train=0.8")
    validate_name(name)
    try:
        fraction = float(raw)
    except ValueError:
        raise UsageError(f"--into {text!r}: {raw!r} is not a number between 0 and 1") from None
    if not 0 < fraction <= 1:
        raise UsageError(f"--into {text!r}: the fraction must be in (0, 1]")
    return Part(name, fraction)


def assign(indices: Sequence[int], parts: Sequence[Part], *, seed: int, strata: dict[int, object] | None = None) -> list[list[int]]:
    """Episode indices per part: shuffled by `seed` (within each stratum), sized by largest remainder."""
    groups: dict[object, list[int]] = defaultdict(list)
    for index in indices:
        groups[strata[index] if strata else None].append(index)
    assigned: list[list[int]] = [[] for _ in parts]
    rng = random.Random(seed)
    for key in sorted(groups, key=repr):
        members = groups[key][:]
        rng.shuffle(members)
        counts = _sizes(len(members), [p.fraction for p in parts])
        start = 0
        for slot, count in enumerate(counts):
            assigned[slot].extend(members[start:start + count])
            start += count
    return [sorted(chosen) for chosen in assigned]


def _sizes(total: int, fractions: Sequence[float]) -> list[int]:
    exact = [total * f for f in fractions]
    sizes = [int(x) for x in exact]
    budget = min(total, round(total * sum(fractions))) - sum(sizes)
    for slot in sorted(range(len(exact)), key=lambda i: exact[i] - sizes[i], reverse=True)[:max(0, budget)]:
        sizes[slot] += 1
    return sizes


def split_version(
    store: Store, reference: str, *, parts: Sequence[Part], seed: int = 0, stratify: str | None = None,
    message: str = "", user: str = "",
) -> list[CommitResult]:
    if not parts:
        raise UsageError("split needs at least one --into NAME=FRACTION")
    if len({p.name for p in parts}) != len(parts):
        raise UsageError("split parts need distinct names")
    if sum(p.fraction for p in parts) > 1 + FRACTION_SLACK:
        raise UsageError(f"split fractions add up to {sum(p.fraction for p in parts):g}, more than 1")
    source = SourceVersion(store, store.resolve(reference))
    records = sorted(source.records.values(), key=lambda r: r.index)
    strata = None
    if stratify:
        known = known_fields([source])
        if stratify not in known:
            raise UsageError(f"--stratify: {unknown_field(stratify, known)}")
        strata = {r.index: r.fields().get(stratify) for r in records}
    chosen = assign([r.index for r in records], parts, seed=seed, strata=strata)
    for part, members in zip(parts, chosen):
        if not members:
            raise UsageError(f"split part {part.name}={part.fraction:g} gets no episode of {len(records)}; nothing was created")
    results = []
    for part, members in zip(parts, chosen):
        params = {"source": str(source.version.key), "fraction": part.fraction, "seed": seed, "stratify": stratify,
                  "parts": {p.name: p.fraction for p in parts}}
        results.append(derive_version(store, part.name, [EpisodePick(source, e) for e in members], operation="split",
                                      params=params, message=message, user=user))
    return results
