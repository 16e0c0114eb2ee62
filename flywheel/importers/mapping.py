"""The mapping file (TOML): which topics and fields become which dataset features, and how they align."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flywheel.errors import UsageError

SYNC_MODES = ("hold", "nearest", "interp")
STAMPS = ("header", "log")
EXAMPLE = '''\
# Flywheel import mapping: topics and fields -> LeRobot features (see DESIGN.md section 3 for names).
fps = 30                                    # the dataset's frame rate; messages are aligned onto this grid
task = "pick up the object on the table and place it in the box"
# clock_tolerance = 1.0                     # seconds the topics' header stamps may disagree by (vs recording time)

[features."observation.state"]              # one feature may concatenate several sources, in order
sources = [
  { topic = "/arm/joint_states",  field = "position", names = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"] },
  { topic = "/hand/joint_states", field = "position" },
]
sync = "hold"        # hold (latest at or before the tick) | nearest | interp (numeric only)
max_age = 0.1        # seconds; an older sample is not used, and a gap inside an episode fails it
stamp = "header"     # header (message header stamp) | log (recording time)

[features."observation.images.wrist"]
sources = [{ topic = "/wrist/image_raw/compressed" }]   # Image (rgb8, bgr8, mono8, yuv422, 16UC1 depth, ...) or CompressedImage (jpeg, png)
resize = [128, 128]                                     # height, width

[features."observation.tactile.force"]
sources = [{ topic = "/hand/tactile", field = "data" }]
shape = [5, 3]                                          # reshape the concatenated values

[features."action"]
sources = [{ topic = "/arm/command", field = "data" }]
'''


@dataclass(frozen=True)
class Source:
    topic: str
    field: str | None = None
    names: tuple[str, ...] | None = None


@dataclass(frozen=True)
class FeatureMapping:
    name: str
    sources: tuple[Source, ...]
    sync: str = "hold"
    max_age: float = 0.1
    stamp: str = "header"
    resize: tuple[int, int] | None = None
    shape: tuple[int, ...] | None = None


@dataclass(frozen=True)
class ImportMapping:
    fps: float
    task: str
    features: tuple[FeatureMapping, ...]
    text: str = field(default="", compare=False)
    clock_tolerance: float = 1.0  # seconds the topics' header clocks may disagree by (see importers.clocks)

    @property
    def topics(self) -> set[str]:
        return {s.topic for f in self.features for s in f.sources}


def load_mapping(path: Path, *, fps: float | None = None, task: str | None = None) -> ImportMapping:
    """Parse and check a mapping file; every problem names the file and the key."""
    try:
        text = Path(path).read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except FileNotFoundError:
        raise UsageError(f"{path}: mapping file not found; `flywheel import --example-mapping` prints one") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise UsageError(f"{path}: invalid TOML ({error})") from None
    where = str(path)
    if fps is not None and not fps > 0:
        raise UsageError(f"--fps {fps:g}: the dataset's frame rate must be a positive number")
    if task is not None and not task.strip():
        raise UsageError(f"--task {task!r}: give the instruction every imported frame carries")
    rate = fps if fps is not None else data.get("fps")
    if not isinstance(rate, (int, float)) or isinstance(rate, bool) or rate <= 0:
        raise UsageError(f"{where}: 'fps' must be a positive number (or pass --fps)")
    features = data.get("features")
    if not isinstance(features, dict) or not features:
        raise UsageError(f"{where}: no [features.\"NAME\"] tables; `flywheel import --example-mapping` shows the form")
    unknown = sorted(set(data) - {"fps", "task", "features", "clock_tolerance"})
    if unknown:
        raise UsageError(f"{where}: unknown key {unknown[0]!r}; known: fps, task, features, clock_tolerance")
    tolerance = data.get("clock_tolerance", 1.0)
    if not isinstance(tolerance, (int, float)) or isinstance(tolerance, bool) or not tolerance > 0:
        raise UsageError(f"{where}: 'clock_tolerance' must be a positive number of seconds")
    parsed = tuple(_feature(where, name, spec) for name, spec in features.items())
    instruction = task if task is not None else data.get("task")
    if not isinstance(instruction, str) or not instruction.strip():
        raise UsageError(f"{where}: 'task' must be the instruction every imported frame carries, e.g. "
                         "task = \"pick up the cube\" (or pass --task)")
    return ImportMapping(fps=float(rate), task=instruction, features=parsed, text=text,
                         clock_tolerance=float(tolerance))


def _feature(where: str, name: str, spec: Any) -> FeatureMapping:
    at = f"{where}: features.{name!r}"
    if not isinstance(spec, dict):
        raise UsageError(f"{at} must be a table")
    unknown = sorted(set(spec) - {"sources", "sync", "max_age", "stamp", "resize", "shape"})
    if unknown:
        raise UsageError(f"{at}: unknown key {unknown[0]!r}; known: sources, sync, max_age, stamp, resize, shape")
    sources = spec.get("sources")
    if not isinstance(sources, list) or not sources:
        raise UsageError(f"{at}: 'sources' must be a non-empty list of {{ topic = ..., field = ... }}")
    parsed = []
    for number, source in enumerate(sources):
        if not isinstance(source, dict) or not isinstance(source.get("topic"), str) or not source["topic"]:
            raise UsageError(f"{at}: sources[{number}] needs a 'topic'")
        bad = sorted(set(source) - {"topic", "field", "names"})
        if bad:
            raise UsageError(f"{at}: sources[{number}] has unknown key {bad[0]!r}; known: topic, field, names")
        names = source.get("names")
        if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
            raise UsageError(f"{at}: sources[{number}].names must be a list of joint names")
        parsed.append(Source(source["topic"], source.get("field"), tuple(names) if names is not None else None))
    sync = spec.get("sync", "hold")
    if sync not in SYNC_MODES:
        raise UsageError(f"{at}: sync {sync!r} is not one of {', '.join(SYNC_MODES)}")
    stamp = spec.get("stamp", "header")
    if stamp not in STAMPS:
        raise UsageError(f"{at}: stamp {stamp!r} is not one of {', '.join(STAMPS)}")
    max_age = spec.get("max_age", 0.1)
    if not isinstance(max_age, (int, float)) or max_age <= 0:
        raise UsageError(f"{at}: max_age must be a positive number of seconds")
    return FeatureMapping(name=name, sources=tuple(parsed), sync=sync, max_age=float(max_age), stamp=stamp,
                          resize=_ints(at, "resize", spec.get("resize"), 2), shape=_ints(at, "shape", spec.get("shape")))


def _ints(at: str, key: str, value: Any, length: int | None = None) -> tuple[int, ...] | None:
    if value is None:
        return None
    if (not isinstance(value, list) or not value or not all(isinstance(v, int) and v > 0 for v in value)
            or (length is not None and len(value) != length)):
        size = f"{length} " if length else ""
        raise UsageError(f"{at}: {key} must be a list of {size}positive integers")
    return tuple(value)
