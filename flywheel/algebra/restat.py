"""`flywheel restat`: a version with another's frames, every numeric statistic computed from them.

Operations keep the per-episode statistics of an episode they carry unchanged (a folder LeRobot wrote keeps
LeRobot's, whose float32 sums lose a near-constant channel's std); `datasets verify --stats` finds those, and
this writes them again, with stats.json, from the frames. Data and video files are linked as stored, and
camera statistics are kept (they are LeRobot's sampled frames', which only decoding would redo).
"""

from __future__ import annotations

from flywheel.algebra.derive import derive_version
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


def restat_version(store: Store, reference: str, *, into: str, message: str = "", user: str = "") -> CommitResult:
    source = SourceVersion(store, store.resolve(reference))
    picks = [EpisodePick(source, index, restat=True) for index in sorted(source.records)]
    return derive_version(store, into, picks, operation="restat", message=message, user=user,
                          params={"source": str(source.version.key)})
