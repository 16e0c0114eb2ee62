"""`flywheel init [DIR]`."""

from __future__ import annotations

from pathlib import Path

from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command
from flywheel.workspace import init_workspace


def register(subparsers, common) -> None:
    parser = add_command(subparsers, "init", help="create a workspace (flywheel.toml, datasets/, policies/)",
                         example="flywheel init ~/flywheel-ws", common=common, json_output=True)
    parser.add_argument("directory", nargs="?", default=".", metavar="DIR", help="folder to make a workspace (default: .)")
    parser.set_defaults(handler=run)


def run(ctx: Context) -> int:
    folder = init_workspace(Path(ctx.args.directory))
    ctx.emit({"workspace": str(folder)}, lambda: print(f"initialised Flywheel workspace in {folder}"))
    return 0
