"""Turning records into JSON-ready dicts and terminal text."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flywheel.store.records import SuccessCounts, Version

SHORT_ID = 12


def human_bytes(count: int) -> str:
    size = float(count)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if size < 1024 or unit == "TiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    raise AssertionError("unreachable")


def version_json(version: Version, path: Path) -> dict[str, Any]:
    """The `datasets show --json` record."""
    summary = version.summary
    return {
        "name": version.name,
        "version": version.key.label,
        "seq": version.seq,
        "id": version.id,
        "episodes": summary.episodes,
        "frames": summary.frames,
        "fps": summary.fps,
        "features": {key: info.to_json() for key, info in summary.features.items()},
        "tasks": list(summary.tasks),
        "bytes": version.bytes,
        "files": version.files,
        "path": str(path),
        "parents": [{"ref": str(parent.key), "id": parent.id} for parent in version.parents],
        "operation": {"name": version.lineage.operation, "params": version.lineage.params},
        "tags": list(version.tags),
        "created": version.lineage.created,
        "user": version.lineage.user,
        "message": version.lineage.message,
        "flywheel_version": version.lineage.flywheel_version,
        "codebase_version": summary.codebase_version,
        "robot_type": summary.robot_type,
    }


MAX_CELL = 200  # characters of a table cell; a longer one (a 100 000-character note) ends in "..." (--json: all)


def table(rows: Sequence[Sequence[object]], headers: Sequence[str]) -> str:
    """Left-aligned columns separated by two spaces, a row per line (a task's newline is shown as \\n)."""
    cells = [[_shortened(one_line(cell)) for cell in row] for row in (headers, *rows)]
    widths = [max(len(cell) for cell in column) for column in zip(*cells)]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in cells)


def one_line(value: object) -> str:
    """`value` as text with its control characters escaped as Python writes them, so it stays on one line."""
    text = str(value)
    return _CONTROL.sub(lambda match: match.group().encode("unicode_escape").decode("ascii"), text)


_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def _shortened(text: str) -> str:
    return text if len(text) <= MAX_CELL else text[: MAX_CELL - 3] + "..."


def _param_text(value: object) -> str:
    """A lineage parameter on the operation's line: a text of several lines (an import's mapping) by its size,
    anything longer than a cell shortened (`datasets show --json` has them whole)."""
    if isinstance(value, str) and "\n" in value.strip():
        return f"<{len(value.strip().splitlines())} lines>"
    return _shortened(one_line(value))


def describe_version(version: Version, path: Path, *, labels: SuccessCounts | None = None) -> str:
    """Multi-line human description used by `datasets show`, with the episodes' success labels where given."""
    summary = version.summary
    params = " ".join(f"{k}={_param_text(v)}" for k, v in sorted(version.lineage.params.items()))
    parents = ", ".join(f"{p.key} ({p.id[:SHORT_ID]})" for p in version.parents) or "-"
    lines = [
        f"{version.key}  id {version.id[:SHORT_ID]}",
        f"  episodes {summary.episodes}   frames {summary.frames}   fps {summary.fps:g}   "
        f"size {human_bytes(version.bytes)} in {version.files} files",
        *([f"  success  {labels.succeeded} true, {labels.failed} false, {labels.unlabelled} unknown"] if labels else []),
        f"  created  {version.lineage.created} by {version.lineage.user} (flywheel {version.lineage.flywheel_version})",
        f"  operation {version.lineage.operation} {params}".rstrip(),
        f"  parents  {parents}",
        f"  tags     {', '.join(version.tags) or '-'}",
        f"  message  {version.lineage.message or '-'}",
        f"  path     {path}",
        "  tasks",
        *(f"    [{index}] {task}" for index, task in enumerate(summary.tasks)),
        "  features",
    ]
    width = max(len(key) for key in summary.features)
    for key, info in summary.features.items():
        lines.append(f"    {key.ljust(width)}  {info.dtype} {tuple(info.shape)}")
    return "\n".join(lines)
