"""MCAP files cut off before their summary was written (the recorder was killed, the disk filled up).

Such a file has no summary or message index, so mcap's seeking reader refuses it. Its records up to the
cut are intact, though: this reads them front to back with mcap's own stream reader (chunk CRCs checked)
and stops at the first record that is incomplete or corrupt, as `mcap recover` does. What the cut
record held is lost; everything before it is read exactly.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flywheel.errors import InvalidDatasetError

MAGIC = b"\x89MCAP0\r\n"


class CutRecordingError(InvalidDatasetError):
    """An MCAP file whose summary cannot be read: complete without one, or readable up to its cut."""


@dataclass
class Cut:
    """Where reading stopped: bytes read up to the last complete record, of the file's size."""

    readable_bytes: int
    size: int
    messages: int
    reason: str

    def describe(self) -> str:
        return (f"cut off at byte {self.readable_bytes} of {self.size} ({self.reason}); "
                f"{self.messages} complete message(s) before the cut")


def starts_like_mcap(path: Path) -> bool:
    with open(path, "rb") as stream:
        return stream.read(len(MAGIC)) == MAGIC


class CutMcapRecording:
    """The complete records of an MCAP file without a readable summary, as a `Recording` (file order, which is
    log-time order for recorders; sorted in memory when it is not). `cut` says where a cut file ends."""

    def __init__(self, path: Path, decoder_factories: list) -> None:
        self.path = Path(path)
        self._factories = decoder_factories
        self._schemas: dict[int, Any] = {}
        self._channels: dict[int, Any] = {}
        self._counts: dict[int, int] = {}
        from mcap.records import Channel, Message, Schema

        self._in_time_order, last_ns, readable, reason, record = True, None, len(MAGIC), None, Ellipsis
        self._complete = 0  # records before the cut: a second pass reads exactly these, never the cut one
        try:
            for record, readable in _complete_records(self.path):
                if record is None:
                    break
                self._complete += 1
                if isinstance(record, Schema):
                    self._schemas[record.id] = record
                elif isinstance(record, Channel):
                    self._channels[record.id] = record
                elif isinstance(record, Message):
                    self._counts[record.channel_id] = self._counts.get(record.channel_id, 0) + 1
                    self._in_time_order &= last_ns is None or record.log_time >= last_ns
                    last_ns = record.log_time
        except Exception as error:  # noqa: BLE001 - any reader failure is where the complete records end
            reason = (f"{type(error).__name__}: {error}" if str(error) else type(error).__name__)[:100]
        else:  # no error: the data section's end was reached, or the file ended between records
            reason = reason if record is None else "the file ends without its data section's end record"
        # None: every record is there (an MCAP file may leave out its summary and index)
        self.cut = None if reason is None else Cut(readable_bytes=readable, size=self.path.stat().st_size,
                                                   messages=sum(self._counts.values()), reason=reason)

    def close(self) -> None:
        pass

    def topics(self) -> dict[str, Any]:
        from flywheel.importers.readers import TopicSummary

        return {c.topic: TopicSummary(c.topic, self._schemas[c.schema_id].name if c.schema_id in self._schemas else "",
                                      self._counts.get(c.id, 0))
                for c in self._channels.values()}

    def times(self, topics: Collection[str] = ()) -> Iterator[tuple[str, int]]:
        for channel, message in self._messages(topics):
            yield channel.topic, message.log_time

    def messages(self, topics: Collection[str] = ()) -> Iterator[Any]:
        from flywheel.importers.readers import BagMessage

        decoders: dict[int, tuple[str, Callable[[bytes], Any]]] = {}
        for channel, message in self._messages(topics):
            if channel.id not in decoders:
                schema = self._schemas.get(channel.schema_id) if channel.schema_id else None
                decoders[channel.id] = channel_decoder(self.path, channel, schema, self._factories)
            msgtype, decode = decoders[channel.id]
            yield BagMessage(channel.topic, msgtype, message.log_time, decode(message.data))

    def _messages(self, topics: Collection[str]) -> Iterator[tuple[Any, Any]]:
        from mcap.records import Message

        wanted = {i for i, c in self._channels.items() if not topics or c.topic in topics}
        found = ((self._channels[record.channel_id], record)
                 for record, _ in itertools.islice(_complete_records(self.path), self._complete)
                 if isinstance(record, Message) and record.channel_id in wanted)
        yield from found if self._in_time_order else sorted(found, key=lambda pair: pair[1].log_time)



def _complete_records(path: Path) -> Iterator[tuple[Any, int]]:
    """(record, bytes read so far) front to back, chunks opened and their CRCs checked; (None, _) at the data
    section's end, as a complete file has it; the cut record of a cut one raises."""
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as stream:
        for record in StreamReader(stream, skip_magic=False, validate_crcs=True).records:
            if isinstance(record, (DataEnd, Footer)):
                yield None, stream.tell()  # the file's end, as written: nothing was cut
                return
            yield record, stream.tell()


def channel_decoder(path: Path, channel, schema, factories: list) -> tuple[str, Callable[[bytes], Any]]:
    """(type name, decode) for an MCAP channel: the first of `factories` that reads its encoding."""
    for factory in factories:
        decoder = factory.decoder_for(channel.message_encoding, schema)
        if decoder is not None:
            return (schema.name if schema else ""), decoder
    raise InvalidDatasetError(f"{path}: topic {channel.topic} has message encoding {channel.message_encoding!r}, "
                              "which no decoder here reads")
