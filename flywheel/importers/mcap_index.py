"""Chosen topics of an indexed MCAP file, read through its message indexes in log-time order.

mcap's own reader parses every record of every chunk it opens and orders messages through a heap of
Python objects; for the numeric topics of a recording that is mostly camera bytes, that is most of the
import's time. The message index after each chunk says where each channel's messages lie, so only
those are read (or, in a compressed chunk, sliced from the decompressed records). When chunks do not
overlap in time, sorting each chunk's wanted messages gives exactly mcap's order: log time, then
chunk offset, then position in the chunk. Files this does not fit are read with mcap's reader.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Collection, Iterator
from flywheel.errors import InvalidDatasetError

_OPCODE_MESSAGE, _OPCODE_CHUNK, _OPCODE_MESSAGE_INDEX = 0x05, 0x06, 0x07
_PREFIX = 9  # every record starts with its opcode (1 byte) and the length of what follows (8)
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, entries' byte length
_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start, end, uncompressed size, crc, compression length
_SMALL_READ = 512  # most numeric messages fit in one read of this size
_COMPRESSIONS = ("", "zstd", "lz4")


def time_ordered_chunks(summary) -> list | None:
    """The chunk indexes in log-time order when each chunk can be read alone, else None.

    Each chunk must index its messages and use a known compression, and no two chunks may overlap in
    time (touching is fine when the earlier one also comes first in the file, as mcap breaks ties so).
    """
    chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
    if not chunks or any(not c.message_index_offsets or c.compression not in _COMPRESSIONS for c in chunks):
        return None
    for earlier, later in zip(chunks, chunks[1:]):
        if earlier.message_end_time > later.message_start_time or (
                earlier.message_end_time == later.message_start_time
                and earlier.chunk_start_offset > later.chunk_start_offset):
            return None
    return chunks


class IndexedMcap:
    """Reads the messages of chosen channels of one MCAP file by its chunk and message indexes."""

    def __init__(self, stream, path, chunks: list) -> None:
        self._fd, self._path, self._chunks = stream.fileno(), path, chunks

    def times(self, channels: Collection[int]) -> Iterator[tuple[int, int]]:
        """(channel id, log time) of every message on `channels`, in log-time order, from the indexes alone."""
        for chunk in self._chunks:
            for log_time, _, channel in self._entries(chunk, channels):
                yield channel, log_time

    def records(self, channels: Collection[int]) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time, serialised message) of every message on `channels`, in log-time order."""
        for chunk in self._chunks:
            entries = self._entries(chunk, channels)
            if not entries:
                continue
            records_start, records = self._records_of(chunk)
            for log_time, offset, channel in entries:
                if records is None:
                    yield channel, log_time, self._message_from_file(records_start + offset, channel)
                else:
                    yield channel, log_time, self._message_in(records, offset, channel, chunk)

    def _entries(self, chunk, channels: Collection[int]) -> list[tuple[int, int, int]]:
        """(log time, offset in the chunk's records, channel) of the chunk's messages on `channels`, sorted."""
        wanted = [(channel, at) for channel, at in chunk.message_index_offsets.items() if channel in channels]
        if not wanted:
            return []
        start = chunk.chunk_start_offset + chunk.chunk_length
        block = self._read(start, chunk.message_index_length)
        entries: list[tuple[int, int, int]] = []
        for channel, at in wanted:
            at -= start
            if not 0 <= at <= len(block) - _INDEX_HEAD.size:
                raise self._corrupt(start + at, "message index", "the chunk index points outside the chunk's indexes")
            opcode, _, indexed_channel, length = _INDEX_HEAD.unpack_from(block, at)
            if opcode != _OPCODE_MESSAGE_INDEX or indexed_channel != channel or at + _INDEX_HEAD.size + length > len(block):
                raise self._corrupt(start + at, "message index")
            values = struct.unpack_from(f"<{length // 8}Q", block, at + _INDEX_HEAD.size)
            entries.extend(zip(values[::2], values[1::2], [channel] * (length // 16)))
        entries.sort()
        return entries

    def _records_of(self, chunk) -> tuple[int, bytes | None]:
        """Where an uncompressed chunk's records start in the file; or a compressed chunk's records."""
        head = self._read(chunk.chunk_start_offset, _CHUNK_HEAD.size)
        opcode, *_, uncompressed_size, _, name_length = _CHUNK_HEAD.unpack(head)
        if opcode != _OPCODE_CHUNK:
            raise self._corrupt(chunk.chunk_start_offset, "chunk")
        records_start = chunk.chunk_start_offset + _CHUNK_HEAD.size + name_length + 8  # past the records' length
        if not chunk.compression:
            return records_start, None
        data = self._read(records_start, chunk.chunk_start_offset + chunk.chunk_length - records_start)
        return records_start, _decompress(chunk.compression, data, uncompressed_size)

    def _message_from_file(self, at: int, channel: int) -> bytes:
        head = self._read(at, _SMALL_READ, exact=False)
        length = self._check_message(head, 0, channel, at)
        if _PREFIX + length > len(head):
            head = self._read(at, _PREFIX + length)
        return head[_MESSAGE_HEAD.size:_PREFIX + length]

    def _message_in(self, records: bytes, offset: int, channel: int, chunk) -> bytes:
        length = self._check_message(records, offset, channel, chunk.chunk_start_offset)
        if offset + _PREFIX + length > len(records):
            raise self._corrupt(chunk.chunk_start_offset, "chunk", "a message runs past its end")
        return records[offset + _MESSAGE_HEAD.size:offset + _PREFIX + length]

    def _check_message(self, buffer, offset: int, channel: int, where: int) -> int:
        if len(buffer) - offset < _MESSAGE_HEAD.size:
            raise self._corrupt(where, "message", "cut short")
        opcode, length, found, *_ = _MESSAGE_HEAD.unpack_from(buffer, offset)
        if opcode != _OPCODE_MESSAGE or found != channel or length < _MESSAGE_HEAD.size - _PREFIX:
            raise self._corrupt(where, "message", "its index points at something else")
        return length

    def _read(self, at: int, size: int, *, exact: bool = True) -> bytes:
        data = os.pread(self._fd, size, at)
        if exact and len(data) != size:
            raise self._corrupt(at, "file", f"it ends {size - len(data)} bytes early")
        return data

    def _corrupt(self, at: int, what: str, why: str = "") -> InvalidDatasetError:
        return InvalidDatasetError(f"{self._path}: corrupt MCAP {what} at byte {at}{f' ({why})' if why else ''}; "
                                   f"re-record, or run `mcap recover`")


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(data, max_output_size=size)
    import lz4.frame

    return lz4.frame.decompress(data)

