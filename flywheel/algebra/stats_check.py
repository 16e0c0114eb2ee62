"""Whether a version's stored std is its frames': LeRobot's own writing sums float32 values in float32, which
loses the std of a channel that hardly moves beside its value (a wrist held near -pi/2), and LeRobot's
normalisation divides by it. Checked where a folder LeRobot wrote enters the store (`datasets add`)."""

from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.diff import element_name
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.summary_cache import load_summaries
from flywheel.store.records import Version
from flywheel.store.store import Store

RELATIVE_TOLERANCE = 0.01  # a std off by a percent changes normalised values by a percent


class StdMismatch(NamedTuple):
    feature: str
    element: str
    stored: float  # in stats.json
    frames: float  # the frames' own (float64)

    def describe(self) -> str:
        where = f" {self.element}" if self.element else ""
        return f"{self.feature}{where} {self.stored:.3g} (its frames: {self.frames:.3g})"


def std_mismatches(store: Store, version: Version) -> list[StdMismatch]:
    """Each numeric channel whose stats.json std is off its frames' by more than RELATIVE_TOLERANCE, worst first;
    empty where the version keeps no summaries to compare with (nothing is read for this)."""
    source = SourceVersion(store, version)
    keys = S.numeric_features(source.info["features"])
    summaries = load_summaries(store, version, keys) if keys else None
    if not summaries:
        return []
    stored = json.loads((source.root / "meta" / "stats.json").read_text(encoding="utf-8"))
    found = []
    for key, summary in summaries.items():
        truth = np.asarray(summary.statistics()["std"], dtype=np.float64).reshape(-1)
        kept = np.asarray(stored.get(key, {}).get("std", []), dtype=np.float64).reshape(-1)
        if kept.shape != truth.shape:
            continue
        for at in np.flatnonzero(np.abs(kept - truth) > RELATIVE_TOLERANCE * truth):
            found.append(StdMismatch(key, element_name(source, key, int(at), truth.shape), float(kept[at]),
                                     float(truth[at])))
    return sorted(found, key=lambda m: -abs(m.stored - m.frames) / max(m.frames, np.finfo(np.float64).tiny))
