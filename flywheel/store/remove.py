"""`datasets rm` and `datasets gc`: remove leaf versions, then free the bodies no version uses."""

from __future__ import annotations

import os
import shutil
import uuid
from dataclasses import dataclass

from flywheel.atomic_files import abandoned_partials
from flywheel.errors import ConflictError
from flywheel.lineage import policies_trained_on
from flywheel.policies.registry import PolicyRegistry, folder_bytes
from flywheel.store.hash_state import HashState
from flywheel.store.layout import store_lock
from flywheel.store.records import Version
from flywheel.store.recovery import recover
from flywheel.store.relink import RelinkReport, relink_copies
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
    """What garbage collection removed."""

    objects: int
    bytes: int
    leftovers: int
    cache_entries: int = 0  # derived data (decoded frames) of versions no longer in the catalog
    cache_bytes: int = 0
    partial_files: int = 0  # half-written cache files of writers that were killed (`atomic_files`)
    partial_bytes: int = 0
    relinked: RelinkReport = RelinkReport()  # version files that were copies of their body, linked again


def collect_garbage(store: Store) -> GcReport:
    """Delete stored bodies that no catalogued version uses, the cache entries of removed versions, and
    crashed writers' leftovers; link version files that became copies of their body (a copied store) again."""
    store.refuse_if_read_only()
    with store_lock(store.layout, exclusive=True):
        recovered = recover(store)
        catalogued = {version.id for version in store.catalog.versions()}
        stale = [folder for version_id, folder in store.layout.cache_entries() if version_id not in catalogued]
        cache_bytes = sum(folder_bytes(folder) for folder in stale)
        for folder in stale:
            shutil.rmtree(folder, ignore_errors=True)
        partials = abandoned_partials(store.layout.cache)
        for path, _ in partials:
            path.unlink(missing_ok=True)
        used = store.catalog.referenced_hashes()
        count = freed = 0
        for bucket in sorted(store.layout.objects.iterdir()):
            for stored in sorted(bucket.iterdir()):
                if bucket.name + stored.name in used:
                    continue
                size = stored.stat().st_size
                stored.unlink()
                count += 1
                freed += size
            try:
                bucket.rmdir()
            except OSError:
                pass
        relinked = relink_copies(store)
        _forget_removed_bodies(store)
    return GcReport(objects=count, bytes=freed, leftovers=len(recovered.staged) + len(recovered.orphans),
                    cache_entries=len(stale), cache_bytes=cache_bytes, relinked=relinked,
                    partial_files=len(partials), partial_bytes=sum(size for _, size in partials))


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
