"""Shared argparse helpers: options accepted at every level, and help with an example."""

from __future__ import annotations

import argparse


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
