"""Each version's numeric feature summaries (`frame_stats.FeatureSummary`), kept beside the store.

An append writes the version appended to again as links, and its global statistics from scratch would read
all of it: a month of daily appends would read the month every day. The summaries its own writing left let
the next append read only what it adds. They are derived data, keyed by version id under
`<store cache>/stats/<version id>/`, written atomically, and checked against the version's `stats.json`
before use: a missing, unreadable or disagreeing file only means the version is read as before.

A version our operations wrote has a `stats.json` made from the same histograms, so every statistic is
checked; an added LeRobot folder's `stats.json` averages its episodes' quantiles (LeRobot's aggregation), so
its summaries, computed from its frames when it is added (`FolderSummaries`), are checked on min, max and
count, which that aggregation gives exactly.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import BinaryIO

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.frame_stats import FeatureSummary, FrameValues
from flywheel.atomic_files import replaced
from flywheel.store.records import Version
from flywheel.store.store import Store

FILE_NAME = "numeric.npz"
FORMAT = 2  # 2: histograms kept as their non-empty bins (1, read too: whole)
_READ_FORMATS = (1, 2)
_ARRAYS = ("mean", "mean_of_squares", "low", "high")


def summary_path(store: Store, version: Version) -> Path:
    return store.cache / "stats" / version.id / FILE_NAME


def save_summaries(store: Store, version: Version, summaries: Mapping[str, FeatureSummary]) -> None:
    """Keep `summaries` for `version`; a cache that cannot be written is left out (it only saves reading)."""
    if not summaries:
        return
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT), "names": np.array(list(summaries))}
    for position, summary in enumerate(summaries.values()):
        arrays[f"{position}.counts"] = np.array([summary.frames, summary.rows], dtype=np.int64)
        arrays[f"{position}.frame_shape"] = np.array(summary.frame_shape, dtype=np.int64)
        arrays[f"{position}.dtype"] = np.array(summary.dtype)
        arrays.update({f"{position}.{name}": getattr(summary, name) for name in _ARRAYS})
        arrays.update(_sparse(summary.histograms, prefix=f"{position}.histograms"))
    _replace(summary_path(store, version), lambda handle: np.savez(handle, **arrays))


def copy_summaries(source: Store, target: Store, version: Version) -> None:
    """Give `target` the summaries `source` keeps for `version` (a transfer), so that the next append there
    reads none of it either; where there are none, or the copy fails, it is read there as before."""
    found = summary_path(source, version)
    if found.is_file():
        def copy(handle: BinaryIO) -> None:
            with open(found, "rb") as kept:
                shutil.copyfileobj(kept, handle)

        _replace(summary_path(target, version), copy)


def _replace(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """Write `path` whole or not at all; a cache that cannot be written is left out, it only saves reading."""
    with contextlib.suppress(OSError):
        with replaced(path, "wb") as handle:
            write(handle)


def read_summaries(store: Store, version: Version) -> tuple[dict[str, FeatureSummary], dict] | None:
    """The summaries kept for `version` and its stats.json, as they are (`load_summaries` checks that they
    agree); None where there are none or they cannot be read."""
    path = summary_path(store, version)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as arrays:
            if int(arrays["format"]) not in _READ_FORMATS:
                return None
            names = [str(name) for name in arrays["names"]]
            summaries = {name: _summary(arrays, position) for position, name in enumerate(names)}
        stored = json.loads((store.path(version) / "meta" / "stats.json").read_text(encoding="utf-8"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    return summaries, stored


def load_summaries(store: Store, version: Version, keys: list[str]) -> dict[str, FeatureSummary] | None:
    """The summaries of `keys` kept for `version`, if every one is there and agrees with its stats.json."""
    read = read_summaries(store, version)
    if read is None:
        return None
    summaries, stored = read
    if not set(keys) <= set(summaries):
        return None
    chosen = {key: summaries[key] for key in keys}
    checked = EXACT_STATS if version.lineage.operation != "add" else ADDED_STATS
    return chosen if all(_agrees(summary, stored.get(key), checked) for key, summary in chosen.items()) else None


def describes(summary: FeatureSummary, stored: dict | None) -> bool:
    """Whether the summary has the min, max and count of `stored` (a stats.json entry): `_agrees` on
    ADDED_STATS without LeRobot's statistics code, for commands that only read."""
    if not stored:
        return False
    try:
        return (int(np.sum(stored["count"])) == summary.frames and all(
            np.array_equal(np.asarray(stored[stat]).astype(summary.dtype).astype(np.float64).reshape(-1),
                           np.asarray(kept, dtype=np.float64).reshape(-1))
            for stat, kept in (("min", summary.low), ("max", summary.high))))
    except (KeyError, ValueError, TypeError):
        return False


class FolderSummaries:
    """The summaries of a folder's numeric features, built from the data rows its inspection reads
    (`inspect_dataset(rows_read=...)`), so that an added folder is not read again for them; a batch that
    cannot be summarised leaves none (derived data: the version is then read in full, as before)."""

    def __init__(self, features: Mapping[str, Mapping], scratch: Path) -> None:
        self._dtypes = {key: features[key]["dtype"] for key in S.numeric_features(features)}
        self._values = FrameValues(scratch)  # spilled past its budget, as an operation's are
        self._failed = False

    def __call__(self, rows: Mapping[str, np.ndarray]) -> None:
        if self._failed:
            return
        try:
            for key, dtype in self._dtypes.items():
                self._values.add(key, rows[key].astype(dtype, copy=False))
        except (KeyError, TypeError, ValueError, OSError):
            self._failed = True

    def save(self, store: Store, version: Version) -> None:
        if not self._failed:
            try:
                self._values.statistics()
            except (ValueError, OSError):
                return
            save_summaries(store, version, self._values.summaries)

    def __enter__(self) -> FolderSummaries:
        return self

    def __exit__(self, *_exc) -> None:
        self._values.close()


def _summary(arrays, position: int) -> FeatureSummary:
    frames, rows = (int(n) for n in arrays[f"{position}.counts"])
    return FeatureSummary(frames=frames, rows=rows, frame_shape=tuple(int(n) for n in arrays[f"{position}.frame_shape"]),
                          dtype=str(arrays[f"{position}.dtype"]), histograms=_dense(arrays, f"{position}.histograms"),
                          **{name: arrays[f"{position}.{name}"] for name in _ARRAYS})


def _sparse(histograms: np.ndarray, *, prefix: str) -> dict[str, np.ndarray]:
    """A histogram table as its non-empty bins where that is smaller: LeRobot's 5 000 bins per channel are
    mostly empty until a feature has many frames (a rig session's summaries, 2.7 MB whole, take 0.43 MB so)."""
    flat = histograms.reshape(-1)
    at = np.flatnonzero(flat)
    if at.size * (at.itemsize + flat.itemsize) >= flat.nbytes:  # filled (many frames): whole is smaller
        return {prefix: histograms}
    return {f"{prefix}.shape": np.array(histograms.shape, dtype=np.int64), f"{prefix}.at": at, f"{prefix}.counts": flat[at]}


def _dense(arrays, prefix: str) -> np.ndarray:
    if prefix in arrays:  # whole (format 1, or filled bins)
        return arrays[prefix]
    counts = arrays[f"{prefix}.counts"]
    histograms = np.zeros(int(np.prod(arrays[f"{prefix}.shape"])), dtype=counts.dtype)
    histograms[arrays[f"{prefix}.at"]] = counts
    return histograms.reshape(tuple(int(n) for n in arrays[f"{prefix}.shape"]))


EXACT_STATS = ("min", "max", "count", "q01", "q50", "q99")  # from the same histograms as the summary's
ADDED_STATS = ("min", "max", "count")


def _agrees(summary: FeatureSummary, stored: dict | None, checked: tuple[str, ...]) -> bool:
    """Whether the summary gives the `checked` statistics the version stores, exactly; min and max in the
    feature's dtype (LeRobot's recorder keeps a float32 feature's timestamps in float64 for its statistics)."""
    if not stored:
        return False
    found = summary.statistics()

    def stored_values(stat: str) -> np.ndarray:
        values = np.asarray(stored[stat])
        return values.astype(summary.dtype) if stat in ("min", "max") else values

    try:
        return all(np.array_equal(np.asarray(found[stat], dtype=np.float64).reshape(-1),
                                  stored_values(stat).astype(np.float64).reshape(-1))
                   for stat in checked)
    except (KeyError, ValueError):
        return False
