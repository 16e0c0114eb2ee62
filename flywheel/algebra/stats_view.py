"""`flywheel datasets stats`: a version's stored statistics, element by element, by the feature's own names.

What a policy normalises with is in `meta/stats.json`, one list per statistic and feature; this puts each
element's figures on a line named by its joint (`compat.value_names`), or by its index, or per channel for a
camera. It reads stats.json and info.json only (no LeRobot, no data file), so it answers at once.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from flywheel.algebra.diff import element_name
from flywheel.algebra.source import SourceVersion
from flywheel.dataset_files import LEROBOT_COLUMNS
from flywheel.errors import UsageError
from flywheel.store.records import Version
from flywheel.store.store import Store

SHOWN = ("mean", "std", "min", "max", "q01", "q50", "q99")


class ElementStats(NamedTuple):
    """One element of a feature's stored statistics (None where stats.json lacks that statistic)."""

    feature: str
    element: str
    count: int | None
    values: dict[str, float | None]  # SHOWN statistic -> value


def stored_stats(store: Store, version: Version, *, features: Sequence[str] = (),
                 positional: bool = False) -> list[ElementStats]:
    """Every element of the stored statistics of `features` (all but LeRobot's positional columns by default,
    those too with `positional`), in the version's feature order."""
    source = SourceVersion(store, version)
    known = source.info["features"]
    unknown = [name for name in features if name not in known]
    if unknown:
        raise UsageError(f"--feature {unknown[0]!r}: {version.key} has no such feature; it has "
                         f"{', '.join(known)}")
    stats = json.loads((source.root / "meta" / "stats.json").read_text(encoding="utf-8"))
    chosen = list(features) or [key for key in known if key in stats and (positional or key not in LEROBOT_COLUMNS)]
    rows = []
    for key in chosen:
        stored = {stat: np.asarray(value, dtype=np.float64).reshape(-1) for stat, value in stats.get(key, {}).items()}
        if not stored:
            if key in features:
                raise UsageError(f"--feature {key!r}: {version.key}'s stats.json holds no statistics of it "
                                 f"(a {known[key]['dtype']} feature)")
            continue
        width = max(len(value) for stat, value in stored.items() if stat != "count")
        shape = tuple(np.shape(stats[key].get("mean", []))) or (width,)
        count = stored.get("count")
        for at in range(width):
            values = {stat: float(stored[stat][at]) if stat in stored and len(stored[stat]) == width else None
                      for stat in SHOWN}
            rows.append(ElementStats(key, element_name(source, key, at, shape), int(count[0]) if count is not None
                                     and len(count) else None, values))
    return rows
