"""`flywheel datasets verify/repair/rm/gc/recover/du/lineage`: keeping a store intact, lean and explained."""

from __future__ import annotations

from flywheel.cli.commands.repair import add_repair_verb
from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, human_bytes, table, version_json
from flywheel.errors import IntegrityError


def add_maintenance_verbs(verb) -> None:
    verify = verb("verify", "re-hash versions; list changed, missing or extra files, and with --stats every "
                  "statistic that is not the frames' (non-zero exit on any)",
                  "flywheel datasets verify D_uni --stats", run_verify, True)
    verify.add_argument("references", metavar="REF", nargs="*", help="versions to check (default: all)")
    verify.add_argument("--stats", action="store_true", help="also recompute each version's statistics from its "
                        "frames and list every stored one (stats.json, per episode) that differs")
    verify.add_argument("--quick", action="store_true", help="read only files changed (inode, size, modification "
                        "time) since they were last found intact; a change that keeps all three is missed")
    add_repair_verb(verb)

    rm = verb("rm", "remove a version that is untagged, no other version's parent, no policy's training data and "
              "not needed by an unfinished iterate turn (its number is never reused)",
              "flywheel datasets rm D_uni@v1 && flywheel datasets gc", run_rm, True)
    rm.add_argument("reference", metavar="REF")
    rm.add_argument("--force", action="store_true", help="remove it even though a policy was trained on it or an "
                    "unfinished iterate turn needs it")

    gc = verb("gc", "free stored bytes that no version uses, and clean crashed writers' leftovers",
              "flywheel datasets gc --dry-run", run_gc, True)
    gc.add_argument("--dry-run", action="store_true", help="say what gc would free and remove, removing nothing")

    verb("recover", "register the finished episodes of collection sessions whose process died (what the next "
         "collect does first), collecting nothing", "flywheel datasets recover --json", run_recover, True)

    du = verb("du", "bytes per version, those no other version shares (what rm then gc frees), and the store's total",
              "flywheel datasets du D_uni", run_du, True)
    du.add_argument("name", metavar="NAME", nargs="?", help="one dataset's versions (default: all)")

    lineage = verb("lineage", "the tree of versions and policies a version came from (or, with --down, led to)",
                   "flywheel datasets lineage D_uni_1 --down", run_lineage, True)
    lineage.add_argument("reference", metavar="REF")
    lineage.add_argument("--down", action="store_true",
                         help="descendants: versions derived from it, policies trained on it, what they collected")


def run_verify(ctx: Context) -> int:
    from flywheel.store.repair import DAMAGE
    from flywheel.store.verify import verify

    report = verify(ctx.store, ctx.args.references, stats=ctx.args.stats, quick=ctx.args.quick)
    data = {
        "ok": report.ok,
        "versions": report.versions,
        "files": report.files,
        "bytes": report.bytes,
        "unchanged": report.unchanged,
        "problems": [{"version": p.version, "kind": p.kind, "path": p.path, "detail": p.detail} for p in report.problems],
        **({"stats": [_audit_json(audit) for audit in report.audits]} if ctx.args.stats else {}),
    }

    def human() -> None:
        for p in report.problems:
            detail = f": {p.detail}" if p.detail else ""
            print(f"{p.kind:10s} {p.version}  {p.path}{detail}")
        checked = f"; statistics of {len(report.audits)} against their frames" if ctx.args.stats else ""
        state = "ok" if report.ok else f"{len(report.problems)} problem(s)"
        unread = f" ({report.unchanged} unchanged since last found intact, not read)" if ctx.args.quick else ""
        print(f"verified {len(report.versions)} version(s), {report.files} files, {human_bytes(report.bytes)}"
              f"{unread}{checked}: {state}")
        if any(p.kind in DAMAGE for p in report.problems):
            print("`flywheel datasets repair` restores damaged and missing files from an intact copy (this store's, "
                  "or another store's with --from)")
        for audit in (audit for audit in report.audits if not audit.ok):
            name = audit.version.partition("@")[0]
            print(f"`flywheel restat {audit.version} --into {name}` writes a version whose statistics are its "
                  "frames'")

    ctx.emit(data, human)
    if not report.ok:
        raise IntegrityError(f"verify found {len(report.problems)} problem(s) in {ctx.store.root}", ) from None
    return 0


def _audit_json(audit) -> dict:
    def deviation(d) -> dict:
        return {"feature": d.feature, "stat": d.stat, "element": d.element, "stored": d.stored, "frames": d.frames,
                **({"episode": d.episode} if d.episode is not None else {})}

    return {"version": audit.version, "ok": audit.ok, "numeric": audit.numeric, "cameras": audit.cameras,
            "episodes": audit.episodes, "frames": audit.frames,
            "deviations": [deviation(d) for d in audit.deviations],
            "episode_deviations": [{"feature": g.feature, "stat": g.stat, "episodes": g.episodes,
                                    "worst": deviation(g.worst)} for g in audit.episode_deviations]}


def run_rm(ctx: Context) -> int:
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.store.remove import remove_version

    version = remove_version(ctx.store, ctx.args.reference, policies=PolicyRegistry(ctx.config.policies_root),
                             force=ctx.args.force)
    ctx.emit({"removed": str(version.key), "id": version.id},
             lambda: print(f"removed {version.key}; `flywheel datasets gc` frees bytes no other version uses"))
    return 0


def run_gc(ctx: Context) -> int:
    from flywheel.store.remove import collect_garbage

    report = collect_garbage(ctx.store, dry_run=ctx.args.dry_run)
    relinked = report.relinked
    ctx.emit({"dry_run": report.dry_run, "objects": report.objects, "bytes": report.bytes,
              "leftovers": report.leftovers, "leftover_paths": [str(path) for path in report.leftover_paths],
              "cache_entries": report.cache_entries, "cache_bytes": report.cache_bytes,
              "partial_files": report.partial_files, "partial_bytes": report.partial_bytes,
              "relinked_files": relinked.files, "relinked_bytes": relinked.freed_bytes,
              "changed_copies": [str(path) for path in relinked.changed]},
             lambda: _print_gc(report))
    return 0


def _print_gc(report) -> None:
    freed, removed = ("would free", "would remove") if report.dry_run else ("freed", "removed")
    cache = (f"; {human_bytes(report.cache_bytes)} of cached frames and statistics of {report.cache_entries} "
             "removed version(s)" if report.cache_entries else "")
    print(f"{freed} {human_bytes(report.bytes)} in {report.objects} stored file(s){cache}; "
          f"{removed} {report.leftovers} leftover(s)")
    if report.dry_run:
        for path in report.leftover_paths:
            print(f"  leftover: {path}")
    if report.partial_files:
        print(f"{removed} {report.partial_files} half-written cache file(s) of killed writers, "
              f"{human_bytes(report.partial_bytes)}")
    relinked = report.relinked
    if relinked.files and report.dry_run:
        print(f"would link {relinked.files} version file(s) that are copies of their stored body again (the store "
              f"was copied without its hard links), freeing {human_bytes(relinked.freed_bytes)} if their bytes "
              "check out (gc reads them first)")
    elif relinked.files:
        print(f"linked {relinked.files} version file(s) that were copies of their stored body again "
              f"(the store was copied without its hard links), freeing {human_bytes(relinked.freed_bytes)}")
    for path in relinked.changed:
        print(f"left {path} as it is: its bytes are not the recorded content (`flywheel datasets verify` "
              "lists what changed)")
    if report.dry_run:
        print("nothing was removed (`flywheel datasets gc` does it)")


def run_recover(ctx: Context) -> int:
    from flywheel.rig.journal import recover_sessions, sessions_on_disk

    made = recover_sessions(ctx.store)
    running = sum(session.running for session in sessions_on_disk(ctx.store))

    def human() -> None:
        for result in made:
            version = result.version
            print(f"registered {version.summary.episodes} episode(s) of an interrupted session as {version.key} "
                  f"({version.id[:SHORT_ID]})")
        if not made:
            print("no interrupted session to register")
        if running:
            print(f"{running} session(s) still running: each registers its own episodes when it ends")

    ctx.emit({"registered": [version_json(r.version, ctx.store.path(r.version)) for r in made], "running": running},
             human)
    return 0


def run_lineage(ctx: Context, *, policy: bool = False) -> int:
    from flywheel.lineage import lineage
    from flywheel.policies.registry import PolicyRegistry

    tree = lineage(ctx.store, PolicyRegistry(ctx.config.policies_root), ctx.args.reference, policy=policy,
                   descendants=ctx.args.down)
    ctx.emit(tree.to_json(), lambda: print("\n".join(tree.lines())))
    return 0


def run_du(ctx: Context) -> int:
    from flywheel.store.usage import disk_usage

    report = disk_usage(ctx.store, ctx.args.name)
    data = {"versions": [{"version": str(v.key), "bytes": v.bytes, "unique_bytes": v.unique_bytes, "tags": list(v.tags)}
                         for v in report.versions],
            "version_bytes": report.version_bytes, "stored_bytes": report.stored_bytes,
            "unused_bytes": report.unused_bytes, "cache_bytes": report.cache_bytes,
            "stale_cache_bytes": report.stale_cache_bytes, "copied_bytes": report.copied_bytes,
            "frame_cache_limit": ctx.store.frame_cache_limit}

    def human() -> None:
        rows = [(str(v.key), human_bytes(v.bytes), human_bytes(v.unique_bytes), ",".join(v.tags) or "-")
                for v in report.versions]
        print(table(rows, ("VERSION", "SIZE", "ONLY HERE", "TAGS")))
        print(f"store: {human_bytes(report.version_bytes)} in versions, {human_bytes(report.stored_bytes)} stored "
              f"(each body once), {human_bytes(report.unused_bytes)} unused (`flywheel datasets gc` frees it)")
        if report.copied_bytes:
            print(f"copies: {human_bytes(report.copied_bytes)} more on disk, in version files that are copies of "
                  "their stored body instead of links to it (the store was copied without its hard links: "
                  "`flywheel datasets gc` links them again)")
        if report.cache_bytes:
            print(f"cache: {human_bytes(report.cache_bytes)} derived (frames decoded for training, summaries for "
                  "statistics), "
                  f"{human_bytes(report.stale_cache_bytes)} of them of removed versions (gc frees those)"
                  + (f"; training keeps its decoded frames under {human_bytes(ctx.store.frame_cache_limit)} "
                     "(cache.frames_limit)" if ctx.store.frame_cache_limit is not None else ""))

    ctx.emit(data, human)
    return 0
