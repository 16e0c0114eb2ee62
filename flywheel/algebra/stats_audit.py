"""`datasets verify --stats`: a version's stored statistics against the statistics of its own frames (and, on
the way, its rows against its episode table and tasks: `row_checks`).

Numeric features are recomputed from the data files as `stats.numeric_stats` defines them (LeRobot's
`get_feature_stats`, with the values' own float64 mean and std), globally and per episode. Camera features
are not decoded: their global statistics are checked against the pool of their stored per-episode ones
(LeRobot's `aggregate_feature_stats`, exact for count, mean, std, min and max). Flywheel's own versions pass
by construction; the check is for folders other tools wrote (LeRobot's float32 sums lose a near-constant
channel's std, its aggregation averages quantiles) and for versions written before 2026-12-24.
"""

from __future__ import annotations

import json
import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from flywheel.algebra import stats as S
from flywheel.algebra.diff import element_name
from flywheel.algebra.frame_stats import FrameValues
from flywheel.algebra.source import SourceVersion
from flywheel.dataset_files import LEROBOT_COLUMNS
from flywheel.progress import Advance
from flywheel.row_checks import EpisodeRows
from flywheel.store.records import Version
from flywheel.store.store import Store

SHARE_OF_STD = 0.01  # a mean, quantile or std off by a percent of the frames' std moves normalised values by that
FLOAT_PRECISION = 1e-6  # what storing a value in float32 keeps of it (relative; absolute below 1)
IMAGE_STATS = ("mean", "std", "min", "max", "count")
GLOBAL_FILE, EPISODES_FOLDER = "meta/stats.json", "meta/episodes"


class StatDeviation(NamedTuple):
    """One stored statistic's element that is not its frames' (`episode` None: `meta/stats.json`)."""

    feature: str
    stat: str
    element: str
    stored: float
    frames: float
    episode: int | None = None
    severity: float = 0.0  # how many tolerances off: orders deviations worst first

    def describe(self) -> str:
        where = f" {self.element}" if self.element else ""
        if self.stat == "missing":
            return f"{self.feature}: no statistics stored"
        if self.stat == "shape":
            return f"{self.feature}: stored statistics hold {self.stored:g} values, its frames' {self.frames:g}"
        return f"{self.stat} of {self.feature}{where} {self.stored:.6g} (its frames: {self.frames:.6g})"


class EpisodeDeviations(NamedTuple):
    """The episodes whose stored `stat` of `feature` is not their frames': how many, and the worst."""

    feature: str
    stat: str
    episodes: int
    worst: StatDeviation


class StatGroup(NamedTuple):
    """One statistic that is off its frames' somewhere in one file kind (`meta/stats.json` or the per-episode
    statistics in `meta/episodes`): in how many features (and episodes), and the worst element."""

    where: str
    stat: str
    features: int
    episodes: int  # 0 for stats.json
    worst: StatDeviation

    def describe(self) -> str:
        many = f" in {self.episodes} episode(s)" if self.episodes else ""
        if self.stat in ("missing", "shape"):
            others = f" (and {self.features - 1} more feature(s))" if self.features > 1 else ""
            return f"{self.worst.describe()}{others}{many}"
        episode = f"episode {self.worst.episode}: " if self.worst.episode is not None else ""
        return f"{self.stat} off its frames' for {self.features} feature(s){many}; worst {episode}{self.worst.describe()}"


@dataclass
class StatsAudit:
    """What `audit_stats` compared in one version, and what differed."""

    version: str
    numeric: list[str] = field(default_factory=list)  # recomputed from their frames
    cameras: list[str] = field(default_factory=list)  # checked as the pool of their episodes' statistics
    episodes: int = 0
    frames: int = 0
    deviations: list[StatDeviation] = field(default_factory=list)  # meta/stats.json, worst first (`_worst_first`)
    episode_deviations: list[EpisodeDeviations] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.deviations and not self.episode_deviations

    def groups(self) -> list[StatGroup]:
        """The deviations by file and statistic (the quantiles together), stats.json first, each file's worst
        first."""
        found = []
        by_stat: dict[str, list[StatDeviation]] = {}
        for deviation in self.deviations:
            by_stat.setdefault(_group_name(deviation.stat), []).append(deviation)
        for stat, deviations in by_stat.items():
            found.append(StatGroup(GLOBAL_FILE, _named(stat, deviations), len({d.feature for d in deviations}), 0,
                                   deviations[0]))
        by_stat_episodes: dict[str, list[EpisodeDeviations]] = {}
        for group in self.episode_deviations:
            by_stat_episodes.setdefault(_group_name(group.stat), []).append(group)
        for stat, groups in by_stat_episodes.items():
            found.append(StatGroup(EPISODES_FOLDER, _named(stat, groups), len({g.feature for g in groups}),
                                   max(g.episodes for g in groups), groups[0].worst))
        return found


def is_quantile(stat: str) -> bool:
    """One of LeRobot's quantiles (q01 ... q99)."""
    return re.fullmatch(r"q\d\d", stat) is not None


def _group_name(stat: str) -> str:
    """LeRobot's quantiles are said together: its aggregation averages them all alike."""
    return "quantiles" if is_quantile(stat) else stat


def _named(group: str, members) -> str:
    return ", ".join(sorted({m.stat for m in members})) if group == "quantiles" else group


def audit_stats(store: Store, version: Version, *, advance: Advance | None = None) -> StatsAudit:
    """Compare `version`'s stored global and per-episode statistics with its frames' (read, never written)."""
    source = SourceVersion(store, version)
    features = source.info["features"]
    path = source.root / GLOBAL_FILE
    stored = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}  # LeRobot loads without one
    audit = StatsAudit(str(version.key), numeric=S.numeric_features(features), cameras=source.camera_keys,
                       episodes=len(source.episodes))
    by_episode: dict[tuple[str, str], list[StatDeviation]] = {}
    with FrameValues(Path(tempfile.gettempdir())) as values:
        checks = EpisodeRows(list(source.episodes.values()), source.tasks,
                             data_file=lambda row: source.data_path(int(row["episode_index"])), show=str)
        for episode, part in _episode_values(source, audit.numeric, advance, checks):
            audit.frames += len(next(iter(part.values()))) if part else 0
            for key, frames in part.items():
                values.add(key, frames)
                kept = _stored_episode_stats(source, key, episode)
                found = (_compare(source, key, kept, S.numeric_stats(frames), episode=episode) if kept else
                         [StatDeviation(key, "missing", "", float("nan"), float("nan"), episode, float("inf"))])
                for deviation in found:
                    by_episode.setdefault((key, deviation.stat), []).append(deviation)
        recomputed = values.statistics()
    for key in audit.numeric:
        audit.deviations += _compare_global(source, key, stored.get(key), recomputed.get(key))
    for key in audit.cameras:
        audit.deviations += _compare_global(source, key, stored.get(key), _pooled_camera_stats(source, key))
    audit.deviations.sort(key=_worst_first)
    audit.episode_deviations = sorted(
        (EpisodeDeviations(key, stat, len({d.episode for d in found}), min(found, key=_worst_first))
         for (key, stat), found in by_episode.items()), key=lambda group: _worst_first(group.worst))
    return audit


def _worst_first(deviation: StatDeviation) -> tuple[bool, float]:
    """Features a policy reads before LeRobot's positional columns (whose statistics nothing normalises with)."""
    return deviation.feature in LEROBOT_COLUMNS, -deviation.severity


def _episode_values(source: SourceVersion, keys: list[str], advance: Advance | None, checks: EpisodeRows):
    """(episode index, {feature: its frames}) for every episode, a data file at a time; each file's rows are held
    to the episode table and the tasks on the way (`row_checks`)."""
    by_file: dict[str, list[int]] = {}
    for episode in source.episodes:
        by_file.setdefault(source.data_path(episode), []).append(episode)
    columns = list(dict.fromkeys([*keys, "episode_index"]))
    for relative, table in zip(by_file, source.file_values(by_file, columns)):
        checks.check(relative, table)
        owner = table["episode_index"]
        for episode in by_file[relative]:
            rows = owner == episode
            if rows.any():  # registration checked every episode's rows are there
                yield episode, {key: table[key][rows] for key in keys}
        if advance is not None:
            advance(len(by_file[relative]))


def _stored_episode_stats(source: SourceVersion, key: str, episode: int) -> dict[str, np.ndarray]:
    position = source.episode_positions[episode]
    found = {}
    for stat, column in source.stats_columns.get(key, {}).items():
        values = source.column_values(column)
        found[stat] = np.asarray(values[position], dtype=np.float64)
    return found


def _pooled_camera_stats(source: SourceVersion, key: str) -> dict[str, np.ndarray] | None:
    columns = source.stats_columns.get(key, {})
    if any(stat not in columns for stat in IMAGE_STATS) or not source.episodes:
        return None
    per_episode = [S.as_image_stats({stat: source.column_values(columns[stat])[position] for stat in IMAGE_STATS})
                   for position in range(len(source.episodes))]
    return S.pooled(per_episode)


def _compare_global(source: SourceVersion, key: str, stored: Mapping | None,
                    truth: Mapping[str, np.ndarray] | None) -> list[StatDeviation]:
    if truth is None:
        return []
    if stored is None:
        return [StatDeviation(key, "missing", "", float("nan"), float("nan"), severity=float("inf"))]
    return _compare(source, key, {stat: np.asarray(value, dtype=np.float64) for stat, value in stored.items()}, truth)


def _compare(source: SourceVersion, key: str, stored: Mapping[str, np.ndarray], truth: Mapping[str, np.ndarray], *,
             episode: int | None = None) -> list[StatDeviation]:
    found = []
    for off in deviating_elements(stored, truth):
        if off.stat == "shape":
            return [StatDeviation(key, "shape", "", off.stored, off.frames, episode, off.severity)]
        found.append(StatDeviation(key, off.stat, element_name(source, key, off.element, np.shape(truth[off.stat])),
                                   off.stored, off.frames, episode, off.severity))
    return found


class ElementOff(NamedTuple):
    stat: str
    element: int  # flat index into the statistic
    stored: float
    frames: float
    severity: float  # how many tolerances off


def deviating_elements(stored: Mapping[str, np.ndarray], truth: Mapping[str, np.ndarray]) -> list[ElementOff]:
    """Each element of each statistic both hold that differs from the frames' (`truth`) by more than its
    tolerance (`_tolerance`); one `shape` entry, and nothing else, where a statistic's sizes differ."""
    truth = {stat: np.asarray(value, dtype=np.float64) for stat, value in truth.items()}
    spread = truth["std"].reshape(-1) if "std" in truth else None
    middle = np.abs(truth["mean"].reshape(-1)) if "mean" in truth else None
    found = []
    for stat in (s for s in truth if s in stored):
        kept, real = np.asarray(stored[stat], dtype=np.float64).reshape(-1), truth[stat].reshape(-1)
        if kept.size != real.size:
            return [ElementOff("shape", 0, float(kept.size), float(real.size), float("inf"))]
        allowed = _tolerance(stat, real, spread=spread, middle=middle)
        off = np.abs(kept - real)
        for at in np.flatnonzero(~(off <= allowed)):  # a NaN stored counts as off
            severity = float(off[at] / allowed[at]) if allowed[at] > 0 and np.isfinite(off[at]) else float("inf")
            found.append(ElementOff(stat, int(at), float(kept[at]), float(real[at]), severity))
    return found


def _tolerance(stat: str, real: np.ndarray, *, spread: np.ndarray | None, middle: np.ndarray | None) -> np.ndarray:
    """How far a stored `stat` may be from its frames' `real`: float32 precision, plus a share of the frames' std
    for the statistics normalisation reads (a std off by a percent of itself)."""
    if stat == "count":
        return np.full(real.shape, 0.5)
    scale = FLOAT_PRECISION * np.maximum(1.0, np.abs(real))
    if stat in ("min", "max") or spread is None or spread.size != real.size:
        return scale
    if stat == "std":
        return SHARE_OF_STD * real + FLOAT_PRECISION * np.maximum(1.0, middle if middle is not None else 0.0)
    return scale + SHARE_OF_STD * spread
