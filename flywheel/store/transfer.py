"""`datasets push` / `pull`: copy versions, with the history they were derived from, between two stores.

A version travels as it is: the same name, sequence number, id, lineage (operation, parameters, user,
time) and episode records, so `D_uni@v3` and its id mean the same bytes in both stores. Its ancestors
travel with it, parents first, because lineage links versions inside one store; a merged version shares
most file bodies with its parents, and a body the receiving store already holds is linked, not copied.
Every body is hashed as it is copied and must match the manifest. Each version is committed atomically,
so an interrupted transfer leaves complete versions only, and running it again copies the rest.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Hashable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from flywheel.algebra.summary_cache import copy_summaries
from flywheel.disk_space import writing_into
from flywheel.errors import ConflictError, IntegrityError, NotFoundError, UsageError
from flywheel.progress import progress_bar
from flywheel.store.layout import StoreLayout, store_lock
from flywheel.store.patterns import expand_patterns
from flywheel.store.records import Version, VersionKey
from flywheel.store.staging import commit, staging
from flywheel.store.store import Store
from flywheel.store.tag import tag_version

Node = TypeVar("Node", bound=Hashable)


@dataclass
class TransferReport:
    """What a transfer did: versions created in the receiving store, versions it already held, bytes moved."""

    copied: list[VersionKey] = field(default_factory=list)
    present: list[VersionKey] = field(default_factory=list)
    renumbered: dict[VersionKey, VersionKey] = field(default_factory=dict)  # here -> there, under `renumber`
    bytes_copied: int = 0
    bytes_linked: int = 0  # bodies linked, not copied: held there before, or copied for an earlier version
    tagged: list[tuple[VersionKey, str]] = field(default_factory=list)  # tags set there (under `tags`)


def ancestry_order(roots: Iterable[Node], parents: Callable[[Node], Sequence[Node]]) -> list[Node]:
    """`roots` and all their ancestors, each once, every parent before its children."""
    ordered: list[Node] = []
    placed: set[Node] = set()
    for root in roots:
        stack: list[tuple[Node, bool]] = [(root, False)]
        while stack:  # iterative post-order: long histories do not reach the recursion limit
            node, expanded = stack.pop()
            if node in placed:
                continue
            if expanded:
                placed.add(node)
                ordered.append(node)
                continue
            stack.append((node, True))
            stack.extend((parent, False) for parent in reversed(parents(node)) if parent not in placed)
    return ordered


def is_store(root: Path, *, create: bool) -> bool:
    """Whether `root` holds a store; False for a new or empty folder that may become one (only when `create`,
    pushing, not pulling); anything else is refused."""
    root = Path(root).expanduser().absolute()
    if StoreLayout(root).catalog.is_file():
        return True
    if root.exists() and not root.is_dir():
        raise UsageError(f"{root}: a file, not a Flywheel store; give a store's folder")
    if not create:
        raise NotFoundError(f"{root}: no Flywheel store there (no .flywheel/catalog.sqlite); check the path")
    if root.exists() and any(root.iterdir()):
        raise UsageError(f"{root}: a folder that is not a Flywheel store and not empty; push to a store or a new folder")
    return False


def open_remote(root: Path, *, create: bool, progress: bool = False) -> Store:
    """The store at `root`; a new or empty folder becomes one only when `create` (pushing, not pulling)."""
    is_store(root, create=create)
    return Store.open(Path(root).expanduser().absolute(), progress=progress)


@contextmanager
def remote_store(root: Path, *, create: bool, dry_run: bool = False, progress: bool = False) -> Iterator[Store]:
    """`open_remote` for one transfer; a dry run against a folder that is no store yet sees an empty store
    and creates nothing."""
    if dry_run and not is_store(root, create=create):
        with tempfile.TemporaryDirectory(prefix="flywheel-dry-run-") as scratch, Store.open(Path(scratch)) as empty:
            yield empty
        return
    with open_remote(root, create=create, progress=progress) as store:
        yield store


def transfer(source: Store, target: Store, references: Sequence[str], *, renumber: bool = False,
             dry_run: bool = False, tags: bool = False) -> TransferReport:
    """Copy the versions `references` name in `source` (name patterns matched against its names), and their
    ancestors, into `target`.

    A sequence number that `target` already uses for other content is a divergence: refused, before anything
    is copied, unless `renumber`, which gives such versions the next free number there. With `tags` the
    versions' tags are set there too; a tag there that names another version is refused before anything
    is copied. With `dry_run` the report says what would be copied, linked and tagged, and nothing is
    written."""
    if source.root == target.root:
        raise UsageError(f"{source.root} is both ends of the transfer; push to or pull from another store")
    if not references:
        raise UsageError("name at least one version to transfer (NAME, NAME@v3, NAME@<tag>)")
    report = TransferReport()
    with store_lock(source.layout, exclusive=False):  # the source's gc waits until its bodies are read
        known = {version.key: version for version in (source.resolve(reference)
                                                      for reference in expand_patterns(source, references))}
        parents: dict[VersionKey, list[Version]] = {}

        def parent_keys(key: VersionKey) -> list[VersionKey]:
            parents[key] = _parents(source, known[key])
            known.update((parent.key, parent) for parent in parents[key])
            return [parent.key for parent in parents[key]]

        history = [known[key] for key in ancestry_order(list(known), parent_keys)]
        placement = _place(target, history, renumber=renumber, report=report)
        wanted = _tags_to_set(target, history) if tags else []
        if dry_run:
            _preview(source, target, history, placement, report)
            report.tagged = [(report.renumbered.get(version.key, version.key), tag) for version, tag in wanted]
            return report
        total = sum(version.bytes for version in history if version.key not in report.present)
        with progress_bar(total=total, description=f"copying into {target.root.name}",
                          enabled=source.progress or target.progress) as advance, \
                writing_into(target.root, doing="copying versions into it"):
            for version in history:
                if version.key in report.present:
                    continue
                there = _copy(source, target, version, seq=placement[version.key],
                              parents=[_counterpart(target, parent, report) for parent in parents[version.key]],
                              report=report, advance=advance)
                report.copied.append(version.key)
                if there.key != version.key:
                    report.renumbered[version.key] = there.key
        for version, tag in wanted:
            there = _counterpart(target, version, report)
            tag_version(target, str(there.key), tag)
            report.tagged.append((there.key, tag))
    return report


def _tags_to_set(target: Store, history: Sequence[Version]) -> list[tuple[Version, str]]:
    """The history's tags that `target` lacks; a tag there on other content is a ConflictError."""
    wanted = []
    for version in history:
        for tag in version.tags:
            held = target.catalog.by_tag(version.name, tag)
            if held is None:
                wanted.append((version, tag))
            elif held.id != version.id:
                raise ConflictError(f"tag {version.name}@{tag} in {target.root} names {held.key} (id {held.id[:12]}), "
                                    f"here {version.key} (id {version.id[:12]}); move one of them "
                                    "(`flywheel datasets tag`), or transfer without --tags")
    return wanted


def _preview(source: Store, target: Store, history: Sequence[Version], placement: dict[VersionKey, int | None],
             report: TransferReport) -> None:
    """Fill `report` as the transfer would, writing nothing: bodies a version before it brings count as held."""
    held: set[str] = set()
    numbers = {version.name: {v.seq for v in target.catalog.versions(version.name)} | set(target.catalog.retired(version.name))
               for version in history}
    for version in history:
        if version.key in report.present:
            continue
        seq = placement[version.key]
        if seq is None:  # the next free number at its turn, as the commit will take it
            seq = max(numbers[version.name], default=0) + 1
            report.renumbered[version.key] = VersionKey(version.name, seq)
        numbers[version.name].add(seq)
        report.copied.append(version.key)
        for entry in source.catalog.files(version.key):
            if entry.sha256 in held or target.layout.object_path(entry.sha256).is_file():
                report.bytes_linked += entry.size
            else:
                held.add(entry.sha256)
                report.bytes_copied += entry.size


def _parents(store: Store, version: Version) -> list[Version]:
    found = []
    for parent in version.parents:
        stored = store.catalog.by_seq(parent.key.name, parent.key.seq)
        if stored is None or stored.id != parent.id:
            raise IntegrityError(f"{store.root}: {version.key}'s parent {parent.key} is missing; "
                                 "run `flywheel datasets verify` there")
        found.append(stored)
    return found


def _place(target: Store, history: Sequence[Version], *, renumber: bool, report: TransferReport) -> dict[VersionKey, int | None]:
    """Where each version not yet in `target` goes: its own number, or None (the next free one) when renumbered;
    those already there are listed in `report`."""
    placement: dict[VersionKey, int | None] = {}
    for version in history:
        held = target.catalog.by_id(version.name, version.id)
        if held is not None:
            report.present.append(version.key)
            if held.key != version.key:
                report.renumbered[version.key] = held.key
            continue
        occupant = target.catalog.by_seq(version.name, version.seq)
        other = occupant.id if occupant is not None else target.catalog.retired(version.name).get(version.seq)
        if other is not None and other != version.id:  # a removed version's number stays its own
            if not renumber:
                held_as = "is" if occupant is not None else "was (removed since)"
                raise ConflictError(
                    f"{version.key} in {target.root} {held_as} other content (id {other[:12]}, this one "
                    f"{version.id[:12]}): the two stores' histories of {version.name} diverge; pass --renumber to "
                    "give it the next free number there")
            placement[version.key] = None
        else:
            placement[version.key] = version.seq
    return placement


def _counterpart(target: Store, version: Version, report: TransferReport) -> Version:
    key = report.renumbered.get(version.key, version.key)
    found = target.catalog.by_seq(key.name, key.seq)
    assert found is not None and found.id == version.id, f"{version.key} should be in {target.root} by now"
    return found


def _copy(source: Store, target: Store, version: Version, *, seq: int | None, parents: Sequence[Version],
          report: TransferReport, advance) -> Version:
    """Stage `version`'s files in `target` (linking bodies it holds, copying and checking the rest), commit."""
    folder = source.path(version)
    with staging(target) as area:
        for entry in source.catalog.files(version.key):
            held = target.layout.object_path(entry.sha256)
            if held.is_file() and held.stat().st_size == entry.size:
                area.link(entry)
                report.bytes_linked += entry.size
                advance(entry.size)
            else:
                try:
                    area.ingest(folder / entry.path, entry.path, advance=advance, expected=entry.sha256)
                except FileNotFoundError:
                    raise IntegrityError(f"{folder / entry.path}: missing from the store; run `flywheel datasets "
                                         f"verify {version.key}` there") from None
                report.bytes_copied += entry.size
        result = commit(target, area, version.name, summary=version.summary,
                        episodes=source.catalog.episodes(version.key), lineage=version.lineage, parents=parents,
                        seq=seq)
    if result.version.id != version.id:  # the same bodies under the same paths: the manifest hashes alike
        raise IntegrityError(f"{version.key} arrived in {target.root} as {result.version.id[:12]}, not {version.id[:12]}")
    copy_summaries(source, target, version)  # derived, checked there against the version's stats.json before use
    return result.version
