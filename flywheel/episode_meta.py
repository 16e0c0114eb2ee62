"""Per-episode metadata kept inside each version (`meta/episode_metadata.jsonl`), so exports keep it."""

from __future__ import annotations

import json
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.store.records import STANDARD_EPISODE_FIELDS, EpisodeRecord

METADATA_FILE = "meta/episode_metadata.jsonl"
RESERVED = {"episode_index", "length", "task", "tasks", "content_hash"}


def read_metadata(root: Path, *, shown_as: Path | None = None) -> dict[int, dict[str, Any]]:
    """Metadata by episode index; empty when the dataset has none (a plain LeRobot dataset)."""
    path = root / METADATA_FILE
    if not path.is_file():
        return {}
    shown = (shown_as or root) / METADATA_FILE
    found: dict[int, dict[str, Any]] = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            found[int(row["episode_index"])] = dict(row.get("metadata", {}))
        except (ValueError, KeyError, TypeError) as error:
            raise InvalidDatasetError(f"{shown}:{number}: invalid episode metadata line ({error})") from None
    return found


def write_metadata(root: Path, episodes: Sequence[EpisodeRecord]) -> None:
    """Write the metadata file for `episodes` (sorted by index, keys sorted, so identical input gives identical bytes)."""
    path = root / METADATA_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [
        json.dumps({"episode_index": e.index, "content_hash": e.content_hash, "metadata": e.metadata}, sort_keys=True)
        for e in sorted(episodes, key=lambda e: e.index)
    ]
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")


def default_metadata() -> dict[str, Any]:
    """What an episode of a plain LeRobot dataset is known to be."""
    return {"source": "external", "success": None}


TEXT_FIELDS = ("source", "mode", "operator", "object", "object_set", "scene", "embodiment", "source_file",
               "source_hash")
FRAME_RANGE_FIELDS = ("failure_frames", "recovery_frames")
# what the standard and built-in fields hold, for `--where` to refuse literals they never equal
FIELD_KINDS = {"success": "boolean", "seed": "number", "length": "number", "episode_index": "number",
               "task": "text", "content_hash": "text", **{key: "text" for key in TEXT_FIELDS}}


def checked_value(key: str, value: Any, *, length: int) -> Any:
    """`value` as a standard field holds it (`success=unknown` becomes null); a value of the wrong kind is an error.

    Free-form keys take any value. `failure_frames` and `recovery_frames` are [START, END) frame ranges of an
    episode of `length` frames: one pair, or a list of pairs.
    """
    if key == "success":
        if value == "unknown":
            return None
        if value is None or isinstance(value, bool):
            return value
        raise UsageError(f"success={json.dumps(value)}: use success=true, success=false or success=unknown")
    if key == "seed" and not (value is None or _is_integer(value)):
        raise UsageError(f"seed={json.dumps(value)}: the scene seed is an integer, e.g. seed=42")
    if key in TEXT_FIELDS and not (value is None or isinstance(value, str)):
        raise UsageError(f"{key}={json.dumps(value)}: {key} is text; quote it in the shell if it looks like a number")
    if key in FRAME_RANGE_FIELDS and value is not None:
        ranges = [value] if _is_range(value) else value
        if not (isinstance(ranges, list) and ranges and all(_is_range(r) for r in ranges)
                and all(0 <= r[0] < r[1] <= length for r in ranges)):
            raise UsageError(f"{key}={json.dumps(value)}: expected [START, END] frames within the episode's {length} "
                             f"frames (0 <= START < END <= {length}), or a list of them, e.g. {key}=[0,30]")
    return value


def remap_frame_ranges(metadata: dict[str, Any], positions: Sequence[float]) -> dict[str, Any]:
    """`metadata` for an episode rebuilt from its source: output frame j sits at source frame `positions[j]`
    (ascending; fractional where frames were interpolated).

    Each of `failure_frames` and `recovery_frames` then covers the output frames whose source position its
    range covered. A range that keeps no frame is dropped; a field left with none becomes null.
    """
    import numpy as np

    at = np.asarray(positions, dtype=np.float64)
    remapped = dict(metadata)
    for key in FRAME_RANGE_FIELDS:
        value = metadata.get(key)
        if value is None:
            continue
        single = _is_range(value)
        kept = []
        for start, end in [value] if single else value:
            first, last = (int(i) for i in np.searchsorted(at, [start, end], side="left"))
            if first < last:
                kept.append([first, last])
        remapped[key] = None if not kept else kept[0] if single else kept
    return remapped


def ranges_of(value: Any) -> list[list[int]]:
    """A frame-range field's value as a list of [START, END) ranges (it holds one range or a list of them)."""
    return [value] if _is_range(value) else list(value)


def _is_range(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(_is_integer(v) for v in value)


def _is_integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)  # JSON's true is no seed or frame


def parse_assignments(texts: Sequence[str], *, reserved: Collection[str] = RESERVED,
                      example: str = "success=true or operator=alice") -> tuple[tuple[str, Any], ...]:
    """Several `key=value`s, each key once (a repeated one is refused, not the later silently taken)."""
    pairs = tuple(parse_assignment(text, reserved=reserved, example=example) for text in texts)
    keys = [key for key, _ in pairs]
    repeated = next((key for key in keys if keys.count(key) > 1), None)
    if repeated is not None:
        raise UsageError(f"{repeated!r} is given {keys.count(repeated)} times "
                         f"({', '.join(repr(text) for text in texts if text.partition('=')[0].strip() == repeated)}); "
                         "give it once")
    return pairs


def parse_assignment(text: str, *, reserved: Collection[str] = RESERVED,
                     example: str = "success=true or operator=alice") -> tuple[str, Any]:
    """`key=value` from the command line; values are JSON when they parse (true, 3, null), else strings."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UsageError(f"{text!r}: expected key=value, e.g. {example}")
    if key in reserved:
        raise UsageError(f"{key!r} is computed from the data and cannot be set; known fields: "
                                  f"{', '.join(STANDARD_EPISODE_FIELDS)}")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return key, value
