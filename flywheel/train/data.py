"""Numeric frames of stored versions, read straight from their parquet files (no video decoding)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from flywheel.errors import UsageError
from flywheel.store.records import Version
from flywheel.store.store import Store
from flywheel.tables import dense, read_parquet


VALIDATION_FRACTION = 0.1


def split_episodes(count: int, *, seed: int) -> tuple[list[int], list[int]]:
    """(training, held-out) episode positions: a tenth held out, drawn from `seed`; both sorted."""
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed)).tolist()
    held = int(count * VALIDATION_FRACTION)
    return sorted(order[held:]), sorted(order[:held])


@dataclass(frozen=True)
class Episodes:
    """Per-episode arrays of the requested features, in episode order."""

    features: dict[str, list[np.ndarray]]

    def __len__(self) -> int:
        return len(next(iter(self.features.values())))


# where a feature a recipe needs comes from, for the datasets that lack it
FEATURE_ORIGINS = {
    "observation.tactile.grid": "the rig records it unless `collect --no-grid`; an import maps it from the sensor's topic",
    "action": "the rig records it; an import maps it from the command topic, as `flywheel import --example-mapping` shows",
}


def check_features(version: Version, features: Sequence[str]) -> None:
    """That `version` holds every feature a recipe needs; the error names the first one missing."""
    missing = [f for f in features if f not in version.summary.features]
    if missing:
        origin = f" ({FEATURE_ORIGINS[missing[0]]})" if missing[0] in FEATURE_ORIGINS else ""
        raise UsageError(f"{version.key} has no feature {missing[0]!r} (it has "
                         f"{', '.join(sorted(version.summary.features))}); this recipe needs {', '.join(features)}"
                         f"{origin}")


def load_episodes(store: Store, version: Version, features: Sequence[str]) -> Episodes:
    check_features(version, features)
    root = store.path(version)
    found: dict[str, list[np.ndarray]] = {name: [] for name in features}
    for path in sorted((root / "data").glob("*/*.parquet")):
        table = read_parquet(path, columns=["episode_index", *features])
        for _, rows in table.groupby("episode_index", sort=True):
            for name in features:
                found[name].append(dense(rows[name].to_numpy()).astype(np.float32))
    return Episodes(found)
