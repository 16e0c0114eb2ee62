"""`flywheel episodes [list] REF [REF ...] [--where EXPR] [--fields F,... | --by F]`, `flywheel episodes show REF --episode N
[--svg FILE]`, `flywheel episodes set REF --episode N key=value ...` and `flywheel episodes unset REF --episode N KEY ...`."""

from __future__ import annotations

from pathlib import Path

from flywheel.atomic_files import replace_text
from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, table
from flywheel.cli.parsing import add_command, add_group, checked_output
from flywheel.errors import UsageError

VERBS = ("list", "show", "set", "unset")


def register(subparsers, common) -> None:
    _, verbs = add_group(subparsers, "episodes", help="list episodes with their metadata, or edit it into a new version",
                         example="flywheel episodes D_uni --where 'success == false' --json", common=common)
    listing = add_command(verbs, "list", help="episodes of versions (`flywheel episodes REF` is short for this)",
                          example="flywheel episodes list D_uni --where \"mode == 'teleop' and length > 30\"\n"
                                  "  flywheel episodes 'D_*' --where \"object == 'mug'\" --by success   # the whole store",
                          common=common, json_output=True)
    listing.add_argument("references", nargs="+", metavar="REF",
                         help="versions, or name patterns ('D_day*': the latest version of each matching name)")
    listing.add_argument("--where", metavar="EXPR")
    shape = listing.add_mutually_exclusive_group()
    shape.add_argument("--fields", metavar="FIELD,...", type=_field_list,
                       help="the columns to show, in order (metadata fields, length, task, content_hash)")
    shape.add_argument("--by", metavar="FIELD",
                       help="count the episodes by their value of FIELD instead: episodes, frames, success labels")
    listing.add_argument("--sort", metavar="FIELD", help="order by FIELD, smallest first; episodes without it come last")
    listing.add_argument("--reverse", action="store_true", help="with --sort: largest first")
    listing.add_argument("--limit", type=int, metavar="N", help="only the first N episodes (after --sort)")
    listing.set_defaults(handler=run_list)
    show = add_command(verbs, "show", help="one episode: metadata, features, intervention spans (--svg: frames and plots)",
                       example="flywheel episodes show D_corr --episode 3 --svg ep3.svg", common=common, json_output=True)
    show.add_argument("reference", metavar="REF")
    show.add_argument("--episode", type=int, required=True, metavar="N")
    show.add_argument("--svg", metavar="FILE", type=Path,
                      help="also draw the episode: camera frames above, each feature over time below, interventions shaded")
    show.add_argument("--features", metavar="FEATURE,...", type=_field_list,
                      help="the features to plot (default: every numeric one of at most 64 values)")
    show.add_argument("--frames", type=int, default=6, metavar="K", help="camera frames per camera in the SVG (default 6)")
    show.set_defaults(handler=run_show)
    edit = add_command(verbs, "set", help="new version with edited episode metadata (e.g. relabel success)",
                       example="flywheel episodes set D_uni --episode 4 --episode 9 success=false reviewer=alice\n"
                               "  flywheel episodes set D_uni --where \"operator == 'bob'\" reviewed=true",
                       common=common, json_output=True)
    _add_edit_arguments(edit)
    edit.add_argument("assignments", nargs="+", metavar="KEY=VALUE")
    edit.set_defaults(handler=run_set)
    remove = add_command(verbs, "unset", help="new version whose chosen episodes no longer carry these free-form "
                         "metadata fields", example="flywheel episodes unset D_uni --where true reviwer",
                         common=common, json_output=True)
    _add_edit_arguments(remove)
    remove.add_argument("keys", nargs="+", metavar="KEY")
    remove.set_defaults(handler=run_set)


def _add_edit_arguments(parser) -> None:
    """What `episodes set` and `unset` share: the version, the episodes chosen, where the result goes."""
    parser.add_argument("reference", metavar="REF")
    chosen = parser.add_mutually_exclusive_group(required=True)
    chosen.add_argument("--episode", type=int, action="append", metavar="N", help="an episode to edit (repeatable)")
    chosen.add_argument("--where", metavar="EXPR", help="edit every episode the expression keeps")
    parser.add_argument("--into", metavar="NAME", help="record under another name (default: the same dataset)")
    parser.add_argument("-m", "--message", default="")


def normalise_argv(argv: list[str]) -> list[str]:
    """Let `flywheel episodes REF ...` mean `flywheel episodes list REF ...`."""
    if "episodes" in argv:
        at = argv.index("episodes")
        rest = argv[at + 1:]
        if rest and rest[0] not in VERBS and not rest[0].startswith("-"):
            return [*argv[:at + 1], "list", *rest]
    return argv


def _field_list(text: str) -> list[str]:
    return [field.strip() for field in text.split(",") if field.strip()]


def run_list(ctx: Context) -> int:
    from flywheel.algebra.episodes import find_episodes

    args = ctx.args
    if args.by is not None and (args.sort or args.reverse or args.limit is not None):
        raise UsageError("--sort, --reverse and --limit order the listing; with --by the values come most frequent "
                         "first")
    if args.reverse and not args.sort:
        raise UsageError("--reverse reverses --sort FIELD; name the field to order by")
    if args.by is not None:
        return _run_groups(ctx)
    fields = args.fields
    listing = find_episodes(ctx.store, args.references, where=args.where, fields=fields, sort=args.sort,
                            descending=args.reverse, limit=args.limit)
    found, several = listing.episodes, len(listing.versions) > 1

    def human() -> None:
        if not found:  # a header over nothing reads like a failure to list
            print(f"no episode of {', '.join(listing.versions)} matches --where {ctx.args.where!r}")
            return
        version = (lambda f: (f.version,)) if several else (lambda f: ())
        head = ("VERSION",) if several else ()
        if fields is not None:
            rows = [(*version(f), str(f.record.index), *(_cell(f.record.fields().get(k)) for k in fields)) for f in found]
            print(table(rows, (*head, "EPISODE", *(k.upper() for k in fields))))
            return
        keys = sorted({k for f in found for k in f.record.metadata})
        rows = [(*version(f), str(f.record.index), str(f.record.length), f.record.content_hash[:SHORT_ID],
                 *(_cell(f.record.metadata.get(k)) for k in keys), " | ".join(f.record.tasks)) for f in found]
        print(table(rows, (*head, "EPISODE", "LENGTH", "CONTENT", *(k.upper() for k in keys), "TASK")))

    ctx.emit([{"version": f.version, **f.record.to_json()} for f in found], human)
    return 0


def _run_groups(ctx: Context) -> int:
    from flywheel.algebra.episodes import EpisodeGroup, group_episodes

    groups = group_episodes(ctx.store, ctx.args.references, by=ctx.args.by, where=ctx.args.where)

    def human() -> None:
        counts = EpisodeGroup._fields[1:]
        rows = [(_cell(g.value), *(str(getattr(g, count)) for count in counts)) for g in groups]
        rows.append(("total", *(str(sum(getattr(g, count) for g in groups)) for count in counts)))
        print(table(rows, (ctx.args.by.upper(), *(count.upper() for count in counts))))

    ctx.emit([g._asdict() for g in groups], human)
    return 0


def run_show(ctx: Context) -> int:
    from flywheel.algebra.episode_view import checked_plot_features, episode_view

    args = ctx.args
    if args.frames < 0:
        raise UsageError(f"--frames {args.frames}: give a count of 0 or more")
    view = episode_view(ctx.store, args.reference, episode=args.episode)
    plotted = checked_plot_features(view, args.features) if args.svg or args.features else None
    if args.svg:
        _write_episode_svg(view, plotted, frames=args.frames, target=args.svg)
    ctx.emit({**view.to_json(), "svg": None if args.svg is None else str(args.svg)},
             lambda: _print_view(view, svg=args.svg))
    return 0


def _write_episode_svg(view, plotted: list[str], *, frames: int, target: Path) -> None:
    from flywheel.algebra.episode_view import episode_frames, episode_signals
    from flywheel.episode_plot import episode_svg

    checked_output("--svg", target)
    replace_text(target, episode_svg(view, episode_signals(view, plotted), episode_frames(view, count=frames)))


def _print_view(view, *, svg: Path | None) -> None:
    record = view.record
    print(f"{view.version} episode {record.index}: {record.length} frames ({record.length / view.fps:.2f} s at "
          f"{view.fps:g} fps), task{'s' if len(record.tasks) > 1 else ''} {', '.join(map(repr, record.tasks))}")
    width = max([12, *(len(key) for key in record.metadata)])
    print(f"  {'content':<{width}} {record.content_hash}")
    print(f"  {'data':<{width}} {view.data_path}")
    for key, value in sorted(record.metadata.items()):
        print(f"  {key:<{width}} {_cell(value)}")
    if view.interventions is None:
        print(f"  {'intervention':<{width}} (no intervention feature)")
    else:
        flagged = sum(end - start for start, end in view.interventions)
        spans = ", ".join(f"{start}:{end}" for start, end in view.interventions) or "none"
        print(f"  {'intervention':<{width}} {flagged} of {record.length} frames; spans {spans}")
    rows = []
    for feature in view.features:
        if feature.dtype == "video":
            clip = next(v for v in view.videos if v.key == feature.name)
            where = f"{clip.path} {clip.start_s:.3f}..{clip.end_s:.3f} s"
            rows.append((feature.name, "video", "x".join(map(str, feature.shape)), "-", "-", where))
        elif feature.name in view.numeric or feature.dtype == "image":
            stats = feature.stats
            low = f"{float(stats['min'].min()):.4g}" if "min" in stats else "-"
            high = f"{float(stats['max'].max()):.4g}" if "max" in stats else "-"
            where = "images in the data file" if feature.dtype == "image" else ""
            rows.append((feature.name, feature.dtype, "x".join(map(str, feature.shape)), low, high, where))
    print(table(rows, ("FEATURE", "DTYPE", "SHAPE", "MIN", "MAX", "VIDEO")))
    if svg is not None:
        print(f"wrote {svg}")


def _cell(value) -> str:
    return "-" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


def run_set(ctx: Context) -> int:
    from flywheel.algebra.episodes import set_metadata
    from flywheel.cli.commands.algebra import report_created
    from flywheel.episode_meta import parse_assignments

    values = dict(parse_assignments(getattr(ctx.args, "assignments", ())))
    unset = list(dict.fromkeys(getattr(ctx.args, "keys", ())))
    result = set_metadata(ctx.store, ctx.args.reference, episodes=ctx.args.episode or (), where=ctx.args.where,
                          values=values, unset=unset, into=ctx.args.into, message=ctx.args.message,
                          user=ctx.config.user)
    report_created(ctx, result)
    return 0
