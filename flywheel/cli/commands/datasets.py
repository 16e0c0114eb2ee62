"""`flywheel datasets ...`: the versioned dataset store."""

from __future__ import annotations

from pathlib import Path

from flywheel.cli.commands.maintenance import add_maintenance_verbs
from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, describe_version, human_bytes, table, version_json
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
    add_maintenance_verbs(verb)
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


