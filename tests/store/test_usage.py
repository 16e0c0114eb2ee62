"""`datasets du`: per-version bytes, the bytes only a version holds, and the store's totals."""

from flywheel.store.remove import collect_garbage, remove_version
from flywheel.store.usage import disk_usage


def _on_disk(store) -> int:
    return sum(p.stat().st_size for p in store.layout.objects.rglob("*") if p.is_file())


def test_only_here_is_what_rm_then_gc_frees(algebra_store, cli):
    from flywheel.algebra.merge import merge_versions

    store = algebra_store
    merge_versions(store, ["D_a", "D_b"], into="D_ab")
    report = disk_usage(store)
    by_key = {str(v.key): v for v in report.versions}
    assert list(by_key) == ["D_a@v1", "D_ab@v1", "D_b@v1"]
    assert report.version_bytes == sum(v.bytes for v in report.versions)
    assert report.stored_bytes == _on_disk(store) < report.version_bytes and report.unused_bytes == 0
    merged = by_key["D_ab@v1"]
    assert 0 < merged.unique_bytes < merged.bytes  # it links its parents' videos and D_a's data file
    remove_version(store, "D_ab")
    assert disk_usage(store).unused_bytes == merged.unique_bytes
    assert collect_garbage(store).bytes == merged.unique_bytes
    after = disk_usage(store, "D_a")
    assert [str(v.key) for v in after.versions] == ["D_a@v1"] and after.unused_bytes == 0
    assert after.versions[0].unique_bytes > by_key["D_a@v1"].unique_bytes  # what it shared with D_ab is its own now
    code, out, _ = cli("--store", str(store.root), "datasets", "du", "D_b")
    assert code == 0 and out.splitlines()[1].startswith("D_b@v1") and "0 B unused" in out


def test_gc_frees_the_frames_decoded_for_versions_no_longer_stored(algebra_store, cli):
    from flywheel.algebra.source import SourceVersion
    from flywheel.train.frames import cached_frames

    store = algebra_store
    summaries = dict(store.layout.cache_entries())  # each added version's statistics summary
    assert set(summaries) == {store.resolve("D_a").id, store.resolve("D_b").id}
    for name in ("D_a", "D_b"):  # what training decodes once per version and keeps
        version = store.resolve(name)
        cached_frames(SourceVersion(store, version), "observation.images.wrist", size=16, cache_root=store.cache,
                      cache_id=version.id)
    frames = [entry for entry in store.layout.cache_entries() if entry[1] not in summaries.values()]
    (kept, _), (gone, gone_folder) = sorted(frames, key=lambda e: e[0] != store.resolve("D_a").id)
    gone_bytes = sum(p.stat().st_size for folder in (gone_folder, summaries[gone])
                     for p in folder.rglob("*") if p.is_file())
    assert kept == store.resolve("D_a").id and gone == store.resolve("D_b").id and gone_bytes > 0
    remove_version(store, "D_b")
    usage = disk_usage(store)
    assert usage.stale_cache_bytes == gone_bytes < usage.cache_bytes
    code, out, _ = cli("--store", str(store.root), "datasets", "du")
    assert code == 0 and "of them of removed versions (gc frees those)" in out
    report = collect_garbage(store)  # the frames stayed behind every rm and gc before
    assert (report.cache_entries, report.cache_bytes) == (2, gone_bytes) and not gone_folder.exists()
    assert [version_id for version_id, _ in store.layout.cache_entries()] == [kept, kept]
    assert disk_usage(store).stale_cache_bytes == 0
    state = store.layout.cache / "hashed.sqlite"  # what the commits found intact, counted with the cache
    kept_bytes = sum(p.stat().st_size for _, folder in store.layout.cache_entries() for p in folder.rglob("*")
                     if p.is_file())
    assert state.is_file() and disk_usage(store).cache_bytes == kept_bytes + state.stat().st_size
