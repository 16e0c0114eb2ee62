"""`flywheel bag info PATH...` and `flywheel import PATH... --mapping MAP.toml --into NAME`."""

from __future__ import annotations

from contextlib import nullcontext

from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, table, version_json
from flywheel.cli.parsing import add_command, add_group


def register(subparsers, common) -> None:
    _, verbs = add_group(subparsers, "bag", help="inspect robot recordings (ROS 1 bags, ROS 2 bags, MCAP)",
                         example="flywheel bag info recordings/*.mcap --json", common=common)
    info = add_command(verbs, "info", help="topics, types, counts, rates, time span and largest gaps per file",
                       example="flywheel bag info run_042.bag run_043/ --json", common=common, json_output=True)
    info.add_argument("paths", nargs="+", metavar="PATH")
    info.set_defaults(handler=run_info)
    fields = add_command(verbs, "fields", help="what a mapping can name in each topic (field paths, joint names, "
                                               "images), from its first messages, as mapping lines",
                         example="flywheel bag fields run_042.mcap --topic /joint_states", common=common,
                         json_output=True)
    fields.add_argument("path", metavar="PATH", help="one recording: a .bag, a ROS 2 bag folder or an .mcap")
    fields.add_argument("--topic", action="append", default=[], metavar="TOPIC", help="only this topic; repeatable")
    fields.add_argument("--msg", action="append", default=[], metavar="PATH",
                        help="custom message definitions, as for `flywheel import --msg`")
    fields.set_defaults(handler=run_fields)

    imp = add_command(subparsers, "import", help="turn recordings into a dataset version (one file = one episode)",
                      example="flywheel import recordings/ --mapping ur3e_xhand.toml --into D_real --task 'pick up ...'",
                      common=common, json_output=True)
    imp.add_argument("paths", nargs="*", metavar="PATH", help="files, ROS 2 bag folders, folders of them, or globs")
    imp.add_argument("--mapping", metavar="MAP.toml")
    imp.add_argument("--into", metavar="NAME")
    imp.add_argument("--fps", type=float, help="override the mapping's fps")
    imp.add_argument("--task", help="override the mapping's task")
    split = imp.add_mutually_exclusive_group()
    split.add_argument("--split-on", metavar="TOPIC", help="start a new episode at each message on TOPIC")
    split.add_argument("--split-gap", type=float, metavar="SECONDS", help="start a new episode after a silence")
    imp.add_argument("--skip-bad", action="store_true", help="import the good files and list the bad ones")
    imp.add_argument("--recover", action="store_true",
                     help="read MCAP files cut off before their summary (a killed recorder) up to the cut, as "
                          "`mcap recover` does, and list each with what was lost")
    imp.add_argument("--msg", action="append", default=[], metavar="PATH",
                     help="a package's msg folder (PKG/msg/NAME.msg), or .msg files: custom message types of ROS 2 "
                          "bags that store no definitions (before Iron); repeatable")
    imp.add_argument("--commit-every", type=int, metavar="N",
                     help="register a version after each N files: an interrupted import keeps them, and the same "
                          "command run again skips their files")
    imp.add_argument("--workers", type=int, default=1, metavar="N",
                     help="import N files at once, in as many processes (the episodes keep the files' order)")
    imp.add_argument("-m", "--message", default="")
    imp.add_argument("--example-mapping", action="store_true", help="print a commented example mapping and exit")
    imp.set_defaults(handler=run_import)


def run_info(ctx: Context) -> int:
    from flywheel.importers.info import recording_info
    from flywheel.importers.readers import expand_paths

    infos = [recording_info(path).to_json() for path in expand_paths(ctx.args.paths)]

    def human() -> None:
        for info in infos:
            print(f"{info['path']}: {info['messages']} messages, {info['duration']:.3f} s")
            if info["cut"]:
                print(f"  {info['cut']}: the recorder stopped before closing it? `flywheel import --recover` "
                      "imports these messages")
            rows = [(t["topic"], t["type"], str(t["count"]), f"{t['rate_hz']:.1f}",
                     ", ".join(f"{g['seconds']:.3f}s@{g['at']:.2f}" for g in t["largest_gaps"]) or "-")
                    for t in info["topics"]]
            print(table(rows, ("TOPIC", "TYPE", "COUNT", "HZ", "LARGEST GAPS")))
            for topic in (t for t in info["topics"] if not t["defined"]):
                print(f"  {topic['type']} ({topic['topic']}) is not defined in the recording nor a standard type: "
                      "`flywheel import` needs its package's msg folder (--msg PATH)")

    ctx.emit(infos, human)
    return 0


def run_fields(ctx: Context) -> int:
    from flywheel.importers.fields import topic_fields
    from flywheel.importers.message_definitions import load_message_definitions

    found = topic_fields(ctx.args.path, ctx.args.topic, definitions=load_message_definitions(ctx.args.msg))
    ctx.emit([topic.to_json() for topic in found], lambda: print("\n".join(_mapping_lines(found))))
    return 0


def _mapping_lines(found) -> list[str]:
    """Each topic, then a mapping source line per thing it offers, with what the first message held there."""
    lines = []
    for topic in found:
        publishers = f"  ({len(topic.joints)} joint lists: drivers sharing the topic)" if len(topic.joints) > 1 else ""
        lines.append(f"{topic.topic}  {topic.msgtype}{publishers}")
        where = f'topic = "{topic.topic}"'
        if topic.image is not None:
            lines.append(f"  {{ {where} }}  # image {topic.image}")
        if topic.text:
            lines.append(f'  {{ {where}, field = "data" }}  # text')
        for joints in topic.joints:
            names = ", ".join(f'"{name}"' for name in joints.names)
            sizes = ", ".join(f"{f.path} {f.count}" for f in joints.fields)
            lines.append(f'  {{ {where}, field = "position", names = [{names}] }}  # {sizes}')
        for info in topic.fields:
            shown = ", ".join(f"{value:g}" for value in info.first) + (", ..." if info.count > len(info.first) else "")
            lines.append(f'  {{ {where}, field = "{info.path}" }}  # {info.count} value(s): {shown}')
        if not topic.defined:
            lines.append("  (its type is not defined in the recording nor a standard type: give its package's msg "
                         "folder with --msg PATH)")
        elif not (topic.image or topic.text or topic.joints or topic.fields):
            lines.append("  (no message, or no numeric field)")
    return lines


def run_import(ctx: Context) -> int:
    from flywheel.errors import UsageError
    from flywheel.importers.mapping import EXAMPLE, load_mapping
    from flywheel.importers.message_definitions import load_message_definitions
    from flywheel.importers.run import Splitting, import_recordings
    from flywheel.samples import quiet_native_stderr

    args = ctx.args
    if args.example_mapping:
        print(EXAMPLE, end="")
        return 0
    if not args.paths or not args.mapping or not args.into:
        raise UsageError("import needs PATH..., --mapping MAP.toml and --into NAME (see --example-mapping)")
    mapping = load_mapping(args.mapping, fps=args.fps, task=args.task)
    definitions = load_message_definitions(args.msg)
    # the video encoder's banner goes straight to fd 2; errors still arrive as exceptions
    with nullcontext() if getattr(args, "debug", False) else quiet_native_stderr():
        report = import_recordings(ctx.store, args.paths, mapping, into=args.into,
                                   splitting=Splitting(on_topic=args.split_on, gap_s=args.split_gap),
                                   skip_bad=args.skip_bad, recover=args.recover, definitions=definitions,
                                   message=args.message, user=ctx.config.user, commit_every=args.commit_every,
                                   workers=args.workers)
    version = report.commit.version if report.commit else None
    data = {"version": version_json(version, ctx.store.path(version)) if version else None,
            "versions": [str(commit.version.key) for commit in report.commits],
            "episodes": report.episodes, "imported": report.imported,
            "skipped": [{"path": p, "reason": r} for p, r in report.skipped],
            "bad": [{"path": p, "error": e} for p, e in report.bad],
            "recovered": [{"path": p, "cut": c} for p, c in report.recovered]}

    def human() -> None:
        if version:
            print(f"imported {report.episodes} episode(s) from {len(report.imported)} file(s) into {version.key} "
                  f"({version.id[:SHORT_ID]})" + (f", in {len(report.commits)} versions: "
                                                  + ", ".join(str(c.version.key) for c in report.commits)
                                                  if len(report.commits) > 1 else ""))
        for path, reason in report.skipped:
            print(f"  skipped {path}: {reason}")
        for path, error in report.bad:
            print(f"  bad     {path}: {error}")
        for path, cut in report.recovered:
            print(f"  recovered {path}: {cut}; what came after is lost")

    ctx.emit(data, human)
    return 0
