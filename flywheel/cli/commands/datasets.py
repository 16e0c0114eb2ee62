"""`flywheel datasets ...`: the versioned dataset store."""

from __future__ import annotations

from pathlib import Path

from flywheel.cli.commands.repair import add_repair_verb
from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, describe_version, human_bytes, table, version_json
from flywheel.errors import IntegrityError
from flywheel.cli.parsing import add_command, add_group
from flywheel.cli.transfer import PREPOSITIONS, add_transfer_arguments, other_end, print_copied, summary_verb
from flywheel.store.records import success_counts


def register(subparsers, common) -> None:
    _, verbs = add_group(subparsers, "datasets", help="manage versioned datasets",
                         example="flywheel datasets show D_uni@v2 --json", common=common)

    def verb(name, help, example, handler, json_output=False):
        parser = add_command(verbs, name, help=help, example=example, common=common, json_output=json_output)
        parser.set_defaults(handler=handler)
        return parser

    _add_version_verbs(verb)
    _add_maintenance_verbs(verb)
    _add_transfer_verbs(verb)


def _add_version_verbs(verb) -> None:
    add = verb("add", "validate a LeRobot v3.0 dataset folder (a v2.1 one is converted by LeRobot's converter, "
               "the folder left as it is) and register it as NAME's next version",
               "flywheel datasets add D_uni ./recordings/d_uni -m 'first 100 demos' --tag baseline", run_add, True)
    add.add_argument("name", metavar="NAME")
    add.add_argument("path", metavar="PATH", type=Path)
    add.add_argument("-m", "--message", default="", help="why this version exists")
    add.add_argument("--tag", action="append", default=[], metavar="TAG", help="tag the new version (repeatable)")

    verb("list", "list datasets with their latest version", "flywheel datasets list --json", run_list, True)

    show = verb("show", "describe one version", "flywheel datasets show D_uni@v2", run_show, True)
    show.add_argument("reference", metavar="REF", help="NAME, NAME@v3, NAME@<id prefix> or NAME@<tag>")

    log = verb("log", "the versions of a dataset, newest first", "flywheel datasets log D_uni", run_log, True)
    log.add_argument("name", metavar="NAME")

    tag = verb("tag", "point a tag at a version (tags move; versions never change)",
               "flywheel datasets tag D_uni@v2 baseline", run_tag, True)
    tag.add_argument("reference", metavar="REF")
    tag.add_argument("tag", metavar="TAG")

    untag = verb("untag", "remove a tag", "flywheel datasets untag D_uni baseline", run_untag, True)
    untag.add_argument("name", metavar="NAME")
    untag.add_argument("tag", metavar="TAG")

    stats = verb("stats", "a version's stored statistics (what normalisation reads), element by element, by "
                 "joint name", "flywheel datasets stats D_uni --feature observation.state", run_stats, True)
    stats.add_argument("reference", metavar="REF")
    stats.add_argument("--feature", action="append", default=[], metavar="FEATURE",
                       help="only this feature (repeatable; default: all but LeRobot's positional columns)")
    stats.add_argument("--positional", action="store_true",
                       help="also LeRobot's positional columns (index, episode_index, task_index, ...)")

    path = verb("path", "print the folder of a version, to hand to LeRobot",
                "lerobot-train --dataset.root=$(flywheel datasets path D_uni) --dataset.repo_id=local/D_uni ...", run_path)
    path.add_argument("reference", metavar="REF")

    export = verb("export", "copy a version to a plain, self-contained LeRobot dataset folder",
                  "flywheel datasets export D_uni@v2 /tmp/d_uni_v2", run_export, True)
    export.add_argument("reference", metavar="REF")
    export.add_argument("directory", metavar="DIR", type=Path)


def _add_maintenance_verbs(verb) -> None:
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


def _add_transfer_verbs(verb) -> None:
    for direction, preposition in PREPOSITIONS.items():
        other = "another store (a shared mount, a training machine's)" if direction == "push" else "another store"
        move = verb(direction, f"copy versions, with the history they came from, {preposition} {other}",
                    f"flywheel datasets {direction} D_uni@v3 --{preposition} /mnt/team/flywheel", run_transfer, True)
        add_transfer_arguments(move, direction, other="store", setting="remote.path",
                               refs_help="versions to copy (their ancestors come along)"
                               + (", named in the other store" if direction == "pull" else ""))
        move.add_argument("--tags", action="store_true",
                          help="set the versions' tags there too (a tag there on other content is refused)")
        move.add_argument("--dry-run", action="store_true", help="say what would be copied and linked; write nothing")


def run_add(ctx: Context) -> int:
    from flywheel.algebra.stats_check import quantiles_missing, quantiles_off, std_mismatches
    from flywheel.store.add import add_dataset

    result = add_dataset(ctx.store, ctx.args.name, ctx.args.path, message=ctx.args.message,
                         tags=ctx.args.tag, user=ctx.config.user)
    version = result.version
    mismatches = std_mismatches(ctx.store, version) if result.created else []
    averaged = quantiles_off(ctx.store, version) if result.created else []
    without = quantiles_missing(ctx.store, version) if result.created else []
    converted = version.lineage.params.get("converted_from")
    data = {**version_json(version, ctx.store.path(version)), "new_version": result.created,
            "std_mismatches": [m._asdict() for m in mismatches], "quantiles_off": averaged,
            "quantiles_missing": without}

    def human() -> None:
        if result.created:
            print(f"added {version.key} ({version.id[:SHORT_ID]}): {version.summary.episodes} episodes, "
                  f"{version.summary.frames} frames, {human_bytes(version.bytes)}"
                  + (f", converted from LeRobot {converted} by LeRobot's converter ({ctx.args.path} is unchanged)"
                     if converted else ""))
            if version.lineage.params.get("source") != str(ctx.args.path.absolute()):
                print(f"  from LeRobot's cache: {version.lineage.params['source']}")
            if mismatches:  # the folder is kept as it is; a derived version writes the frames' own
                print(f"  {std_note(version, mismatches, way_out=not (averaged or without))}")
            if averaged:
                print(f"  {quantiles_note(version, averaged)}")
            if without:
                print(f"  {missing_quantiles_note(version, without)}")
        else:
            print(f"unchanged: {ctx.args.path} is identical to {version.key} ({version.id[:SHORT_ID]}); nothing added")

    ctx.emit(data, human)
    return 0


def std_note(version, mismatches, *, way_out: bool = True) -> str:
    """The note on a version whose stats.json std is not its frames' (`stats_check`), and the way out."""
    more = f" and {len(mismatches) - 1} more" if len(mismatches) > 1 else ""
    return (f"note: its stats.json std is not its frames' for {mismatches[0].describe()}{more} (summed in "
            f"float32, as LeRobot does; normalisation divides by it)" + (f": {restat_hint(version)}" if way_out else ""))


def quantiles_note(version, features: list[str]) -> str:
    """The note on a version whose stats.json quantiles are not its frames' (`stats_check.quantiles_off`)."""
    return (f"note: its stats.json quantiles are not its frames' for {_some(features)} (LeRobot's aggregation "
            f"averages its episodes'; normalising by quantiles reads them): {restat_hint(version)}")


def missing_quantiles_note(version, features: list[str]) -> str:
    """The note on a version whose stats.json keeps no quantiles (`stats_check.quantiles_missing`)."""
    return (f"note: its stats.json has no quantiles for {_some(features)} (LeRobot v2.1 kept none, nor do its "
            f"conversions; normalising by quantiles, as π0.5 does, reads them): {restat_hint(version)}")


def _some(features: list[str]) -> str:
    return ", ".join(features[:3]) + (f" and {len(features) - 3} more" if len(features) > 3 else "")


def restat_hint(version) -> str:
    return f"`flywheel restat {version.key} --into {version.name}` writes a version with the frames' own"


def run_stats(ctx: Context) -> int:
    from flywheel.algebra.stats_view import SHOWN, stored_stats

    version = ctx.store.resolve(ctx.args.reference)
    rows = stored_stats(ctx.store, version, features=ctx.args.feature, positional=ctx.args.positional)
    data = {"version": str(version.key), "elements": [
        {"feature": r.feature, "element": r.element, "count": r.count, **r.values} for r in rows]}

    def human() -> None:
        by_feature: dict[str, list] = {}
        for row in rows:
            by_feature.setdefault(row.feature, []).append(row)
        for feature, elements in by_feature.items():
            frames = f", {elements[0].count} frames" if elements[0].count is not None else ""
            print(f"{feature} ({len(elements)} value(s){frames})")
            cells = [[r.element or "-", *("-" if r.values[s] is None else f"{r.values[s]:.4g}" for s in SHOWN)]
                     for r in elements]
            print("  " + table(cells, ("ELEMENT", *(s.upper() for s in SHOWN))).replace("\n", "\n  "))
        print(f"meta/stats.json of {version.key} (`flywheel datasets verify --stats {version.key}` checks it "
              "against the frames)")

    ctx.emit(data, human)
    return 0


def run_list(ctx: Context) -> int:
    store = ctx.store
    latest = {}
    counts: dict[str, int] = {}
    for version in store.versions():
        latest[version.name] = version
        counts[version.name] = counts.get(version.name, 0) + 1
    data = [{"name": name, "versions": counts[name], "latest": version_json(v, store.path(v))} for name, v in latest.items()]

    def human() -> None:
        if not latest:
            print(f"no datasets in {store.root}; add one with `flywheel datasets add NAME PATH`")
            return
        rows = [(name, f"v{v.seq}", str(counts[name]), str(v.summary.episodes), str(v.summary.frames),
                 human_bytes(v.bytes), ",".join(v.tags) or "-", v.lineage.created) for name, v in latest.items()]
        print(table(rows, ("NAME", "LATEST", "VERSIONS", "EPISODES", "FRAMES", "SIZE", "TAGS", "CREATED")))

    ctx.emit(data, human)
    return 0


def run_show(ctx: Context) -> int:
    from flywheel.algebra.stats_check import std_mismatches

    version = ctx.store.resolve(ctx.args.reference)
    path = ctx.store.path(version)
    mismatches = std_mismatches(ctx.store, version)
    labels = success_counts(ctx.store.catalog.episodes(version.key))

    def human() -> None:
        print(describe_version(version, path, labels=labels))
        if mismatches:  # folders LeRobot wrote, and versions Flywheel wrote before 2026-12-24
            print(std_note(version, mismatches))

    success = {"true": labels.succeeded, "false": labels.failed, "unknown": labels.unlabelled}
    ctx.emit({**version_json(version, path), "success": success, "std_mismatches": [m._asdict() for m in mismatches]},
             human)
    return 0


def run_log(ctx: Context) -> int:
    store = ctx.store
    versions = list(reversed(store.versions(ctx.args.name)))

    def human() -> None:
        for v in versions:
            tags = f"  ({', '.join(v.tags)})" if v.tags else ""
            parents = ", ".join(str(p.key) for p in v.parents)
            episodes = v.summary.episodes
            print(f"{v.key.label}  {v.id[:SHORT_ID]}  {v.lineage.created}  {v.lineage.user}  "
                  f"{v.lineage.operation} · {episodes} episode{'s' if episodes != 1 else ''}, "
                  f"{v.summary.frames} frames{tags}")
            if parents:
                print(f"    parents: {parents}")
            if v.lineage.message:
                print(f"    {v.lineage.message}")

    ctx.emit([version_json(v, store.path(v)) for v in versions], human)
    return 0


def run_tag(ctx: Context) -> int:
    from flywheel.store.tag import tag_version

    version, previous = tag_version(ctx.store, ctx.args.reference, ctx.args.tag)
    moved = f" (moved from {previous.key})" if previous else ""
    ctx.emit({"tag": ctx.args.tag, "version": str(version.key), "id": version.id,
              "moved_from": str(previous.key) if previous else None},
             lambda: print(f"tagged {version.key} as {ctx.args.tag}{moved}"))
    return 0


def run_untag(ctx: Context) -> int:
    from flywheel.store.tag import untag

    version = untag(ctx.store, ctx.args.name, ctx.args.tag)
    ctx.emit({"tag": ctx.args.tag, "version": str(version.key)},
             lambda: print(f"removed tag {ctx.args.tag} from {version.key}"))
    return 0


def run_path(ctx: Context) -> int:
    print(ctx.store.path(ctx.store.resolve(ctx.args.reference)))
    return 0


def run_export(ctx: Context) -> int:
    from flywheel.store.export import export_version

    destination = export_version(ctx.store, ctx.args.reference, ctx.args.directory)
    ctx.emit({"reference": ctx.args.reference, "path": str(destination)},
             lambda: print(f"exported {ctx.args.reference} to {destination}"))
    return 0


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


def run_transfer(ctx: Context) -> int:
    from flywheel.store.transfer import remote_store, transfer

    pushing = ctx.args.direction == "push"
    root = other_end(ctx.args, ctx.config.remote_root, local=ctx.store.root, other="store", setting="remote.path")
    with remote_store(root, create=pushing, dry_run=ctx.args.dry_run, progress=ctx.config.progress) as remote:
        source, target = (ctx.store, remote) if pushing else (remote, ctx.store)
        report = transfer(source, target, ctx.args.references, renumber=ctx.args.renumber, dry_run=ctx.args.dry_run,
                          tags=ctx.args.tags)
    data = {"direction": ctx.args.direction, "dry_run": ctx.args.dry_run, "store": str(root),
            "copied": [str(key) for key in report.copied], "present": [str(key) for key in report.present],
            "renumbered": {str(here): str(there) for here, there in report.renumbered.items()},
            "bytes_copied": report.bytes_copied, "bytes_linked": report.bytes_linked,
            "tagged": [f"{key.name}@{tag} -> {key}" for key, tag in report.tagged]}

    def human() -> None:
        dry = ctx.args.dry_run
        print_copied(report.copied, report.renumbered, dry_run=dry)
        for key, tag in report.tagged:
            print(f"{'would tag' if dry else 'tagged'} {key} as {tag}")
        verb = summary_verb(ctx.args.direction, dry_run=dry)
        done = "to copy" if dry else "copied"
        print(f"{verb} {data['store']}: {len(report.copied)} version(s) {done}, {len(report.present)} already there; "
              f"{human_bytes(report.bytes_copied)} {done}, {human_bytes(report.bytes_linked)} linked (held there, "
              "or copied once already for another version)"
              + (" (nothing written)" if dry else ""))

    ctx.emit(data, human)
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
            "stale_cache_bytes": report.stale_cache_bytes, "copied_bytes": report.copied_bytes}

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
                  f"{human_bytes(report.stale_cache_bytes)} of them of removed versions (gc frees those)")

    ctx.emit(data, human)
    return 0
