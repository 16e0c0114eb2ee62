"""Shared argparse helpers: options accepted at every level, and help with an example."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from flywheel.errors import UsageError


def common_options() -> argparse.ArgumentParser:
    """Options valid before or after any subcommand; SUPPRESS keeps a later level from resetting them."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--workspace", metavar="DIR", default=argparse.SUPPRESS,
                        help="workspace folder (default: $FLYWHEEL_WORKSPACE, else the nearest flywheel.toml upwards)")
    common.add_argument("--store", metavar="DIR", default=argparse.SUPPRESS,
                        help="dataset store folder (overrides store.path)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="no progress bars or informational lines")
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show tracebacks on errors")
    return common


def add_command(subparsers, name: str, *, help: str, example: str, common: argparse.ArgumentParser,
                json_output: bool = False) -> argparse.ArgumentParser:
    """A subcommand parser whose --help ends with an example."""
    parser = subparsers.add_parser(
        name, help=help, description=help, parents=[common],
        epilog=f"example:\n  {example}", formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if json_output:
        parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    return parser


def add_group(subparsers, name: str, *, help: str, example: str, common: argparse.ArgumentParser):
    """A command group (e.g. `datasets`) and the subparsers for its verbs."""
    parser = add_command(subparsers, name, help=help, example=example, common=common)
    verbs = parser.add_subparsers(dest=f"{name}_verb", metavar="VERB", required=True)
    return parser, verbs


def checked_output(flag: str, path: Path | str) -> Path:
    """A file an option will write, refused now if it cannot be (before a long run whose result it holds)."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{flag} {path}: is a folder; give a file name inside it, e.g. {path / 'out'}")
    if not path.parent.is_dir():
        raise UsageError(f"{flag} {path}: folder {path.parent} does not exist; create it or write elsewhere")
    if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UsageError(f"{flag} {path}: not writable here; choose another place")
    return path

