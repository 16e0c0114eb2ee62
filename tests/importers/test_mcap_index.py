"""Reading MCAP files through their message indexes gives exactly what mcap's own reader gives."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flywheel.errors import InvalidDatasetError
from flywheel.importers.readers import JsonDecoderFactory, McapRecording

TOPICS = ("/camera", "/joints", "/marker")


def write_json_mcap(path: Path, messages, *, chunk_size: int, compression: str, message_index: bool = True) -> Path:
    """`messages` as (topic, log time, payload size) in stored order, JSON-encoded, through mcap's writer."""
    from mcap.writer import CompressionType, IndexType, Writer

    indexes = IndexType.ALL if message_index else IndexType.ALL & ~IndexType.MESSAGE
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType[compression.upper()],
                        index_types=indexes)
        writer.start()
        schema = writer.register_schema("Sample", "jsonschema", b"{}")
        channels = {t: writer.register_channel(t, "json", schema) for t in TOPICS}
        for number, (topic, log_time, size) in enumerate(messages):
            data = json.dumps({"number": number, "padding": "x" * size}).encode()
            writer.add_message(channels[topic], log_time=log_time, data=data, publish_time=log_time)
        writer.finish()
    return path


def through_mcap_reader(path: Path, topics) -> list[tuple[str, int, int]]:
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[JsonDecoderFactory()])
        return [(channel.topic, message.log_time, decoded.number)
                for _, channel, message, decoded in reader.iter_decoded_messages(topics=topics, log_time_order=True)]


messages = st.lists(st.tuples(st.sampled_from(TOPICS), st.integers(0, 40), st.sampled_from([0, 30, 700, 5000])),
                    min_size=1, max_size=60)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages=messages, stored_order=st.sampled_from(["time", "reversed", "as drawn"]), chunk_size=st.sampled_from([1, 200, 4096, 2**20]),
       compression=st.sampled_from(["none", "zstd", "lz4"]), message_index=st.booleans(),
       topics=st.sampled_from([None, ["/joints"], ["/joints", "/marker"]]))
def test_same_messages_in_the_same_order_as_mcaps_reader(messages, stored_order, chunk_size, compression,
                                                         message_index, topics):
    """Also when stored out of time order (legal MCAP), where chunks that overlap or touch need mcap's reader."""
    if stored_order != "as drawn":
        messages = sorted(messages, key=lambda m: m[1], reverse=stored_order == "reversed")
    with tempfile.TemporaryDirectory() as scratch:
        path = write_json_mcap(Path(scratch) / "sample.mcap", messages, chunk_size=chunk_size,
                               compression=compression, message_index=message_index)
        expected = through_mcap_reader(path, topics)
        recording = McapRecording(path)
        try:
            got = [(m.topic, m.log_ns, m.message.number) for m in recording.messages(topics or ())]
            times = list(recording.times(topics or ()))
            indexed = recording._indexed is not None
        finally:
            recording.close()
    assert got == expected
    assert times == [(topic, log_time) for topic, log_time, _ in expected]
    if stored_order == "time" and message_index:
        assert indexed, "a recording in time order is read through its indexes"
    if not message_index:
        assert not indexed


def test_overlapping_chunks_are_read_with_mcaps_reader(tmp_path):
    interleaved = [("/joints", t, 0) for t in (0, 10, 20)] + [("/joints", t, 0) for t in (5, 15, 25)]
    path = write_json_mcap(tmp_path / "overlap.mcap", interleaved, chunk_size=60, compression="none")
    recording = McapRecording(path)
    try:
        assert recording._indexed is None
        assert [m.log_ns for m in recording.messages()] == [0, 5, 10, 15, 20, 25]
    finally:
        recording.close()


def test_chunks_touching_in_time_keep_mcaps_order_for_equal_times(tmp_path):
    """Stored last to first, the chunk holding 2..5 lies after the one holding 5..8; mcap yields the 5 of the
    chunk earlier in the file first, which reading chunk by chunk in time order would not."""
    stored = [("/joints", t, 0) for t in (9, 8, 7, 5, 5, 3, 2)]
    path = write_json_mcap(tmp_path / "touching.mcap", stored, chunk_size=120, compression="none")
    spans = sorted((c.message_start_time, c.message_end_time) for c in _summary(path).chunk_indexes)
    assert (2, 5) in spans and (5, 8) in spans, "the writer's chunking changed; pick another chunk_size"
    recording = McapRecording(path)
    try:
        assert [(m.log_ns, m.message.number) for m in recording.messages()] == [
            (t, n) for _, t, n in through_mcap_reader(path, None)]
        assert recording._indexed is None
    finally:
        recording.close()


def _summary(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        return make_reader(stream).get_summary()


def _first_chunk(path: Path):
    return _summary(path).chunk_indexes[0]


def _first_message_offset(path: Path) -> int:
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as stream:
        return next(r for r in StreamReader(stream).records if isinstance(r, MessageIndex)).records[0][1]


def test_a_chunk_index_pointing_outside_the_file_is_a_one_line_error(tmp_path):
    from flywheel.importers.mcap_index import IndexedMcap, time_ordered_chunks

    path = write_json_mcap(tmp_path / "stray.mcap", [("/joints", t, 30) for t in range(5)], chunk_size=2**20,
                           compression="none")
    chunks = time_ordered_chunks(_summary(path))
    channel = next(iter(chunks[0].message_index_offsets))
    chunks[0].message_index_offsets[channel] = 10**9  # as a damaged summary would say
    with open(path, "rb") as stream, pytest.raises(InvalidDatasetError, match=r"stray\.mcap: corrupt MCAP message index"):
        list(IndexedMcap(stream, path, chunks).records({channel}))


@pytest.mark.parametrize("damage", ["message index", "message"])
def test_an_index_that_points_at_the_wrong_bytes_is_a_one_line_error(tmp_path, damage):
    path = write_json_mcap(tmp_path / "damaged.mcap", [("/joints", t, 30) for t in range(5)], chunk_size=2**20,
                           compression="none")
    chunk = _first_chunk(path)
    if damage == "message index":
        at = next(iter(chunk.message_index_offsets.values()))
    else:  # the first message record: its offset in the chunk's records, which follow a 49-byte head here
        at = chunk.chunk_start_offset + 49 + _first_message_offset(path)
    data = bytearray(path.read_bytes())
    data[at] = 0x7F  # no such record opcode
    path.write_bytes(bytes(data))
    recording = McapRecording(path)
    try:
        with pytest.raises(InvalidDatasetError, match=rf"damaged\.mcap: corrupt MCAP {damage} at byte \d+"):
            list(recording.messages(["/joints"]))
    finally:
        recording.close()


def test_only_the_wanted_topics_are_read(tmp_path, monkeypatch):
    """The camera's bytes are never read when only the joints are wanted (what makes numeric imports fast)."""
    import os

    path = write_json_mcap(tmp_path / "mixed.mcap", [("/camera", t, 5000) for t in range(20)]
                           + [("/joints", t, 10) for t in range(20)], chunk_size=2**20, compression="none")
    read = []
    real_pread = os.pread
    monkeypatch.setattr(os, "pread", lambda fd, size, at: read.append(size) or real_pread(fd, size, at))
    recording = McapRecording(path)
    try:
        assert len(list(recording.messages(["/joints"]))) == 20
    finally:
        recording.close()
    assert sum(read) < 20 * 5000
