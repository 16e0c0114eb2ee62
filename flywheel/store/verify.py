"""`datasets verify`: re-hash stored versions and list every changed, missing or extra file; with `stats`, also
every stored statistic that is not its frames' (`algebra.stats_audit`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from flywheel.errors import InvalidDatasetError
from flywheel.progress import progress_bar
from flywheel.store.hash_state import HashState
from flywheel.store.manifest import FileEntry, hash_file, walk_files
from flywheel.store.records import Version
from flywheel.store.store import Store


@dataclass(frozen=True)
class Problem:
    """One discrepancy between a version's folder and its manifest."""

    version: str  # NAME@vN
    kind: str  # changed | missing | extra | unreadable | stats | rows
    path: str
    detail: str = ""


@dataclass
class VerifyReport:
    """What verify checked and what it found."""

    versions: list[str] = field(default_factory=list)
    files: int = 0
    bytes: int = 0
    unchanged: int = 0  # with `quick`: files not read, unchanged since they were last found intact
    problems: list[Problem] = field(default_factory=list)
    audits: list = field(default_factory=list)  # StatsAudit per version whose statistics were checked

    @property
    def ok(self) -> bool:
        return not self.problems


def verify(store: Store, references: Sequence[str] = (), *, stats: bool = False, quick: bool = False) -> VerifyReport:
    """Check the named versions (every version when none is named) against the catalog; with `stats`, the
    statistics of each version whose files are intact against its frames. With `quick`, a file unchanged
    (inode, size, modification time) since it was last found intact is not read again (`hash_state`)."""
    from flywheel.store.patterns import expand_patterns

    versions = ([store.resolve(ref) for ref in expand_patterns(store, references)] if references
                else store.catalog.versions())
    report = VerifyReport()
    total = sum(version.bytes for version in versions)
    state = HashState.of(store)
    with progress_bar(total=total, description="verifying", enabled=store.progress) as advance:
        hasher = _Hasher(state, quick=quick, advance=advance)
        for version in versions:
            _verify_version(store, version, report, hasher)
    state.save()
    report.unchanged = hasher.unchanged
    if stats:
        damaged = {problem.version for problem in report.problems}
        _audit_statistics(store, [v for v in versions if str(v.key) not in damaged], report)
    return report


def _audit_statistics(store: Store, versions: list[Version], report: VerifyReport) -> None:
    from flywheel.algebra.stats_audit import audit_stats

    total = sum(version.summary.episodes for version in versions)
    with progress_bar(total=total, description="statistics", enabled=store.progress, unit="episode") as advance:
        for version in versions:
            try:
                audit = audit_stats(store, version, advance=advance)
            except InvalidDatasetError as error:  # its rows disagree with its episode table: nothing to compare
                path, _, detail = str(error).partition(": ")
                report.problems.append(Problem(str(version.key), "rows", path, detail))
                continue
            report.audits.append(audit)
            report.problems += [Problem(audit.version, "stats", group.where, group.describe())
                                for group in audit.groups()]


class _Hasher:
    """(sha256, size) of a version file, once per inode (versions share them): with `quick`, from the hash
    state for a file unchanged since it was last found intact; each one read and found intact is remembered."""

    def __init__(self, state: HashState, *, quick: bool, advance) -> None:
        self.state, self.quick, self.advance = state, quick, advance
        self.digests: dict[tuple[int, int], tuple[str, int]] = {}
        self.remembered: set[tuple[int, int]] = set()  # digests taken from the state, not read
        self.unchanged = 0  # version files not read

    def __call__(self, path: Path, expected: FileEntry) -> tuple[str, int]:
        stat = os.stat(path)
        inode = (stat.st_dev, stat.st_ino)
        if inode not in self.digests:
            known = self.state.intact(stat) if self.quick else None
            if known is not None:
                self.digests[inode] = (known, stat.st_size)
                self.remembered.add(inode)
                self.advance(stat.st_size)
            else:
                self.digests[inode] = hash_file(path, progress=self.advance)
                if self.digests[inode] == (expected.sha256, expected.size):
                    self.state.remember(stat, expected.sha256)
                else:
                    self.state.forget(stat)
        self.unchanged += inode in self.remembered
        return self.digests[inode]


def _verify_version(store: Store, version: Version, report: VerifyReport, hasher: _Hasher) -> None:
    label = str(version.key)
    report.versions.append(label)
    folder = store.path(version)
    expected = {entry.path: entry for entry in store.catalog.files(version.key)}
    try:
        present = set(walk_files(folder)) if folder.is_dir() else set()
    except OSError as error:
        report.problems.append(Problem(label, "unreadable", folder.as_posix(), str(error)))
        return
    for relative in sorted(present - expected.keys()):
        report.problems.append(Problem(label, "extra", relative, "not in the manifest"))
    for relative, entry in sorted(expected.items()):
        if relative not in present:
            report.problems.append(Problem(label, "missing", relative))
            continue
        try:
            sha256, size = hasher(folder / relative, entry)
        except OSError as error:
            report.problems.append(Problem(label, "unreadable", relative, error.strerror or str(error)))
            continue
        report.files += 1
        report.bytes += size
        if sha256 != entry.sha256 or size != entry.size:
            report.problems.append(
                Problem(label, "changed", relative, f"sha256 {sha256[:12]} size {size}, expected {entry.sha256[:12]} size {entry.size}")
            )
