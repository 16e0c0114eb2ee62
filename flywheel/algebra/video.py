"""Cutting and joining videos by stream copy (remux): packets are moved, never decoded or re-encoded.

An episode's span may start between keyframes (after a trim); the copy then starts at the keyframe
before it and the episode's `from_timestamp` points past the lead-in frames, so decoding by timestamp
still yields exactly the source frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from flywheel.errors import InvalidDatasetError

EPSILON = 1e-4


@dataclass(frozen=True)
class Span:
    """A time range [start, end) of one source video file, in seconds."""

    source: Path
    start: float
    end: float


@dataclass(frozen=True)
class PlacedSpan:
    """Where a span's first wanted frame and its end landed in the output file, in seconds."""

    start: float
    end: float


def remux_spans(spans: list[Span], destination: Path) -> list[PlacedSpan]:
    """Write `spans`, in order, into one new video file; returns each span's new time range.

    Packets stream through one at a time, so memory does not grow with the video's size.
    """
    import av

    destination.parent.mkdir(parents=True, exist_ok=True)
    placed: list[PlacedSpan] = []
    cursor = 0  # next free pts in the output, in the (shared) time base of the inputs
    with av.open(str(destination), "w", format="mp4") as output, _Inputs() as inputs:
        out_stream = None
        base: Fraction | None = None
        for span in spans:
            source = inputs.open(span.source)
            stream = source.streams.video[0]
            if out_stream is None:
                out_stream = output.add_stream_from_template(stream, opaque=True)
                base = stream.time_base
            elif stream.time_base != base:
                raise InvalidDatasetError(
                    f"{span.source}: video time base {stream.time_base} differs from {base}; cannot join by stream copy"
                )
            first_pts = last_end = None
            for packet in _packets_in(source, stream, span):
                if first_pts is None:
                    first_pts = packet.pts
                last_end = max(last_end or 0, packet.pts + (packet.duration or 0))
                shift = cursor - first_pts
                dts = packet.dts if packet.dts is not None else packet.pts
                packet.pts += shift
                packet.dts = dts + shift
                packet.stream = out_stream
                output.mux(packet)
            if first_pts is None:
                raise InvalidDatasetError(f"{span.source}: no video packets between {span.start:.3f} s and {span.end:.3f} s")
            offset = cursor - first_pts
            placed.append(PlacedSpan(float((round(span.start / base) + offset) * base),
                                     float((round(span.end / base) + offset) * base)))
            cursor += last_end - first_pts
    return placed


class _Inputs:
    """The source container of the spans in hand, kept open while consecutive spans read the same file
    (opening one costs about 4 ms, and a filter's spans mostly share a file)."""

    def __init__(self) -> None:
        self._path: Path | None = None
        self._container = None

    def open(self, path: Path):
        import av

        if path != self._path:
            self.close()
            self._container, self._path = av.open(str(path)), path
        return self._container

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container = self._path = None

    def __enter__(self) -> "_Inputs":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _packets_in(source, stream, span: Span):
    """Packets from the last keyframe at or before `span.start` up to (not including) `span.end`."""
    base = stream.time_base
    start_pts, end_pts = round(span.start / base), round(span.end / base)
    half = max(1, round(EPSILON / base)) // 2 + 1
    source.seek(max(0, start_pts), stream=stream, backward=True, any_frame=False)
    lead_in: list = []  # packets since the newest keyframe not after start
    started = False
    for packet in source.demux(stream):
        if packet.pts is None or packet.size == 0:
            continue
        if packet.pts >= end_pts - half:
            break
        if started:
            yield packet
            continue
        if packet.is_keyframe and packet.pts <= start_pts + half:
            lead_in = [packet]
        elif lead_in:
            lead_in.append(packet)
        elif packet.pts > start_pts + half:
            raise InvalidDatasetError(f"{span.source}: no keyframe at or before {span.start:.3f} s")
        if lead_in and packet.pts >= start_pts - half:
            started = True
            yield from lead_in
            lead_in = []
