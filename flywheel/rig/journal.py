"""A collection session's journal: its finished episodes on disk, so a crash of the session loses none.

    <store>/.flywheel/sessions/<id>/session.json         what the session records into, and how
    <store>/.flywheel/sessions/<id>/lock                 held (flock) by the session and its workers
    <store>/.flywheel/sessions/<id>/episode-NNNNNN/      one finished episode, a LeRobot dataset of its own
    <store>/.flywheel/sessions/<id>/episode-NNNNNN.json  written (renamed into place) once that episode is complete

A session registers its episodes itself when it ends, Ctrl-C and worker crashes included. When the session
process itself dies (kill -9, power), the next `flywheel collect` finds the journal unlocked and registers
the finished episodes as the version the session would have made; the version's lineage names the session,
so a journal whose version did get registered is only removed, never registered twice.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flywheel.algebra.append import WrittenPart
from flywheel.atomic_files import replaced
from flywheel.store.records import Lineage
from flywheel.store.staging import CommitResult
from flywheel.store.store import Store

SESSION_FILE = "session.json"
LOCK_FILE = "lock"


@dataclass
class SessionJournal:
    path: Path
    lock_fd: int

    @property
    def id(self) -> str:
        return self.path.name

    @classmethod
    def start(cls, store: Store, session_id: str, *, into: str, lineage: Lineage) -> SessionJournal:
        """A new journal, locked; it appears under its id only once complete, so recovery never sees half of one."""
        building = store.layout.sessions / f".{session_id}"
        building.mkdir(parents=True)
        fd = os.open(building / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        fcntl.flock(fd, fcntl.LOCK_EX)  # inherited by the forked workers: held while any of them lives
        _write_atomically(building / SESSION_FILE, {"into": into, "operation": lineage.operation,
                                                    "params": lineage.params, "message": lineage.message,
                                                    "user": lineage.user})
        path = store.layout.sessions / session_id
        os.rename(building, path)
        return cls(path, fd)

    def close(self) -> None:
        """Forget the journal (its episodes are registered, or there were none)."""
        shutil.rmtree(self.path, ignore_errors=True)
        os.close(self.lock_fd)


def part_root(journal: Path, index: int) -> Path:
    return journal / f"episode-{index:06d}"


def mark_complete(journal: Path, index: int, part: WrittenPart, summary: dict[str, Any]) -> None:
    """Record episode `index` as finished (called by the worker that wrote it, after the part is final)."""
    _write_atomically(journal / f"{part_root(journal, index).name}.json",
                      {"metadata": part.metadata, "label": part.label, "summary": summary})


def complete_parts(journal: Path) -> list[tuple[int, WrittenPart, dict[str, Any]]]:
    """The journal's finished episodes in episode order: (index, part, summary)."""
    found = []
    for marker in sorted(journal.glob("episode-*.json")):
        index = int(marker.stem.split("-")[1])
        record = json.loads(marker.read_text())
        found.append((index, WrittenPart(part_root(journal, index), record["metadata"], record["label"]),
                      record["summary"]))
    return found


@dataclass(frozen=True)
class SessionOnDisk:
    """A session's journal as another process sees it: what it records into, and whether it still runs."""

    path: Path
    record: dict[str, Any]  # session.json; empty when unreadable (the session died setting it up)
    episodes: int
    running: bool

    @property
    def into(self) -> str:
        return str(self.record.get("into", "?"))


def sessions_on_disk(store: Store) -> list[SessionOnDisk]:
    """Every running or interrupted session's journal (those still being set up left out), by id."""
    from flywheel.locks import is_held

    found = []
    folder = store.layout.sessions
    for journal in sorted(folder.iterdir()) if folder.is_dir() else ():
        if journal.name.startswith("."):
            continue
        try:
            record = json.loads((journal / SESSION_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            record = {}
        found.append(SessionOnDisk(journal, record if isinstance(record, dict) else {},
                                   len(list(journal.glob("episode-*.json"))), is_held(journal / LOCK_FILE)))
    return found


def recover_sessions(store: Store) -> list[CommitResult]:
    """Register the finished episodes of every session whose process died; the versions made."""
    made = []
    for journal in sorted(store.layout.sessions.iterdir()) if store.layout.sessions.exists() else ():
        fd = _try_lock(journal)  # a half-built journal (".id") is removed the same way once its builder is gone
        if fd is None:
            continue  # a live session (or one of its workers still finishing)
        try:
            result = None if journal.name.startswith(".") else _recover(store, journal)
            if result is not None:
                made.append(result)
        finally:
            shutil.rmtree(journal, ignore_errors=True)
            os.close(fd)
    return made


def _recover(store: Store, journal: Path) -> CommitResult | None:
    from flywheel.algebra.append import commit_episodes
    from flywheel.store.staging import staging

    try:
        session = json.loads((journal / SESSION_FILE).read_text())
    except (OSError, ValueError):
        return None  # died before it recorded anything
    into = session["into"]
    if any(v.lineage.params.get("session") == journal.name for v in store.catalog.versions(into)):
        return None  # registered; only the clean-up was missed
    parts = [part for _, part, _ in complete_parts(journal)]
    if not parts:
        return None
    lineage = Lineage(operation=session["operation"], params={**session["params"], "recovered": True},
                      message=session["message"] or f"recovered {len(parts)} episode(s) of an interrupted session",
                      user=session["user"])
    with staging(store) as area:
        return commit_episodes(store, area, parts, latest=store.catalog.latest(into), into=into, lineage=lineage)


def _try_lock(journal: Path) -> int | None:
    try:
        fd = os.open(journal / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _plain(value: Any) -> Any:
    """numpy scalars and arrays as JSON values."""
    return value.tolist() if hasattr(value, "tolist") else str(value)


def _write_atomically(path: Path, record: dict[str, Any]) -> None:
    with replaced(path, "w", durable=True) as out:
        json.dump(record, out, default=_plain)
