"""What `datasets push|pull` and `policies push|pull` share: their arguments, the other end, the copied list."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from flywheel.errors import UsageError

PREPOSITIONS = {"push": "to", "pull": "from"}


def add_transfer_arguments(parser, direction: str, *, other: str, setting: str, refs_help: str) -> None:
    """REF..., --to/--from DIR (default: `setting` in flywheel.toml) and --renumber."""
    preposition = PREPOSITIONS[direction]
    parser.add_argument("references", metavar="REF", nargs="+", help=refs_help)
    parser.add_argument(f"--{preposition}", dest="remote", metavar="DIR", type=Path,
                        help=f"the other {other} (default: {setting} in flywheel.toml)")
    parser.add_argument("--renumber", action="store_true",
                        help=f"where the other {other} uses a version's number for other content, take its next free one")
    parser.set_defaults(direction=direction)


def other_end(args, configured: Path | None, *, local: Path, other: str, setting: str) -> Path:
    """The folder given with --to/--from, else the configured one; a one-line error when there is neither, or
    when one end lies inside the other (before either is opened: opening creates the folder)."""
    root = args.remote or configured
    if root is None:
        section, key = setting.split(".")
        raise UsageError(f"no other {other} given: pass --{PREPOSITIONS[args.direction]} DIR, or set [{section}] {key} "
                         "in flywheel.toml")
    root = Path(root).expanduser().absolute()
    here, there = Path(local).resolve(), root.resolve()
    if here != there and (there.is_relative_to(here) or here.is_relative_to(there)):
        inner, outer = (there, here) if there.is_relative_to(here) else (here, there)
        raise UsageError(f"{inner} lies inside {outer}, whose names it would shadow; {args.direction} "
                         f"{PREPOSITIONS[args.direction]} a {other} outside it")
    return root


def print_copied(copied: Sequence[Any], renumbered: Mapping[Any, Any], *, dry_run: bool = False) -> None:
    for item in copied:
        moved = f" as {renumbered[item]}" if item in renumbered else ""
        print(f"{'would copy' if dry_run else 'copied'} {item}{moved}")


def summary_verb(direction: str, *, dry_run: bool) -> str:
    """`pushed to`, `would pull from`, ...: how a transfer's summary line starts."""
    done = {"push": "pushed", "pull": "pulled"}[direction]
    return f"{'would ' + direction if dry_run else done} {PREPOSITIONS[direction]}"
