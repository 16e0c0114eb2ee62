"""Typed records the store hands out: feature schemas, dataset summaries, lineage and versions."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, NamedTuple


@dataclass(frozen=True)
class FeatureInfo:
    """One LeRobot feature: dtype (`video` for video features) and shape."""

    dtype: str
    shape: tuple[int, ...]

    def to_json(self) -> dict[str, Any]:
        return {"dtype": self.dtype, "shape": list(self.shape)}


@dataclass(frozen=True)
class DatasetSummary:
    """What the catalog keeps about a version's content, so reading commands never open LeRobot."""

    codebase_version: str
    fps: float
    episodes: int
    frames: int
    features: dict[str, FeatureInfo]
    tasks: tuple[str, ...]
    robot_type: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "codebase_version": self.codebase_version,
            "fps": self.fps,
            "episodes": self.episodes,
            "frames": self.frames,
            "features": {key: info.to_json() for key, info in self.features.items()},
            "tasks": list(self.tasks),
            "robot_type": self.robot_type,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DatasetSummary:
        return cls(
            codebase_version=data["codebase_version"],
            fps=data["fps"],
            episodes=data["episodes"],
            frames=data["frames"],
            features={k: FeatureInfo(v["dtype"], tuple(v["shape"])) for k, v in data["features"].items()},
            tasks=tuple(data["tasks"]),
            robot_type=data.get("robot_type"),
        )


@dataclass(frozen=True)
class Lineage:
    """How a version came to be (its parents aside): the operation and its parameters, who, when, why."""

    operation: str
    params: dict[str, Any] = field(default_factory=dict)
    message: str = ""
    user: str = ""
    created: str = ""  # ISO 8601, UTC
    flywheel_version: str = ""


@dataclass(frozen=True)
class VersionKey:
    """A version's position in the store: dataset name and sequence number."""

    name: str
    seq: int

    @property
    def label(self) -> str:
        return f"v{self.seq}"

    def __str__(self) -> str:
        return f"{self.name}@v{self.seq}"


class ParentRef(NamedTuple):
    """A parent of a version: where it sits and its id."""

    key: VersionKey
    id: str


@dataclass(frozen=True)
class Version:
    """One registered, immutable dataset version."""

    key: VersionKey
    id: str
    summary: DatasetSummary
    lineage: Lineage
    bytes: int
    files: int
    parents: tuple[ParentRef, ...] = ()
    tags: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.key.name

    @property
    def seq(self) -> int:
        return self.key.seq


STANDARD_EPISODE_FIELDS = (
    "source", "mode", "operator", "object", "object_set", "scene", "seed", "success", "embodiment",
    "source_file", "source_hash", "failure_frames", "recovery_frames",
)
BUILTIN_EPISODE_FIELDS = ("episode_index", "length", "task", "content_hash")


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode of a version: LeRobot's own columns that queries need, its content hash and metadata."""

    index: int
    length: int
    tasks: tuple[str, ...]
    content_hash: str
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def task(self) -> str | None:
        return self.tasks[0] if self.tasks else None

    def fields(self) -> dict[str, Any]:
        """What `--where` sees: metadata plus episode_index, length, task and content_hash."""
        return {**self.metadata, "episode_index": self.index, "length": self.length, "task": self.task,
                "content_hash": self.content_hash}

    def to_json(self) -> dict[str, Any]:
        return {"episode_index": self.index, "length": self.length, "tasks": list(self.tasks),
                "content_hash": self.content_hash, "metadata": self.metadata}


class SuccessCounts(NamedTuple):
    """How many episodes are labelled successful, failed, and not at all."""

    succeeded: int
    failed: int
    unlabelled: int


def success_counts(records: Iterable[EpisodeRecord]) -> SuccessCounts:
    labels = [record.metadata.get("success") for record in records]
    return SuccessCounts(sum(label is True for label in labels), sum(label is False for label in labels),
                         sum(label is None for label in labels))
