"""`flywheel demo [DIR]`: the whole tool end to end, in a temporary or named workspace."""

from __future__ import annotations

from pathlib import Path

from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command


def register(subparsers, common) -> None:
    parser = add_command(subparsers, "demo", help="run everything Flywheel can do on generated data, end to end",
                         example="flywheel demo /tmp/flywheel-demo", common=common, json_output=True)
    parser.add_argument("directory", nargs="?", type=Path, metavar="DIR",
                        help="workspace to create or reuse (default: a temporary folder, removed afterwards)")
    parser.set_defaults(handler=run)


def run(ctx: Context) -> int:
    from flywheel.demo import run_demo

    summary = run_demo(ctx.args.directory, log=ctx.say, progress=not ctx.quiet)
    ctx.emit(summary, lambda: print(f"demo finished: {summary['result']}"))
    return 0
