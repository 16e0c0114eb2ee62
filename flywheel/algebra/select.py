"""`flywheel select`: a version with only some of its features (drop a camera, keep what two datasets share).

Every episode is kept; the data files are rewritten without the dropped columns, the kept videos are
shared as they are (a dropped camera's files are simply not linked), and each kept feature keeps its
statistics. What it is for: a policy that should not see a camera, a dataset slimmed for a smaller
machine, or two datasets made mergeable (a real robot's recording without the rig's tactile grid).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from flywheel.algebra.derive import derive_version
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.dataset_files import LEROBOT_COLUMNS
from flywheel.errors import UsageError
from flywheel.store.records import EpisodeRecord
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store

@dataclass
class ProjectedVersion(SourceVersion):
    """A stored version seen with only the features in `kept` (and LeRobot's positional ones)."""

    kept: frozenset[str] = frozenset()

    @cached_property
    def info(self) -> dict[str, Any]:
        info = dict(super().info)
        info["features"] = {key: f for key, f in info["features"].items() if key in self.kept or key in LEROBOT_COLUMNS}
        return info

    @cached_property
    def stats_columns(self) -> dict[str, dict[str, str]]:
        return {key: columns for key, columns in super().stats_columns.items() if key in self.info["features"]}

    @cached_property
    def records(self) -> dict[int, EpisodeRecord]:
        # the frames hold fewer features: their content hash is recomputed from what is written
        return {index: dataclasses.replace(record, content_hash=None) for index, record in super().records.items()}


def select_features(store: Store, reference: str, *, keep: Sequence[str] = (), drop: Sequence[str] = (), into: str,
                    message: str = "", user: str = "") -> CommitResult:
    """A new version of `into` holding every episode of `reference` with only the features `keep` names, or
    all but those `drop` names (one of the two)."""
    version = store.resolve(reference)
    features = list(version.summary.features)
    chosen = _chosen(features, keep=keep, drop=drop, label=str(version.key))
    source = ProjectedVersion(store, version, kept=frozenset(chosen))
    picks = [EpisodePick(source, index) for index in sorted(source.records)]
    params = {"source": str(version.key), "keep": list(keep) or None, "drop": list(drop) or None, "features": chosen}
    return derive_version(store, into, picks, operation="select", params=params, message=message, user=user,
                          parents=[version])


def _chosen(features: list[str], *, keep: Sequence[str], drop: Sequence[str], label: str) -> list[str]:
    """The features the result keeps, in the source's order; refusals name the feature and what there is."""
    if bool(keep) == bool(drop):
        raise UsageError("select needs --keep FEATURE... or --drop FEATURE..., not both")
    own = [key for key in features if key not in LEROBOT_COLUMNS]
    for name in [*keep, *drop]:
        if name in LEROBOT_COLUMNS:
            raise UsageError(f"{name!r} is one of LeRobot's positional columns ({', '.join(LEROBOT_COLUMNS)}), which "
                             "every dataset keeps; name the features to keep or drop among: " + ", ".join(own))
        if name not in own:
            raise UsageError(f"{label} has no feature {name!r}; its features are {', '.join(own)}")
    chosen = [key for key in own if (key in keep if keep else key not in drop)]
    if not chosen:
        raise UsageError(f"dropping {', '.join(drop)} leaves {label} with no feature; nothing was created")
    return chosen
