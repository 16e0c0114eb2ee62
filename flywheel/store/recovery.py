"""Removing what crashed writers left: staged folders, trash, and version folders the catalog never got."""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from flywheel.store.layout import store_lock
from flywheel.store.records import VersionKey
from flywheel.store.refs import _NAME

if TYPE_CHECKING:
    from flywheel.store.store import Store

_VERSION_FOLDER = re.compile(r"v([0-9]+)")


@dataclass
class RecoveryReport:
    """What recovery removed."""

    staged: list[Path] = field(default_factory=list)  # writers' unfinished folders
    orphans: list[Path] = field(default_factory=list)  # version folders the catalog never got
    trash: list[Path] = field(default_factory=list)  # removed versions' folders not yet deleted


def recover_if_alone(store: Store) -> RecoveryReport | None:
    """Recover when no other writer holds the store; otherwise leave it for a later run."""
    with store_lock(store.layout, exclusive=True, blocking=False) as alone:
        return recover(store) if alone else None


def recover(store: Store) -> RecoveryReport:
    """Remove leftovers; the caller holds the store lock exclusively, so no writer is mid-flight."""
    report = find_leftovers(store)
    remove_leftovers(report)
    return report


def remove_leftovers(report: RecoveryReport) -> None:
    """Remove what `find_leftovers` found (the caller still holds the lock it found them under)."""
    for leftover in (*report.staged, *report.trash, *report.orphans):
        _remove(leftover)


def find_leftovers(store: Store) -> RecoveryReport:
    """What `recover` would remove, removing nothing (the caller holds the store lock exclusively)."""
    layout = store.layout
    report = RecoveryReport(staged=sorted(layout.staging.iterdir()) if layout.staging.exists() else [],
                            trash=sorted(layout.trash.iterdir()) if layout.trash.exists() else [])
    known = store.catalog.keys()
    report.orphans.extend(candidate.path for candidate in version_folders(layout.root) if candidate.key not in known)
    return report


@dataclass(frozen=True)
class VersionFolder:
    key: VersionKey
    path: Path


def version_folders(root: Path) -> list[VersionFolder]:
    """Every `NAME/v<seq>` folder on disk, catalogued or not."""
    found = []
    for name_dir in sorted(root.iterdir()) if root.exists() else ():
        if not name_dir.is_dir() or not _NAME.fullmatch(name_dir.name):
            continue
        for version_dir in sorted(name_dir.iterdir()):
            match = _VERSION_FOLDER.fullmatch(version_dir.name)
            if match and version_dir.is_dir():
                found.append(VersionFolder(VersionKey(name_dir.name, int(match.group(1))), version_dir))
    return found


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
