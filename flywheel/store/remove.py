"""`datasets rm` and `datasets gc`: remove leaf versions, then free the bodies no version uses."""

from __future__ import annotations

import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

from flywheel.atomic_files import abandoned_partials
from flywheel.errors import ConflictError
from flywheel.lineage import policies_trained_on
from flywheel.policies.registry import PolicyRegistry, folder_bytes
from flywheel.store.hash_state import HashState
from flywheel.store.layout import store_lock
from flywheel.store.records import Version
from flywheel.store.recovery import RecoveryReport, find_leftovers, remove_leftovers
from flywheel.store.relink import RelinkReport, estimate_relink, relink_copies
from flywheel.store.store import Store


def remove_version(store: Store, reference: str, *, policies: PolicyRegistry | None = None,
                   force: bool = False) -> Version:
    """Remove one version that is neither tagged nor a parent of another version, nor (unless `force`) the
    training data of a policy in `policies` or a version an unfinished iterate turn there needs."""
    version = store.resolve(reference)
    store.refuse_if_read_only()  # before what would be refused anyway, which --force could not then lift
    uses = _uses(policies, version) if policies is not None and not force else []
    if uses:
        more = f" (and {len(uses) - 1} more)" if len(uses) > 1 else ""
        raise ConflictError(f"{version.key} is still needed: {uses[0]}{more}; --force removes it all the same "
                            "(lineage then shows it as missing)")
    if version.tags:
        tags = ", ".join(version.tags)
        raise ConflictError(
            f"{version.key} is tagged ({tags}); untag it first: flywheel datasets untag {version.name} {version.tags[0]}"
        )
    with store_lock(store.layout, exclusive=False):
        with store.catalog.transaction():
            children = store.catalog.children(version.key)
            if children:
                raise ConflictError(
                    f"{version.key} is a parent of {', '.join(map(str, children))}; remove those first"
                )
            store.catalog.delete_version(version.key)
        # after the commit: a crash here leaves an uncatalogued folder, which recovery removes
        folder = store.path(version)
        if folder.exists():
            doomed = store.layout.trash / uuid.uuid4().hex
            os.rename(folder, doomed)
            shutil.rmtree(doomed, ignore_errors=True)
        try:
            folder.parent.rmdir()  # the name's folder, once its last version is gone
        except OSError:
            pass
    return version


def _uses(policies: PolicyRegistry, version: Version) -> list[str]:
    """The policies trained on this version and the unfinished iterate turns that read or made it."""
    from flywheel.iteration import unfinished_turns

    uses = [f"{label} was trained on it" for label in policies_trained_on(policies, version)]
    for turn in unfinished_turns(policies.root):
        made = [turn.done.get(stage, {}).get("id") for stage in ("collect", "merge")]
        if version.id in (turn.plan.training_data_id, *made):
            uses.append(f"the unfinished turn {turn.path} uses it (finish it: flywheel iterate {turn.plan.policy})")
    return uses


@dataclass(frozen=True)
class GcReport:
    """What garbage collection removed, or with `dry_run` what it would remove."""

    objects: int
    bytes: int
    cache_entries: int = 0  # derived data (decoded frames) of versions no longer in the catalog
    cache_bytes: int = 0
    partial_files: int = 0  # half-written cache files of writers that were killed (`atomic_files`)
    partial_bytes: int = 0
    relinked: RelinkReport = RelinkReport()  # version files that were copies of their body, linked again
    leftover_paths: tuple[Path, ...] = ()  # writers' unfinished folders and version folders never catalogued
    dry_run: bool = False  # nothing was removed; `relinked` is then an estimate (copies are read when gc runs)

    @property
    def leftovers(self) -> int:
        return len(self.leftover_paths)


@dataclass(frozen=True)
class _Garbage:
    """What a garbage collection finds, before it removes anything."""

    leftovers: RecoveryReport
    stale_cache: list[Path]
    stale_cache_bytes: int
    partials: list[tuple[Path, int]]
    unused: list[tuple[Path, int]]  # stored bodies no catalogued version uses, with their sizes


def collect_garbage(store: Store, *, dry_run: bool = False) -> GcReport:
    """Delete stored bodies that no catalogued version uses, the cache entries of removed versions, and
    crashed writers' leftovers; link version files that became copies of their body (a copied store) again.

    With `dry_run`, remove and link nothing and report what would be done (also on a read-only store)."""
    if not dry_run:
        store.refuse_if_read_only()
    with store_lock(store.layout, exclusive=True):  # so that no live writer's staged folder counts as garbage
        garbage = _find_garbage(store)
        if dry_run:
            relinked = estimate_relink(store)
        else:
            _remove_garbage(store, garbage)
            relinked = relink_copies(store)
            _forget_removed_bodies(store)
    leftovers = (*garbage.leftovers.staged, *garbage.leftovers.orphans)
    return GcReport(objects=len(garbage.unused), bytes=sum(size for _, size in garbage.unused),
                    leftover_paths=leftovers, dry_run=dry_run,
                    cache_entries=len(garbage.stale_cache),
                    cache_bytes=garbage.stale_cache_bytes, relinked=relinked,
                    partial_files=len(garbage.partials), partial_bytes=sum(size for _, size in garbage.partials))


def _find_garbage(store: Store) -> _Garbage:
    catalogued = {version.id for version in store.catalog.versions()}
    used = store.catalog.referenced_hashes()
    unused = [(stored, stored.stat().st_size)
              for bucket in sorted(store.layout.objects.iterdir()) if bucket.is_dir()
              for stored in sorted(bucket.iterdir()) if bucket.name + stored.name not in used]
    stale = [folder for version_id, folder in store.layout.cache_entries() if version_id not in catalogued]
    return _Garbage(leftovers=find_leftovers(store), partials=abandoned_partials(store.layout.cache), unused=unused,
                    stale_cache=stale, stale_cache_bytes=sum(folder_bytes(folder) for folder in stale))


def _remove_garbage(store: Store, garbage: _Garbage) -> None:
    remove_leftovers(garbage.leftovers)
    for folder in garbage.stale_cache:
        shutil.rmtree(folder, ignore_errors=True)
    for path, _ in garbage.partials:
        path.unlink(missing_ok=True)
    for stored, _ in garbage.unused:
        stored.unlink(missing_ok=True)
    for bucket in store.layout.objects.iterdir():
        try:
            bucket.rmdir()  # only once empty
        except OSError:
            pass


def _forget_removed_bodies(store: Store) -> None:
    """Keep the hash state to the bodies still stored (after relinking, which may have swapped some)."""
    kept = set()
    for bucket in store.layout.objects.iterdir():
        for stored in bucket.iterdir():
            stat = stored.stat()
            kept.add((stat.st_dev, stat.st_ino))
    state = HashState.of(store)
    if state.keep_only(kept):
        state.save()
