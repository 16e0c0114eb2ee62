"""`flywheel diff`: what changed between two versions — episodes (by content hash), their metadata and tasks,
schema, statistics."""

from __future__ import annotations

import json
from collections import defaultdict, deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from flywheel.algebra.compat import VIDEO_PROPERTIES, value_names
from flywheel.algebra.source import SourceVersion
from flywheel.errors import NotFoundError
from flywheel.store.records import STANDARD_EPISODE_FIELDS, EpisodeRecord, Version
from flywheel.store.store import Store

COMPARED_STATS = ("mean", "std", "min", "max")


@dataclass(frozen=True)
class EpisodeChange:
    """An episode both versions hold (the same frames) whose metadata or tasks differ."""

    left: int  # its index in the left version
    right: int  # and in the right one
    fields: dict[str, list[Any]]  # field -> [left value, right value]; a field one side lacks is null there
    absent: dict[str, str] = field(default_factory=dict)  # free-form field -> the side ("left"/"right") lacking it

    def to_json(self) -> dict[str, Any]:
        return {"left_episode": self.left, "right_episode": self.right, "fields": self.fields, "absent": self.absent}


@dataclass
class DiffReport:
    left: str
    right: str
    added: list[int] = field(default_factory=list)  # episode indices in `right`
    removed: list[int] = field(default_factory=list)  # episode indices in `left`
    common: int = 0
    changed: list[EpisodeChange] = field(default_factory=list)  # common episodes with other metadata or tasks
    schema: list[str] = field(default_factory=list)
    stats: dict[str, dict[str, Any]] = field(default_factory=dict)  # feature -> stat -> right - left

    def to_json(self) -> dict[str, Any]:
        return {"left": self.left, "right": self.right, "added": self.added, "removed": self.removed,
                "common": self.common, "changed": [change.to_json() for change in self.changed],
                "schema": self.schema, "stats": self.stats}


def diff_versions(store: Store, left_ref: str, right_ref: str | None = None) -> DiffReport:
    """What changed from `left_ref` to `right_ref`; with one reference, from the version before it (as `~1`
    counts) to it, as `git show` shows a commit."""
    if right_ref is None:
        right_ref, left_ref = left_ref, str(version_before(store, left_ref).key)
    left, right = SourceVersion(store, store.resolve(left_ref)), SourceVersion(store, store.resolve(right_ref))
    report = DiffReport(str(left.version.key), str(right.version.key))
    _episodes(left, right, report)
    report.schema = schema_changes(left, right)
    report.stats = _stats(left, right)
    return report


def _previous(store: Store, version: Version) -> Version | None:
    """The version of the same name before `version`, if any."""
    earlier = [v for v in store.catalog.versions(version.name) if v.seq < version.seq]
    return earlier[-1] if earlier else None


def version_before(store: Store, reference: str) -> Version:
    """The version of the same name before the one `reference` names."""
    version = store.resolve(reference)
    previous = _previous(store, version)
    if previous is None:
        raise NotFoundError(f"{version.key} is the first version of {version.name}: nothing before it to compare "
                            f"with; name two versions (`flywheel diff A B`)")
    return previous


def _episodes(left: SourceVersion, right: SourceVersion, report: DiffReport) -> None:
    """Pair episodes by content hash (the n-th copy on the left with the n-th on the right); the rest were
    added or removed, and a pair whose metadata or tasks differ changed."""
    unpaired: dict[str, deque[int]] = defaultdict(deque)
    for index in sorted(left.records):
        unpaired[left.records[index].content_hash].append(index)
    for index in sorted(right.records):
        waiting = unpaired[right.records[index].content_hash]
        if not waiting:
            report.added.append(index)
            continue
        report.common += 1
        before, after = left.records[waiting[0]], right.records[index]
        fields = _changed_fields(before, after)
        if fields:
            absent = {key: side for key in fields if key != "tasks"
                      for side, record in (("left", before), ("right", after)) if _lacks(record.metadata, key)}
            report.changed.append(EpisodeChange(waiting[0], index, fields, absent))
        waiting.popleft()
    report.removed = sorted(index for waiting in unpaired.values() for index in waiting)


def _lacks(metadata: dict[str, Any], key: str) -> bool:
    """Whether an episode lacks a free-form field, which one set to null does not (a standard field always
    exists: null is its unknown)."""
    return key not in metadata and key not in STANDARD_EPISODE_FIELDS


def _changed_fields(before: EpisodeRecord, after: EpisodeRecord) -> dict[str, list[Any]]:
    def spelled(metadata: dict[str, Any], key: str) -> str | None:  # as stored: true is not 1, as in --where
        return None if _lacks(metadata, key) else json.dumps(metadata.get(key), sort_keys=True)

    fields = {key: [before.metadata.get(key), after.metadata.get(key)]
              for key in sorted(set(before.metadata) | set(after.metadata))
              if spelled(before.metadata, key) != spelled(after.metadata, key)}
    if before.tasks != after.tasks:
        fields["tasks"] = [list(before.tasks), list(after.tasks)]
    return fields


class SchemaChange(NamedTuple):
    previous: str  # the version of the same name before
    changes: list[str]


def changes_from_previous(store: Store, version: Version) -> SchemaChange | None:
    """How `version`'s schema differs from the version of its name before it (None where it does not, or is
    the first): a derived version written into an existing name with other features is likely a slip of --into."""
    previous = _previous(store, version)
    if previous is None:
        return None
    changes = schema_changes(SourceVersion(store, previous), SourceVersion(store, version))
    return SchemaChange(str(previous.key), changes) if changes else None


def schema_changes(left: SourceVersion, right: SourceVersion) -> list[str]:
    """Each difference in fps, features (dtype, shape) and video format from `left` to `right`."""
    changes = []
    if float(left.info["fps"]) != float(right.info["fps"]):
        changes.append(f"fps {left.info['fps']} -> {right.info['fps']}")
    fl, fr = left.info["features"], right.info["features"]
    for name in sorted(set(fl) - set(fr)):
        changes.append(f"feature {name} removed")
    for name in sorted(set(fr) - set(fl)):
        changes.append(f"feature {name} added ({fr[name]['dtype']} {tuple(fr[name]['shape'])})")
    for name in sorted(set(fl) & set(fr)):
        a, b = fl[name], fr[name]
        if a["dtype"] != b["dtype"] or list(a["shape"]) != list(b["shape"]):
            changes.append(f"feature {name}: {a['dtype']} {tuple(a['shape'])} -> {b['dtype']} {tuple(b['shape'])}")
        for prop in VIDEO_PROPERTIES if a["dtype"] == "video" == b["dtype"] else ():
            if a.get("info", {}).get(prop) != b.get("info", {}).get(prop):
                changes.append(f"feature {name}: {prop} {a['info'].get(prop)} -> {b['info'].get(prop)}")
    return changes


def _stats(left: SourceVersion, right: SourceVersion) -> dict[str, dict[str, Any]]:
    """Per feature in both: frame counts, and for each compared statistic the largest change, the element it
    is in (by the feature's names where it has them) and its values; a mean's change also in the left std."""
    sl, sr = (json.loads((s.root / "meta" / "stats.json").read_text()) for s in (left, right))
    deltas: dict[str, dict[str, Any]] = {}
    for feature in sorted(set(sl) & set(sr)):
        entry: dict[str, Any] = {"count": [int(np.sum(sl[feature]["count"])), int(np.sum(sr[feature]["count"]))]}
        if left.info["features"].get(feature, {}).get("dtype") in ("video", "image"):
            entry["sampled"] = True  # LeRobot's camera statistics count the frames it samples of each episode
        for stat in COMPARED_STATS:
            a, b = np.asarray(sl[feature].get(stat), dtype=float), np.asarray(sr[feature].get(stat), dtype=float)
            if a.shape != b.shape:
                continue
            if not a.size:
                entry[stat] = {"max_abs_delta": 0.0}
                continue
            at = int(np.argmax(np.abs(b - a)))
            change = {"max_abs_delta": float(abs(b.flat[at] - a.flat[at])), "element": element_name(left, feature, at, a.shape),
                      "left": float(a.flat[at]), "right": float(b.flat[at])}
            spread = np.asarray(sl[feature].get("std"), dtype=float)
            if stat == "mean" and spread.shape == a.shape and spread.flat[at] > 0:
                change["in_left_std"] = float((b.flat[at] - a.flat[at]) / spread.flat[at])
            entry[stat] = change
        deltas[feature] = entry
    return deltas


def element_name(version: SourceVersion, feature: str, flat: int, shape: tuple[int, ...]) -> str:
    """The name of element `flat` of `feature`'s statistics (`compat.value_names`, where they number as many),
    else its index ('' for a scalar feature); image statistics are per channel."""
    info = version.info["features"].get(feature, {})
    if info.get("dtype") in ("video", "image"):  # names there are the frame's axes; statistics are per channel
        return f"channel {flat}"
    names = value_names(info) if "shape" in info else None
    size = int(np.prod(shape)) if shape else 1
    if names is not None and len(names) == size:
        return names[flat]
    if size == 1:
        return ""  # a scalar feature: nothing to name
    return str(list(map(int, np.unravel_index(flat, shape)))) if len(shape) > 1 else f"[{flat}]"


def describe_change(stat: str, change: dict[str, Any]) -> str:
    """One statistic's largest change, for people: 'mean of hand_1 0.12 -> 0.53 (+0.8 std)'."""
    where = f" of {change['element']}" if change["element"] else ""
    line = f"{stat}{where} {change['left']:.4g} -> {change['right']:.4g}"
    return line + (f" ({change['in_left_std']:+.2g} std)" if "in_left_std" in change else "")


SHOWN_CHANGES = 10


def describe_episode_changes(changes: list[EpisodeChange]) -> list[str]:
    """For people: how many common episodes changed which fields, then the first few changes one per line."""
    if not changes:
        return []
    counts: dict[str, int] = defaultdict(int)
    for change in changes:
        for name in change.fields:
            counts[name] += 1
    lines = [f"metadata changed in {len(changes)} episode{'s' if len(changes) != 1 else ''}: "
             + ", ".join(f"{name} ({count})" for name, count in sorted(counts.items()))]
    for change in changes[:SHOWN_CHANGES]:
        moved = "" if change.left == change.right else f" (episode {change.left} before)"
        edits = "; ".join(f"{name} {_shown(change, name, 'left', before)} -> {_shown(change, name, 'right', after)}"
                          for name, (before, after) in change.fields.items())
        lines.append(f"  episode {change.right}{moved}: {edits}")
    if len(changes) > SHOWN_CHANGES:
        lines.append(f"  ... and {len(changes) - SHOWN_CHANGES} more (`--json` lists every one)")
    return lines


def _shown(change: EpisodeChange, name: str, side: str, value: Any) -> str:
    return "(absent)" if change.absent.get(name) == side else json.dumps(value)
