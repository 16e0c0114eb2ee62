"""Cutting and joining videos by stream copy (remux): packets are moved, never decoded or re-encoded.

An episode's span may start between keyframes (after a trim); the copy then starts at the keyframe
before it and the episode's `from_timestamp` points past the lead-in frames, so decoding by timestamp
still yields exactly the source frames. With B-frames a span may also end with a packet shown after it
(its frames refer to it); `to_timestamp` leaves that frame out in the same way.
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
    last_dts = None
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
                dts = packet.dts if packet.dts is not None else packet.pts
                if first_pts is None:
                    first_pts = packet.pts
                    if last_dts is not None:  # B-frames decode ahead of their time: keep decode times rising
                        cursor = max(cursor, last_dts + 1 + first_pts - dts)
                last_end = max(last_end or 0, packet.pts + (packet.duration or 0))
                shift = cursor - first_pts
                packet.pts += shift
                packet.dts = last_dts = dts + shift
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
    """Packets from the last keyframe at or before `span.start` to the last one that shows a frame before
    `span.end`, in decode order.

    Where frames are coded out of order (B-frames), a packet showing a later frame may come first because
    frames of the span refer to it: it is kept while a packet after it still shows a frame of the span.
    A packet is never shown before it is decoded (pts >= dts), so the first one decoded at or after the
    span's end ends the search. A keyframe followed by pictures shown before it opens its GOP (they refer to
    the GOP before, as x265 writes HEVC): such streams cannot be cut by copying packets, and are refused.
    """
    base = stream.time_base
    start_pts, end_pts = round(span.start / base), round(span.end / base)
    half = max(1, round(EPSILON / base)) // 2 + 1
    keyframe_pts = None  # a number: the caller re-times packets once they are yielded
    lead_in: list = []  # packets from the keyframe on, until one shows a frame of the span
    after: list = []  # packets showing frames after the span, kept if a later one shows a frame inside it
    started = False
    for packet in _from_keyframe_before(source, stream, start_pts + half, span):
        if (packet.dts if packet.dts is not None else packet.pts) >= end_pts - half:
            break
        inside = packet.pts < end_pts - half
        if keyframe_pts is not None and packet.pts < keyframe_pts:
            raise InvalidDatasetError(
                f"{span.source}: its keyframes open their GOPs (frames shown before a keyframe refer to the frames "
                "before it), which cannot be cut by stream copy; re-encode its videos with closed GOPs (LeRobot's "
                "default libsvtav1) and add it again")
        if started:
            if not inside:
                after.append(packet)
                continue
            yield from after
            after = []
            yield packet
            continue
        if packet.is_keyframe and packet.pts <= start_pts + half:
            keyframe_pts, lead_in = packet.pts, [packet]
        else:
            lead_in.append(packet)
        if inside and packet.pts >= start_pts - half:
            started = True
            yield from lead_in
            lead_in = []


def _from_keyframe_before(source, stream, latest_pts: int, span: Span):
    """The stream's packets (those with a time and data) from a keyframe shown at or before `latest_pts`.

    A seek finds the keyframe by decode time; with B-frames that keyframe may be shown after `latest_pts`,
    so the seek goes back a keyframe at a time until one is shown early enough."""
    target = max(0, latest_pts)
    while True:
        source.seek(target, stream=stream, backward=True, any_frame=False)
        packets = (p for p in source.demux(stream) if p.pts is not None and p.size > 0)
        first = next(packets, None)
        if first is not None and first.is_keyframe and first.pts <= latest_pts:
            yield first
            yield from packets
            return
        earlier = None if first is None or first.dts is None else min(target, first.dts) - 1
        if earlier is None or earlier < 0 or target == 0:
            raise InvalidDatasetError(f"{span.source}: no keyframe at or before {span.start:.3f} s")
        target = earlier
