"""Whether a version's stored std is its frames': LeRobot's own writing sums float32 values in float32, which
loses the std of a channel that hardly moves beside its value (a wrist held near -pi/2), and LeRobot's
normalisation divides by it (and Flywheel's own writing did so before 2026-12-24). Said by `datasets add` and
`datasets show`. And, said by `add`, whether its quantiles are its frames' (LeRobot's aggregation averages
its episodes')."""

from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.diff import element_name
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.summary_cache import describes, read_summaries
from flywheel.dataset_files import LEROBOT_COLUMNS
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
    """Each numeric channel whose stats.json std is off its frames' by more than RELATIVE_TOLERANCE, worst first,
    from the version's summaries (numpy only: nothing else is read, and neither LeRobot nor torch imported);
    empty where it keeps none to compare with."""
    read = read_summaries(store, version)
    if read is None:
        return []
    summaries, stored = read
    source = SourceVersion(store, version)
    found = []
    for key in S.numeric_features(source.info["features"]):
        summary = summaries.get(key)
        if summary is None or not describes(summary, stored.get(key)):
            continue
        _, truth = S.mean_and_std(summary.mean, summary.mean_of_squares, low=summary.low, high=summary.high)
        kept = np.asarray(stored[key].get("std", []), dtype=np.float64).reshape(-1)
        if kept.shape != truth.shape:
            continue
        for at in np.flatnonzero(np.abs(kept - truth) > RELATIVE_TOLERANCE * truth):
            found.append(StdMismatch(key, element_name(source, key, int(at), truth.shape), float(kept[at]),
                                     float(truth[at])))
    return sorted(found, key=lambda m: -abs(m.stored - m.frames) / max(m.frames, np.finfo(np.float64).tiny))


def quantiles_off(store: Store, version: Version) -> list[str]:
    """The numeric features whose stats.json quantiles are not their frames' (`stats_audit`'s tolerance), from the
    version's summaries; empty where it keeps none. Reads LeRobot's quantiles from the summaries' histograms
    (`lerobot.datasets.compute_stats`, without torch), so `add` says it and `show` does not."""
    from flywheel.algebra.stats_audit import deviating_elements, is_quantile

    read = read_summaries(store, version)
    if read is None:
        return []
    summaries, stored = read
    found = []
    for key in S.numeric_features(SourceVersion(store, version).info["features"]):
        summary = summaries.get(key)
        if key in LEROBOT_COLUMNS or summary is None or not describes(summary, stored.get(key)):
            continue  # nothing normalises with LeRobot's positional columns
        kept = {stat: value for stat, value in stored[key].items() if is_quantile(stat)}
        if deviating_elements(kept, summary.statistics()):
            found.append(key)
    return found


def quantiles_missing(store: Store, version: Version) -> list[str]:
    """The numeric features whose stats.json entry holds no quantiles at all (LeRobot v2.1 kept none, and its
    conversion to v3.0 adds none), though LeRobot's quantile normalisation reads them; said by `add`."""
    from flywheel.algebra.stats_audit import is_quantile

    source = SourceVersion(store, version)
    try:
        stored = json.loads((source.root / "meta" / "stats.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []  # `datasets verify` names an unreadable file
    return [key for key in S.numeric_features(source.info["features"])
            if key not in LEROBOT_COLUMNS and key in stored and not any(is_quantile(stat) for stat in stored[key])]
