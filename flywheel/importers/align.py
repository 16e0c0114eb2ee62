"""Aligning message streams onto the dataset's frame grid, streaming (memory bounded by the lag between topics).

Each source is a `Track` of recent (time, value, stamp) samples. A tick is emitted once every track holds
a sample at or after it; then samples no later tick can use are dropped. The grid starts where every
track has its first sample (leading frames without data are dropped) and ends at the last tick every
track still covers (trailing ones dropped). Every tick also reports, per track, the original stamps
(ns) of the samples its value came from: one for hold and nearest, the two neighbours for interp.
"""

from __future__ import annotations

from bisect import insort
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError


class GapError(InvalidDatasetError):
    """A required feature has no sample young enough for a tick inside the episode."""


@dataclass
class Track:
    """Samples of one source of one feature."""

    feature: str
    topic: str
    sync: str
    max_age: float
    samples: list[tuple[float, Any, int]] = field(default_factory=list)
    seen: bool = False
    last_time: float | None = None

    def push(self, time: float, value: Any, *, stamp: int, where: str) -> None:
        if self.last_time is not None and time >= self.last_time:  # the common case, in order: checked first
            self.samples.append((time, value, stamp))
            self.last_time = time
            return
        if self.last_time is not None and time < self.last_time - self.max_age:
            raise InvalidDatasetError(f"{where}: topic {self.topic}: time goes backwards at {time:.6f} s "
                                      f"(previous sample at {self.last_time:.6f} s)")
        if self.last_time is None:
            self.samples.append((time, value, stamp))
            self.last_time = time
        else:
            insort(self.samples, (time, value, stamp), key=lambda s: s[0])
        self.seen = True

    @property
    def first(self) -> float:
        return self.samples[0][0]

    def covers(self, tick: float) -> bool:
        return bool(self.samples) and self.samples[-1][0] >= tick

    def value(self, tick: float, where: str) -> tuple[Any, tuple[int, ...]]:
        """The track's value at `tick` and the stamps of the samples it came from."""
        # samples are few (pruned at every tick) and sorted: the split points are found by scanning
        cut = next((i for i, s in enumerate(self.samples) if s[0] > tick + 1e-9), len(self.samples))
        before = self.samples[:cut]
        after = self.samples[cut - 1:] if cut and self.samples[cut - 1][0] >= tick - 1e-9 else self.samples[cut:]
        if self.sync == "hold":
            chosen = before[-1] if before else None
        elif self.sync == "nearest":
            candidates = [c for c in (before[-1] if before else None, after[0] if after else None) if c]
            chosen = min(candidates, key=lambda s: abs(s[0] - tick)) if candidates else None
        else:
            return self._interpolate(before, after, tick, where)
        if chosen is None or abs(tick - chosen[0]) > self.max_age:
            raise GapError(f"{where}: topic {self.topic} has no sample within {self.max_age:g} s of t={tick:.3f} s "
                           f"(feature {self.feature})")
        return chosen[1], (chosen[2],)

    def _interpolate(self, before, after, tick: float, where: str) -> tuple[Any, tuple[int, ...]]:
        if before and isinstance(before[-1][1], str):
            raise InvalidDatasetError(f"{where}: topic {self.topic} carries text; sync = \"interp\" needs numbers")
        if not before or not after or tick - before[-1][0] > self.max_age or after[0][0] - tick > self.max_age:
            raise GapError(f"{where}: topic {self.topic} has no samples within {self.max_age:g} s around "
                           f"t={tick:.3f} s to interpolate (feature {self.feature})")
        (t0, v0, s0), (t1, v1, s1) = before[-1], after[0]
        if t1 == t0:
            return v0, (s0, s0)
        weight = (tick - t0) / (t1 - t0)
        return (np.asarray(v0) * (1 - weight) + np.asarray(v1) * weight).astype(np.float32), (s0, s1)

    def prune(self, tick: float) -> None:
        """Forget samples strictly older than the newest one at or before `tick`."""
        keep = 0
        for index, (time, _, _) in enumerate(self.samples):
            if time <= tick:
                keep = index
        del self.samples[:keep]


@dataclass
class Aligner:
    """Turns pushed samples into frames on a grid of `fps`."""

    tracks: Sequence[Track]
    fps: float
    where: str
    start: float | None = None
    next_tick: int = 0
    due: float = float("-inf")  # the next tick's time, once the grid has started

    def push(self, track: Track, time: float, value: Any, *, stamp: int
             ) -> Iterator[tuple[float, list[tuple[Any, tuple[int, ...]]]]]:
        track.push(time, value, stamp=stamp, where=self.where)
        if time < self.due:
            return ()  # the common case (a sample before the next tick): nothing can be due yet
        return self._ready()

    def _ready(self) -> Iterator[tuple[float, list[tuple[Any, tuple[int, ...]]]]]:
        if self.start is None:
            if not all(t.samples for t in self.tracks):
                return
            self.start = max(t.first for t in self.tracks)
            self.due = self.start
        while True:
            tick = self.start + self.next_tick / self.fps
            if not all(t.covers(tick) for t in self.tracks):
                return
            yield tick, [t.value(tick, self.where) for t in self.tracks]
            self.next_tick += 1
            self.due = self.start + self.next_tick / self.fps
            for t in self.tracks:
                t.prune(tick)

    def finish(self) -> Iterator[tuple[float, list[tuple[Any, tuple[int, ...]]]]]:
        """Ticks still due once the stream ended, while every track still has a valid sample for them."""
        yield from self._ready()
        if self.start is None:
            return
        while True:
            tick = self.start + self.next_tick / self.fps
            if tick > max(t.samples[-1][0] for t in self.tracks) + 1e-9:
                return  # never past the end of the recording
            try:
                values = [t.value(tick, self.where) for t in self.tracks]
            except GapError:
                return  # trailing frames without data are dropped
            yield tick, values
            self.next_tick += 1
