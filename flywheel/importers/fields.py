"""`flywheel bag fields`: what a mapping can name in each topic, read from the topic's first messages.

A mapping names a topic and a field path (`wrench.force`, `fingers.force`); writing one means knowing the
message layout, which `ros2 topic echo --once` would show on the robot but not from a file on a laptop.
Each topic's first message gives its numeric field paths with how many values each holds; JointState
topics are read a little longer, because two drivers publishing on one topic show up as two name lists.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError
from flywheel.importers.extract import JOINT_FIELDS, field_names, is_image_type, message_kind, numbers_at
from flywheel.importers.message_definitions import MessageDefinitions
from flywheel.importers.readers import open_recording
from flywheel.importers.video_packets import VIDEO_PACKET_TYPES, stream_format

SHOWN_VALUES = 4  # of each field's values, the first few: enough to recognise a signal
JOINT_MESSAGES = 50  # JointStates read per topic for their name lists (two drivers alternate within a few)
SKIPPED = ("header",)  # stamps and frame ids: the importer aligns on them, a mapping never names them


@dataclass(frozen=True)
class FieldInfo:
    """One numeric field path, how many values the first message holds there, and the first few of them."""

    path: str
    count: int
    first: tuple[float, ...]

    def to_json(self) -> dict[str, Any]:
        return {"field": self.path, "count": self.count, "first": list(self.first)}


@dataclass(frozen=True)
class JointList:
    """The joints of one JointState publisher (a topic two drivers share has two), and its fields."""

    names: tuple[str, ...]
    fields: tuple[FieldInfo, ...]  # position, velocity, effort (drivers often leave the last two empty)


@dataclass
class TopicFields:
    """What a mapping can take from one topic."""

    topic: str
    msgtype: str
    fields: list[FieldInfo] = field(default_factory=list)
    joints: list[JointList] = field(default_factory=list)  # JointState publishers, in order of appearance
    image: str | None = None  # "HxW encoding" (or the compressed format) for image topics
    text: bool = False  # std_msgs/String: a task or marker topic
    defined: bool = True  # False: a custom type the recording does not define (give --msg), not read

    def to_json(self) -> dict[str, Any]:
        return {"topic": self.topic, "type": self.msgtype, "defined": self.defined, "image": self.image, "text": self.text,
                "joints": [{"names": list(j.names), "fields": [f.to_json() for f in j.fields]} for j in self.joints],
                "fields": [f.to_json() for f in self.fields]}


def topic_fields(path: Path, topics: Collection[str] = (), *,
                 definitions: MessageDefinitions | None = None) -> list[TopicFields]:
    """The fields of each topic (of `topics`, if given) of one recording, from its first messages."""
    recording = open_recording(path, recover=True, definitions=definitions)
    try:
        known = recording.topics()
        unknown = sorted(set(topics) - known.keys())
        if unknown:
            raise InvalidDatasetError(f"{path}: topic {unknown[0]!r} is not in the recording "
                                      f"(it has {', '.join(sorted(known))})")
        wanted = [name for name in sorted(known) if not topics or name in topics]
        found = {name: TopicFields(name, known[name].msgtype, defined=known[name].defined) for name in wanted}
        readable = {name: info for name, info in found.items() if info.defined}
        for message in _first_messages(recording, readable) if readable else ():
            _describe(found[message.topic], message.message, message.msgtype)
        return list(found.values())
    finally:
        recording.close()


def _first_messages(recording, found: dict[str, TopicFields]) -> Iterator[Any]:
    """Messages until every topic has given one and every JointState topic `JOINT_MESSAGES`."""
    needed = {name: JOINT_MESSAGES if message_kind(info.msgtype) == "sensor_msgs/JointState" else 1
              for name, info in found.items()}
    for message in recording.messages(list(found)):
        left = needed.get(message.topic, 0)
        if left:
            needed[message.topic] = left - 1
            yield message
            if not any(needed.values()):
                return


def _describe(info: TopicFields, message: Any, msgtype: str) -> None:
    kind = message_kind(msgtype)
    if kind == "sensor_msgs/JointState":
        names = tuple(str(name) for name in message.name)
        if all(joints.names != names for joints in info.joints):
            info.joints.append(JointList(names, tuple(_field(name, getattr(message, name)) for name in JOINT_FIELDS)))
    elif is_image_type(msgtype):
        if message_kind(msgtype) in VIDEO_PACKET_TYPES:
            info.image = f"video stream {stream_format(message)}"
        else:
            info.image = (f"{message.height}x{message.width} {message.encoding}" if hasattr(message, "encoding")
                          else f"compressed {message.format}")
    elif kind == "std_msgs/String":
        info.text = True
    else:
        info.fields = list(_numeric_paths(message, message, (), msgtype=msgtype))


def _numeric_paths(message: Any, value: Any, prefix: tuple[str, ...], *, msgtype: str) -> Iterator[FieldInfo]:
    """The outermost paths under `value` (a part of `message`) that read as numbers, in field order (an
    x/y/z vector whole); through an array of messages, as the importer reads them: from every element."""
    for name in field_names(value):
        if not prefix and name in SKIPPED:
            continue
        path = (*prefix, name)
        dotted = ".".join(path)
        try:
            numbers = numbers_at(message, path, msgtype=msgtype, field=dotted, where="")
        except InvalidDatasetError:
            child = value[name] if isinstance(value, dict) else getattr(value, name)
            if isinstance(child, (list, tuple)):  # an array of messages: its elements' fields
                child = child[0] if child else None
            if child is not None and field_names(child):
                yield from _numeric_paths(message, child, path, msgtype=msgtype)
            continue
        if len(numbers):  # an empty array (a layout's `dim`) gives a mapping nothing
            yield _field(dotted, numbers)


def _field(path: str, values: Any) -> FieldInfo:
    flat = np.asarray(values, dtype=np.float64).reshape(-1)
    return FieldInfo(path, int(flat.size), tuple(float(v) for v in flat[:SHOWN_VALUES]))
