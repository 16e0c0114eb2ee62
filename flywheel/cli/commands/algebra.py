"""`flywheel merge | filter | select | split | trim | resample | restat | diff`: dataset algebra, each creating new
versions (diff compares two)."""

from __future__ import annotations

from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, human_bytes, version_json
from flywheel.cli.parsing import add_command


def register(subparsers, common) -> None:
    def command(name, help, example, handler, json_output=True):
        parser = add_command(subparsers, name, help=help, example=example, common=common, json_output=json_output)
        parser.set_defaults(handler=handler)
        return parser

    merge = command("merge", "union of versions into a new version (identical episodes kept once)",
                    "flywheel merge D_uni D_orient --into D_uni_orient --where 'success == true'", run_merge)
    merge.add_argument("references", metavar="REF", nargs="+",
                       help="versions to unite; a name pattern such as 'D_day*' (quoted) stands for every matching name")
    merge.add_argument("--into", required=True, metavar="NAME")
    merge.add_argument("--where", metavar="EXPR", help="keep only episodes for which EXPR holds")
    merge.add_argument("--keep-duplicates", action="store_true", help="keep episodes whose content is identical")
    merge.add_argument("--shared-features", action="store_true",
                       help="merge only the features every input has (those some inputs lack are left out, "
                            "as `flywheel select --drop` would)")
    _message(merge)

    filter_ = command("filter", "the episodes of a version for which an expression holds",
                      "flywheel filter D_uni --where 'success == true and length > 30' --into D_uni_ok", run_filter)
    filter_.add_argument("reference", metavar="REF")
    filter_.add_argument("--where", required=True, metavar="EXPR")
    filter_.add_argument("--into", required=True, metavar="NAME")
    _message(filter_)

    select = command("select", "a version with only some of its features (every episode; kept videos shared)",
                     "flywheel select D_uni --drop observation.images.left --into D_uni_two_cameras", run_select)
    select.add_argument("reference", metavar="REF")
    chosen = select.add_mutually_exclusive_group(required=True)
    chosen.add_argument("--keep", action="append", default=[], metavar="FEATURE",
                        help="keep this feature (repeatable); the others are dropped")
    chosen.add_argument("--drop", action="append", default=[], metavar="FEATURE",
                        help="drop this feature (repeatable); the others are kept")
    select.add_argument("--into", required=True, metavar="NAME")
    _message(select)

    split = command("split", "deterministic episode-level split into named parts",
                    "flywheel split D_uni --into D_train=0.8 --into D_val=0.2 --seed 0 --stratify object", run_split)
    split.add_argument("reference", metavar="REF")
    split.add_argument("--into", required=True, action="append", metavar="NAME=FRACTION", dest="parts")
    split.add_argument("--seed", type=int, default=0)
    split.add_argument("--stratify", metavar="FIELD", help="keep each value of FIELD in the same proportions")
    _message(split)

    trim = command("trim", "cut frames from episodes (others kept as they are)",
                   "flywheel trim D_uni --episode 3 --frames 10:250 --into D_uni_trimmed\n"
                   "  flywheel trim D_corr --to recovery_frames --into D_corr_recoveries", run_trim)
    trim.add_argument("reference", metavar="REF")
    trim.add_argument("--episode", type=int, action="append", metavar="N",
                      help="episode to cut (repeatable; pair each with a --frames)")
    trim.add_argument("--frames", action="append", metavar="START:END",
                      help="frames to keep, END exclusive, either may be left out; negative counts from the "
                           "episode's end, written with '=' (--frames=-30: keeps the last 30); one for all episodes "
                           "or one per --episode")
    trim.add_argument("--to", metavar="FIELD",
                      help="instead: cut every episode to its FIELD frame range (recovery_frames or failure_frames); "
                           "episodes without one are kept whole")
    trim.add_argument("--into", required=True, metavar="NAME")
    _message(trim)

    resample = command("resample", "change the frame rate: every k-th frame, or any whole rate with --interpolate",
                       "flywheel resample D_uni --fps 15 --into D_uni_15hz\n"
                       "  flywheel resample D_import --fps 30 --interpolate --into D_import_30hz", run_resample)
    resample.add_argument("reference", metavar="REF")
    resample.add_argument("--fps", type=float, required=True)
    resample.add_argument("--into", required=True, metavar="NAME")
    resample.add_argument("--interpolate", action="store_true",
                          help="for a rate that does not divide the source's (higher ones too): interpolate numeric "
                               "features linearly, take the nearest camera frames, re-encode the videos")
    _message(resample)

    restat = command("restat", "the same frames, every numeric statistic (stats.json and per episode) computed "
                     "from them: for what `datasets verify --stats` finds", "flywheel restat D_added --into D_added",
                     run_restat)
    restat.add_argument("reference", metavar="REF")
    restat.add_argument("--into", required=True, metavar="NAME")
    _message(restat)

    diff = command("diff", "episodes added and removed (by content), their metadata changes, schema changes, "
                   "statistics deltas",
                   "flywheel diff D_uni@v1 D_uni@v2 --json\n  flywheel diff D_uni   # what its newest version changed",
                   run_diff)
    diff.add_argument("left", metavar="REF")
    diff.add_argument("right", metavar="REF", nargs="?",
                      help="the version to compare with (default: compare the version before REF with REF)")


def _message(parser) -> None:
    parser.add_argument("-m", "--message", default="", help="why this version exists")


def report_created(ctx: Context, result, extra: dict | None = None, note: str = "") -> None:
    """Print (or emit as JSON) the version an operation made, or the existing one whose content it equals."""
    from flywheel.algebra.diff import changes_from_previous

    version = result.version
    changed = changes_from_previous(ctx.store, version) if result.created else None
    latest = ctx.store.resolve(version.name)
    data = {**version_json(version, ctx.store.path(version)), "new_version": result.created,
            "latest_of_name": str(latest.key), "schema_changes": changed.changes if changed else [], **(extra or {})}
    verb = "created" if result.created else "unchanged, identical to"

    def human() -> None:
        print(f"{verb} {version.key} ({version.id[:SHORT_ID]}): {version.summary.episodes} episodes, "
              f"{version.summary.frames} frames, {human_bytes(version.bytes)}{note}")
        if latest.key != version.key:  # content an older version already holds: the name still means the latest
            print(f"  note: {version.name} still names {latest.key}, its latest; give {version.key} (or tag it) "
                  "to use this content")
        if changed:  # a derived version written into a name that held other data: --into was likely a slip
            more = f" and {len(changed.changes) - 1} more" if len(changed.changes) > 1 else ""
            print(f"  note: its schema is not {changed.previous}'s: {changed.changes[0]}{more} (`flywheel diff "
                  f"{changed.previous} {version.key}`)")

    ctx.emit(data, human)


def run_merge(ctx: Context) -> int:
    from flywheel.algebra.merge import merge_versions

    args = ctx.args
    merged = merge_versions(ctx.store, args.references, into=args.into, where=args.where,
                            keep_duplicates=args.keep_duplicates, shared_features=args.shared_features,
                            message=args.message, user=ctx.config.user)
    skipped = [{"version": v, "episode": e, "duplicate_of": d} for v, e, d in merged.skipped]
    note = f"; skipped {len(skipped)} duplicate episode(s)" if skipped else ""
    report_created(ctx, merged.commit, {"skipped_duplicates": skipped, "dropped_features": merged.dropped}, note)
    if not ctx.json and not ctx.quiet:
        for version, features in merged.dropped.items():
            print(f"  left out of {version}: {', '.join(features)} (not in every input)")
        for item in skipped:
            print(f"  skipped {item['version']} episode {item['episode']}: same content as {item['duplicate_of']}")
    return 0


def run_filter(ctx: Context) -> int:
    from flywheel.algebra.filter import filter_version

    args = ctx.args
    report_created(ctx, filter_version(ctx.store, args.reference, where=args.where, into=args.into,
                                       message=args.message, user=ctx.config.user))
    return 0


def run_restat(ctx: Context) -> int:
    from flywheel.algebra.restat import restat_version

    args = ctx.args
    report_created(ctx, restat_version(ctx.store, args.reference, into=args.into, message=args.message,
                                       user=ctx.config.user))
    return 0


def run_select(ctx: Context) -> int:
    from flywheel.algebra.select import select_features

    args = ctx.args
    report_created(ctx, select_features(ctx.store, args.reference, keep=args.keep, drop=args.drop, into=args.into,
                                        message=args.message, user=ctx.config.user))
    return 0


def run_split(ctx: Context) -> int:
    from flywheel.algebra.split import parse_part, split_version

    args = ctx.args
    results = split_version(ctx.store, args.reference, parts=[parse_part(p) for p in args.parts], seed=args.seed,
                            stratify=args.stratify, message=args.message, user=ctx.config.user)
    data = [{**version_json(r.version, ctx.store.path(r.version)), "new_version": r.created} for r in results]

    def human() -> None:
        for r in results:
            print(f"created {r.version.key} ({r.version.id[:SHORT_ID]}): {r.version.summary.episodes} episodes, "
                  f"{r.version.summary.frames} frames")

    ctx.emit(data, human)
    return 0


def run_trim(ctx: Context) -> int:
    from flywheel.algebra.trim import parse_range, range_cuts, trim_version
    from flywheel.errors import UsageError

    args = ctx.args
    if args.to is not None:
        if args.episode or args.frames:
            raise UsageError("--to cuts every episode to its own range; give it without --episode and --frames")
        cuts = range_cuts(ctx.store, args.reference, args.to)
    else:
        if not args.episode or not args.frames:
            raise UsageError("trim needs --episode N --frames START:END (repeatable), or --to FIELD")
        ranges = [parse_range(text) for text in args.frames]
        if len(ranges) == 1:
            ranges = ranges * len(args.episode)
        if len(ranges) != len(args.episode):
            raise UsageError(f"{len(args.episode)} --episode but {len(args.frames)} --frames; give one --frames or one "
                             "per --episode")
        cuts = dict(zip(args.episode, ranges))
    report_created(ctx, trim_version(ctx.store, args.reference, cuts=cuts, into=args.into, message=args.message,
                                     user=ctx.config.user))
    return 0


def run_resample(ctx: Context) -> int:
    from flywheel.algebra.resample import resample_version

    args = ctx.args
    report_created(ctx, resample_version(ctx.store, args.reference, fps=args.fps, into=args.into,
                                         interpolate=args.interpolate, message=args.message, user=ctx.config.user))
    return 0


def run_diff(ctx: Context) -> int:
    from flywheel.algebra.diff import COMPARED_STATS, describe_change, describe_episode_changes, diff_versions

    report = diff_versions(ctx.store, ctx.args.left, ctx.args.right)

    def human() -> None:
        print(f"{report.left} -> {report.right}: {report.common} episodes in common, "
              f"{len(report.added)} added, {len(report.removed)} removed")
        if report.added:
            print(f"  added (episodes of {report.right}): {', '.join(map(str, report.added))}")
        if report.removed:
            print(f"  removed (episodes of {report.left}): {', '.join(map(str, report.removed))}")
        for line in describe_episode_changes(report.changed):
            print(f"  {line}")
        for change in report.schema:
            print(f"  schema: {change}")
        unchanged = []
        for feature, entry in report.stats.items():
            moved = [describe_change(stat, entry[stat]) for stat in COMPARED_STATS
                     if entry.get(stat, {}).get("max_abs_delta")]
            before, after = entry["count"]
            if not moved and before == after:
                unchanged.append(feature)
                continue
            counted = "frames sampled" if entry.get("sampled") else "frames"
            print(f"  stats {feature}: {counted} {before} -> {after}" + "".join(f"; {m}" for m in moved))
        if unchanged:
            print(f"  stats unchanged: {', '.join(unchanged)}")

    ctx.emit(report.to_json(), human)
    return 0
