"""`flywheel trim`: cut frames of one or more episodes; the other episodes are kept as they are."""

from __future__ import annotations

from collections.abc import Mapping

from flywheel.algebra.derive import derive_version
from flywheel.algebra.source import SourceVersion
from flywheel.algebra.writer import EpisodePick
from flywheel.errors import UsageError
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store


def parse_range(text: str) -> tuple[int | None, int | None]:
    """`START:END` (END exclusive; either may be empty), as Python slices read."""
    start, sep, end = text.partition(":")
    if not sep:
        raise UsageError(f"--frames {text!r}: expected START:END, e.g. 10:250 or 10:")
    try:
        return (int(start) if start.strip() else None, int(end) if end.strip() else None)
    except ValueError:
        raise UsageError(f"--frames {text!r}: START and END must be integers") from None


def resolve_range(bounds: tuple[int | None, int | None], length: int, *, episode: int) -> tuple[int, int]:
    """Concrete [start, end) within an episode of `length` frames; negative values count from the end."""
    start, end = bounds
    start = 0 if start is None else (start + length if start < 0 else start)
    end = length if end is None else (end + length if end < 0 else end)
    if not 0 <= start < end <= length:
        raise UsageError(f"--frames {bounds[0]}:{bounds[1]} for episode {episode} of {length} frames leaves no frames "
                         "or goes past its end")
    return start, end


def range_cuts(store: Store, reference: str, field: str) -> dict[int, tuple[int, int]]:
    """Cuts that keep, of each episode holding a `field` frame range (e.g. `recovery_frames`), the frames from
    its first range's start to its last range's end; episodes without one are not cut."""
    from flywheel.episode_meta import FRAME_RANGE_FIELDS, ranges_of

    if field not in FRAME_RANGE_FIELDS:
        raise UsageError(f"--to {field}: trim to a frame-range field, one of {', '.join(FRAME_RANGE_FIELDS)}")
    cuts = {}
    for record in SourceVersion(store, store.resolve(reference)).records.values():
        value = record.metadata.get(field)
        if value is not None:
            ranges = ranges_of(value)
            cuts[record.index] = (int(ranges[0][0]), int(ranges[-1][1]))
    if not cuts:
        raise UsageError(f"--to {field}: no episode of {reference} has {field}; nothing was created")
    return cuts


def trim_version(
    store: Store, reference: str, *, cuts: Mapping[int, tuple[int | None, int | None]], into: str,
    message: str = "", user: str = "",
) -> CommitResult:
    source = SourceVersion(store, store.resolve(reference))
    unknown = sorted(set(cuts) - set(source.records))
    if unknown:
        raise UsageError(f"--episode {unknown[0]}: {source.version.key} has episodes 0..{len(source.records) - 1}")
    picks = []
    ranges = {}
    for index in sorted(source.records):
        frames = None
        if index in cuts:
            frames = resolve_range(cuts[index], source.records[index].length, episode=index)
            ranges[str(index)] = list(frames)
            if frames == (0, source.records[index].length):
                frames = None
        picks.append(EpisodePick(source, index, frames=frames))
    return derive_version(store, into, picks, operation="trim", message=message, user=user,
                          params={"source": str(source.version.key), "frames": ranges})
