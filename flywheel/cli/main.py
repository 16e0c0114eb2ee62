"""Entry point: build the parser, dispatch, and map every Flywheel error to its exit code (here only)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from flywheel import __version__
from flywheel.cli.commands import algebra as algebra_command
from flywheel.cli.commands import config as config_command
from flywheel.cli.commands import datasets as datasets_command
from flywheel.cli.commands import demo as demo_command
from flywheel.cli.commands import episodes as episodes_command
from flywheel.cli.commands import evaluate as evaluate_command
from flywheel.cli.commands import collect as collect_command
from flywheel.cli.commands import imports as imports_command
from flywheel.cli.commands import init as init_command
from flywheel.cli.commands import iterate as iterate_command
from flywheel.cli.commands import report as report_command
from flywheel.cli.commands import status as status_command
from flywheel.cli.commands import train as train_command
from flywheel.cli.context import Context
from flywheel.cli.parsing import common_options
from flywheel.disk_space import disk_full, is_out_of_space
from flywheel.errors import (
    ConflictError,
    FlywheelError,
    GateFailed,
    IntegrityError,
    InvalidDatasetError,
    NotFoundError,
    UsageError,
    WorkspaceError,
)

# the one place exit codes are chosen; argparse itself exits 2 on malformed command lines
EXIT_CODES: dict[type[FlywheelError], int] = {
    UsageError: 2,
    WorkspaceError: 3,
    NotFoundError: 4,
    InvalidDatasetError: 5,
    ConflictError: 6,
    IntegrityError: 7,
    GateFailed: 8,
}
GENERIC_ERROR = 1
INTERRUPTED = 130
COMMANDS = (init_command, config_command, status_command, datasets_command, episodes_command, algebra_command, imports_command, collect_command,
            train_command, evaluate_command, report_command, iterate_command, demo_command)


def exit_code(error: FlywheelError) -> int:
    for cls in type(error).__mro__:
        if cls in EXIT_CODES:
            return EXIT_CODES[cls]
    return GENERIC_ERROR


def build_parser() -> argparse.ArgumentParser:
    common = common_options()
    parser = argparse.ArgumentParser(
        prog="flywheel",
        description="Flywheel: versioned robot-learning datasets, collection, training and evaluation.",
        epilog="example:\n  flywheel datasets add D_uni ./my_lerobot_dataset -m 'first batch'",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        parents=[common],
    )
    parser.add_argument("--version", action="version", version=f"flywheel {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        command.register(subparsers, common)
    return parser


def _disk_full(ctx: Context, written: str | None) -> int:
    full = disk_full(written, store=ctx.store.root if ctx.opened_store else None,
                     policies=ctx.config.policies_root if ctx.config_loaded else None)
    print(f"flywheel: error: {full}", file=sys.stderr)
    return exit_code(full)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(episodes_command.normalise_argv(list(sys.argv[1:] if argv is None else argv)))
    ctx = Context(args)
    try:
        return args.handler(ctx)
    except FlywheelError as error:
        if getattr(args, "debug", False):
            raise
        print(f"flywheel: error: {error}", file=sys.stderr)
        return exit_code(error)
    except KeyboardInterrupt:
        print("flywheel: interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:
        return GENERIC_ERROR
    except OSError as error:  # a path the user gave that cannot be read or written: name it, no traceback
        if getattr(args, "debug", False) or (error.filename is None and not is_out_of_space(error)):
            raise
        if is_out_of_space(error):  # pyarrow's and write()'s name no file
            return _disk_full(ctx, error.filename)
        print(f"flywheel: error: {error.filename}: {error.strerror or error}", file=sys.stderr)
        return GENERIC_ERROR
    except Exception as error:  # e.g. safetensors' own error for a full disk
        if getattr(args, "debug", False) or not is_out_of_space(error):
            raise
        return _disk_full(ctx, None)
    finally:
        ctx.close()
