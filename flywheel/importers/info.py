"""`flywheel bag info`: what a recording holds, per topic, without decoding messages."""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flywheel.importers.readers import open_recording

LARGEST_GAPS = 3


@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (seconds, at seconds from start)
    defined: bool = True  # whether its type can be decoded (see `TopicSummary.defined`)

    @property
    def duration(self) -> float:
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 1e9

    @property
    def rate(self) -> float:
        return (self.count - 1) / self.duration if self.duration > 0 else 0.0

    def to_json(self, origin_ns: int) -> dict[str, Any]:
        return {"topic": self.topic, "type": self.msgtype, "count": self.count, "rate_hz": round(self.rate, 3),
                "start": self.start_ns / 1e9 if self.start_ns is not None else None,
                "end": self.end_ns / 1e9 if self.end_ns is not None else None, "duration": round(self.duration, 6),
                "largest_gaps": [{"seconds": round(g, 6), "at": round(at, 6)} for g, at in self.gaps],
                "defined": self.defined}


@dataclass
class RecordingInfo:
    path: Path
    topics: list[TopicInfo]
    cut: str | None = None  # where a cut MCAP file ends (the topics count what comes before)

    @property
    def start_ns(self) -> int | None:
        starts = [t.start_ns for t in self.topics if t.start_ns is not None]
        return min(starts) if starts else None

    @property
    def end_ns(self) -> int | None:
        ends = [t.end_ns for t in self.topics if t.end_ns is not None]
        return max(ends) if ends else None

    def to_json(self) -> dict[str, Any]:
        origin = self.start_ns or 0
        return {"path": str(self.path), "start": origin / 1e9 if self.start_ns is not None else None,
                "end": self.end_ns / 1e9 if self.end_ns is not None else None,
                "duration": (self.end_ns - origin) / 1e9 if self.end_ns is not None else 0.0,
                "messages": sum(t.count for t in self.topics), "cut": self.cut,
                "topics": [t.to_json(origin) for t in self.topics]}


def recording_info(path: Path) -> RecordingInfo:
    """Counts, rates, time span and largest gaps of every topic (one pass over message times)."""
    recording = open_recording(path, recover=True)  # a cut file: what is readable, and where it was cut
    try:
        infos = {name: TopicInfo(name, summary.msgtype, defined=summary.defined)
                 for name, summary in sorted(recording.topics().items())}
        previous: dict[str, int] = {}
        gaps: dict[str, list[tuple[float, float]]] = {name: [] for name in infos}
        for topic, stamp in recording.times():
            info = infos[topic]
            info.count += 1
            if info.start_ns is None:
                info.start_ns = stamp
            info.end_ns = stamp
            if topic in previous:
                gap = (stamp - previous[topic]) / 1e9
                heapq.heappush(gaps[topic], (gap, (previous[topic] - info.start_ns) / 1e9))
                if len(gaps[topic]) > LARGEST_GAPS:
                    heapq.heappop(gaps[topic])
            previous[topic] = stamp
        for name, info in infos.items():
            info.gaps = sorted(gaps[name], reverse=True)
        cut = recording.cut.describe() if recording.cut is not None else None
        return RecordingInfo(Path(path), list(infos.values()), cut=cut)
    finally:
        recording.close()
