"""`datasets du`: how much each version holds, how much of it no other version shares, and the store's total."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from flywheel.policies.registry import folder_bytes
from flywheel.store.hash_state import FILE_NAME as HASH_STATE
from flywheel.store.layout import store_lock
from flywheel.store.records import VersionKey
from flywheel.store.relink import copied_bytes
from flywheel.store.store import Store


@dataclass(frozen=True)
class VersionUsage:
    """One version's bytes: all its files, and those no other version uses (what `rm` then `gc` would free)."""

    key: VersionKey
    bytes: int
    unique_bytes: int
    tags: tuple[str, ...]


@dataclass(frozen=True)
class UsageReport:
    """Per-version usage, with the store's totals: bytes in versions, distinct bodies kept, and unused bodies."""

    versions: list[VersionUsage]
    version_bytes: int  # every version's files counted in full
    stored_bytes: int  # the distinct bodies versions use, each once
    unused_bytes: int  # bodies no version uses any more (`flywheel datasets gc` frees them)
    cache_bytes: int = 0  # derived data (decoded frames for training, statistics summaries), all of it
    stale_cache_bytes: int = 0  # of that, of versions no longer in the catalog (gc frees it too)
    copied_bytes: int = 0  # version files that are copies of their body, not links to it (gc links them again)


def disk_usage(store: Store, name: str | None = None) -> UsageReport:
    """Usage of every version (of `name`, if given) and of the whole store."""
    every = store.catalog.versions()
    manifests = {version.key: store.catalog.files(version.key) for version in every}
    bodies = {key: {entry.sha256: entry.size for entry in entries} for key, entries in manifests.items()}
    users = Counter(sha256 for held in bodies.values() for sha256 in held)
    sizes = {sha256: size for held in bodies.values() for sha256, size in held.items()}
    shown = store.versions(name) if name is not None else every
    rows = [VersionUsage(v.key, v.bytes, sum(size for sha256, size in bodies[v.key].items() if users[sha256] == 1),
                         v.tags) for v in shown]
    unused = 0
    with store_lock(store.layout, exclusive=False):  # gc, which removes and relinks bodies, waits
        copies = copied_bytes(store, manifests)
        for bucket in store.layout.objects.iterdir() if store.layout.objects.exists() else ():
            for body in bucket.iterdir():
                if bucket.name + body.name not in sizes:
                    unused += body.stat().st_size
    catalogued = {v.id for v in every}
    cached = [(version_id in catalogued, folder_bytes(folder)) for version_id, folder in store.layout.cache_entries()]
    state = store.layout.cache / HASH_STATE  # which bodies were last found intact: one row per body
    return UsageReport(rows, sum(v.bytes for v in every), sum(sizes.values()), unused,
                       cache_bytes=sum(size for _, size in cached) + (state.stat().st_size if state.is_file() else 0),
                       stale_cache_bytes=sum(size for kept, size in cached if not kept), copied_bytes=copies)
