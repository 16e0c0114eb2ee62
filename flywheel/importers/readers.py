"""Recordings behind one small interface, each decoded by its real library (rosbags, mcap).

A `Recording` lists its topics and streams `BagMessage`s in log-time order; `open_recording` picks
the reader from a registry by what the path is.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple, Protocol

from flywheel.errors import InvalidDatasetError
from flywheel.importers.message_definitions import MessageDefinitions, typestore_with
from flywheel.importers.mcap_index import IndexedMcap, time_ordered_chunks
from flywheel.importers.mcap_recover import Cut, CutMcapRecording, CutRecordingError, channel_decoder, starts_like_mcap


class BagMessage(NamedTuple):
    """One decoded message: topic, type name, recording (log) time in ns and the message object."""

    topic: str
    msgtype: str
    log_ns: int
    message: Any


@dataclass(frozen=True)
class TopicSummary:
    topic: str
    msgtype: str
    count: int
    defined: bool = True  # False: the recording has no definition of its type, and it is no standard one


class Recording(Protocol):
    path: Path
    cut: Cut | None  # where a file its recorder never closed ends (None: the file is whole)

    def topics(self) -> dict[str, TopicSummary]: ...

    def close(self) -> None: ...

    def times(self, topics: Collection[str] = ()) -> Iterator[tuple[str, int]]: ...

    def messages(self, topics: Collection[str] = ()) -> Iterator[BagMessage]: ...


def _fail(path: Path, error: BaseException, what: str = "unreadable recording") -> InvalidDatasetError:
    text = str(error).strip().splitlines()
    return InvalidDatasetError(f"{path}: {what} ({text[0] if text else type(error).__name__})")


class RosbagsRecording:
    """A ROS 1 `.bag` file or a ROS 2 bag folder (sqlite3 or mcap storage), through rosbags' AnyReader."""

    cut = None  # rosbags reads only whole bags (a cut one is refused, naming the reindex that restores it)

    def __init__(self, path: Path, *, definitions: MessageDefinitions | None = None) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores

        self.path, self._given = path, bool(definitions)
        # rosbags falls back to these types only for a bag that embeds no definitions (ROS 2 before Iron)
        store = typestore_with(Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE, definitions or {})
        try:
            self._reader = AnyReader([path], default_typestore=store)
            self._reader.open()
        except Exception as error:  # noqa: BLE001 - every reader failure means the same to the user
            if path.suffix == ".bag" and "index" in str(error).lower():
                raise _fail(path, error, "unreadable ROS 1 bag; if rosbag record was stopped before closing it, "
                                         f"`rosbag reindex {path}` restores its index") from None
            raise _fail(path, error) from None

    def close(self) -> None:
        self._reader.close()

    def topics(self) -> dict[str, TopicSummary]:
        known = self._reader.typestore.fielddefs
        return {c.topic: TopicSummary(c.topic, c.msgtype, sum(x.msgcount for x in self._reader.connections
                                                              if x.topic == c.topic), c.msgtype in known)
                for c in self._reader.connections}

    def _connections(self, topics: Collection[str]):
        return [c for c in self._reader.connections if not topics or c.topic in topics]

    def times(self, topics: Collection[str] = ()) -> Iterator[tuple[str, int]]:
        try:
            for connection, timestamp, _ in self._reader.messages(connections=self._connections(topics)):
                yield connection.topic, timestamp
        except Exception as error:  # noqa: BLE001
            raise _fail(self.path, error) from None

    def messages(self, topics: Collection[str] = ()) -> Iterator[BagMessage]:
        connections = self._connections(topics)
        self._check_defined(connections)
        try:
            for connection, timestamp, raw in self._reader.messages(connections=connections):
                yield BagMessage(connection.topic, connection.msgtype, timestamp,
                                 self._reader.deserialize(raw, connection.msgtype))
        except InvalidDatasetError:
            raise
        except Exception as error:  # noqa: BLE001
            raise _fail(self.path, error) from None

    def _check_defined(self, connections) -> None:
        known = self._reader.typestore.fielddefs
        for connection in connections:
            if connection.msgtype not in known:
                given = " (not among the --msg definitions given)" if self._given else ""
                raise InvalidDatasetError(
                    f"{self.path}: topic {connection.topic}: message type {connection.msgtype} is not defined in the "
                    f"recording (ROS 2 bags before Iron store no definitions) nor a standard type{given}; give its "
                    "package's msg folder with --msg PATH")


class McapRecording:
    """An MCAP file, decoding ROS 2 (CDR), ROS 1 and JSON messages with mcap's decoders.

    Messages are read through the file's message indexes where its chunks allow (`mcap_index`), else with
    mcap's reader; both give the same messages in the same order.
    """

    cut = None  # a file without a readable summary is read by `CutMcapRecording` instead

    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader

        self.path = path
        try:
            self._stream = open(path, "rb")
            self._factories = mcap_decoder_factories()
            self._reader = make_reader(self._stream, decoder_factories=self._factories)
            self._summary = self._reader.get_summary()
        except Exception as error:  # noqa: BLE001
            self._stream.close()
            if starts_like_mcap(path):
                raise _cut(path) from None
            raise _fail(path, error) from None
        if self._summary is None:
            self._stream.close()
            raise _cut(path)
        chunks = time_ordered_chunks(self._summary)
        self._indexed = IndexedMcap(self._stream, path, chunks) if chunks is not None else None  # None: mcap's reader

    def close(self) -> None:
        self._stream.close()

    def topics(self) -> dict[str, TopicSummary]:
        counts = self._summary.statistics.channel_message_counts if self._summary.statistics else {}
        return {c.topic: TopicSummary(c.topic, self._summary.schemas[c.schema_id].name if c.schema_id else "",
                                      counts.get(c.id, 0))
                for c in self._summary.channels.values()}

    def times(self, topics: Collection[str] = ()) -> Iterator[tuple[str, int]]:
        try:
            if self._indexed is not None:
                channels = self._summary.channels
                for channel_id, log_time in self._indexed.times(self._channel_ids(topics)):
                    yield channels[channel_id].topic, log_time
                return
            for _, channel, message in self._reader.iter_messages(topics=list(topics) or None, log_time_order=True):
                yield channel.topic, message.log_time
        except InvalidDatasetError:
            raise
        except Exception as error:  # noqa: BLE001
            raise _fail(self.path, error) from None

    def messages(self, topics: Collection[str] = ()) -> Iterator[BagMessage]:
        try:
            if self._indexed is not None:
                yield from self._indexed_messages(topics)
                return
            for schema, channel, message, decoded in self._reader.iter_decoded_messages(
                    topics=list(topics) or None, log_time_order=True):
                yield BagMessage(channel.topic, schema.name if schema else "", message.log_time, decoded)
        except InvalidDatasetError:
            raise
        except Exception as error:  # noqa: BLE001
            raise _fail(self.path, error) from None

    def _indexed_messages(self, topics: Collection[str]) -> Iterator[BagMessage]:
        """The messages read through the file's message indexes (see mcap_index), decoded as mcap's reader does."""
        readers: dict[int, tuple[str, str, Callable[[bytes], Any]]] = {}  # channel -> topic, type, decoder
        for channel_id, log_time, data in self._indexed.records(self._channel_ids(topics)):
            reader = readers.get(channel_id)
            if reader is None:
                reader = readers[channel_id] = self._channel_reader(channel_id)
            yield BagMessage(reader[0], reader[1], log_time, reader[2](data))

    def _channel_ids(self, topics: Collection[str]) -> set[int]:
        return {i for i, c in self._summary.channels.items() if not topics or c.topic in topics}

    def _channel_reader(self, channel_id: int) -> tuple[str, str, Callable[[bytes], Any]]:
        channel = self._summary.channels[channel_id]
        schema = self._summary.schemas.get(channel.schema_id) if channel.schema_id else None
        return (channel.topic, *channel_decoder(self.path, channel, schema, self._factories))


def _cut(path: Path) -> CutRecordingError:
    return CutRecordingError(f"{path}: MCAP summary unreadable")  # `_open_mcap` reads such a file front to back


def mcap_decoder_factories() -> list:
    """rosbags' CDR deserialiser first (it reads primitive arrays as numpy arrays, where mcap_ros2 unpacks them
    number by number: a 1 800-float taxel message took 0.33 ms against 6 us), mcap_ros2 for what rosbags does not
    parse (IDL schemas), then JSON and ROS 1."""
    return [RosbagsDecoderFactory("cdr"), _ros2_factory(), JsonDecoderFactory(), RosbagsDecoderFactory("ros1")]


def _ros2_factory():
    from mcap_ros2.decoder import DecoderFactory

    return DecoderFactory()


class JsonDecoderFactory:
    """Decodes JSON-encoded MCAP channels into attribute-accessible objects."""

    def decoder_for(self, message_encoding: str, schema) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data, object_hook=lambda d: SimpleNamespace(**d))


class RosbagsDecoderFactory:
    """Decodes ROS 2 (CDR) or ROS 1 MCAP channels with rosbags, from the message definitions the file embeds
    (the channel's type first, then each type it uses, as `ros2msg` and `ros1msg` schemas hold them): the
    same decoder, and so the same message objects, as bags read through rosbags get."""

    SEPARATOR = "=" * 80 + "\n"
    SCHEMA_ENCODINGS = {"cdr": "ros2msg", "ros1": "ros1msg"}

    def __init__(self, message_encoding: str) -> None:
        self.message_encoding = message_encoding

    def decoder_for(self, message_encoding: str, schema) -> Callable[[bytes], Any] | None:
        if (message_encoding != self.message_encoding or schema is None or not schema.data.strip()
                or schema.encoding != self.SCHEMA_ENCODINGS[message_encoding]):
            return None  # an empty definition would read every message as one without fields
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.EMPTY)  # one per channel: two files may define a type differently
        name = _ros2_name(schema.name)
        text = schema.data.decode()
        try:
            types = dict(get_types_from_msg(text.split(self.SEPARATOR)[0], name))
            for part in text.split(self.SEPARATOR)[1:]:
                header, _, body = part.partition("\n")
                types.update(get_types_from_msg(body, _ros2_name(header.removeprefix("MSG: ").strip())))
            store.register(types)
        except Exception:  # noqa: BLE001 - a definition rosbags does not parse: the next factory's turn
            if message_encoding == "cdr":
                return None
            raise
        if message_encoding == "ros1":
            return lambda data: store.deserialize_ros1(data, name)
        return _falling_back(lambda data: store.deserialize_cdr(data, name), schema)


def _falling_back(decode: Callable[[bytes], Any], schema) -> Callable[[bytes], Any]:
    """`decode`, until a message it cannot read: from then on mcap_ros2's decoder for the channel (rosbags parses
    definitions leniently, so what it got wrong shows only when a message is read); mcap_ros2's error, if it
    fails too, is the one raised."""
    fallback: list[Callable[[bytes], Any]] = []

    def read(data: bytes) -> Any:
        if not fallback:
            try:
                return decode(data)
            except Exception:  # noqa: BLE001 - whatever rosbags raised, mcap_ros2 gets its turn
                fallback.append(_ros2_factory().decoder_for("cdr", schema))
        return fallback[0](data)

    return read


def _ros2_name(name: str) -> str:
    """`pkg/Type` (ROS 1 naming) as rosbags' `pkg/msg/Type`."""
    return name if "/msg/" in name else name.replace("/", "/msg/", 1)


def _open_mcap(path: Path) -> Recording:
    """The file through its summary and indexes, or, where it has no readable summary, front to back."""
    try:
        return McapRecording(path)
    except CutRecordingError:
        return CutMcapRecording(path, mcap_decoder_factories())


# each reader is given the user's message definitions; MCAP files embed their schemas, so it needs none
READERS: list[tuple[Callable[[Path], bool], Callable[[Path, MessageDefinitions | None], Recording]]] = [
    (lambda p: p.is_file() and p.suffix == ".bag", lambda p, d: RosbagsRecording(p, definitions=d)),
    (lambda p: p.is_dir() and (p / "metadata.yaml").is_file(), lambda p, d: RosbagsRecording(p, definitions=d)),
    (lambda p: p.is_file() and p.suffix == ".mcap", lambda p, d: _open_mcap(p)),
]


def open_recording(path: Path, *, recover: bool = False, definitions: MessageDefinitions | None = None) -> Recording:
    """The reader for a `.bag` file, a ROS 2 bag folder or an `.mcap` file; with `recover`, an MCAP file cut
    off before its summary is read up to the cut (the reader's `cut` says where), else refused. `definitions`
    (from .msg files) are the types a bag that embeds none is decoded with, beside the standard ones."""
    path = Path(path)
    if not path.exists():
        raise InvalidDatasetError(f"{path}: no such file or folder")
    for accepts, factory in READERS:
        if accepts(path):
            recording = factory(path, definitions)
            if recording.cut is not None and not recover:
                recording.close()
                raise CutRecordingError(f"{path}: MCAP file {recording.cut.describe()}: the recorder stopped "
                                        "before closing it? `flywheel bag info` lists what is readable, "
                                        "`flywheel import --recover` imports the complete messages")
            return recording
    if path.name.endswith(".bag.active"):
        raise InvalidDatasetError(f"{path}: an unfinished ROS 1 bag (rosbag record was stopped before closing it); "
                                  f"run `rosbag reindex {path}`, rename it to .bag and import that")
    raise InvalidDatasetError(f"{path}: not a ROS 1 bag (.bag), ROS 2 bag folder (with metadata.yaml) or MCAP file (.mcap)")


def expand_paths(patterns: list[str]) -> list[Path]:
    """Files, folders (their recordings) and globs, in sorted order."""
    import glob

    found: list[Path] = []
    for pattern in patterns:
        matches = [Path(p) for p in sorted(glob.glob(pattern))] or [Path(pattern)]
        if glob.has_magic(pattern) and not matches[0].exists():  # the shell passed it on unexpanded
            raise InvalidDatasetError(f"{pattern}: matches no file or folder")
        for match in matches:
            if match.is_dir() and not (match / "metadata.yaml").is_file():
                inner = sorted([*match.glob("*.bag"), *match.glob("*.mcap"),
                                *(d for d in match.iterdir() if (d / "metadata.yaml").is_file())])
                if not inner and any(match.glob("*.db3")):
                    raise InvalidDatasetError(f"{match}: a ROS 2 bag folder without its metadata.yaml (its recorder "
                                              f"stopped before writing it?); run `ros2 bag reindex {match}` to "
                                              "restore it, then import again")
                if not inner:
                    raise InvalidDatasetError(f"{match}: folder holds no .bag, .mcap or ROS 2 bag folder")
                found.extend(inner)
            else:
                found.append(match)
    return found
