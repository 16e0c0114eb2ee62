"""Name patterns in references: `D_day*` for every dataset whose name matches, as shells match files.

A month of collection is thirty daily datasets; `flywheel merge 'D_day*' --into D_month` names them
without a list to keep up to date. A pattern stands for each matching name's latest version, or, with a
selector (`D_day*@reviewed`, `D_day*~1`), for that selector of each; matches come in name order.
"""

from __future__ import annotations

import fnmatch
import glob
import re
from collections.abc import Sequence

from flywheel.errors import UsageError
from flywheel.store.store import Store


def _split_name(reference: str) -> tuple[str, str]:
    """The name part of a reference and what follows it (`@SELECTOR`, `~N`)."""
    name = re.match(r"[^@~]*", reference).group(0)
    return name, reference[len(name):]


def is_pattern(reference: str) -> bool:
    return glob.has_magic(_split_name(reference)[0])


def expand_patterns(store: Store, references: Sequence[str], *, leave_out: str | None = None) -> list[str]:
    """`references` with each name pattern replaced by the matching names (in name order), less those already
    given (a reference repeated by hand stays repeated); `leave_out` is a name a pattern never matches (the
    version being made, which a second run would find)."""
    return expand_among(store.catalog.names(), references, leave_out=leave_out)


def expand_among(names: Sequence[str], references: Sequence[str], *, leave_out: str | None = None,
                 what: str = "dataset") -> list[str]:
    """`expand_patterns` over these `names` (datasets' or policies': `what` says which, for the error)."""
    names = sorted(names)
    expanded: list[str] = []
    for reference in references:
        if not is_pattern(reference):
            expanded.append(reference)
            continue
        pattern, selection = _split_name(reference)
        matched = [name for name in names if fnmatch.fnmatchcase(name, pattern) and name != leave_out]
        if not matched:
            besides = f" besides {leave_out}" if leave_out and fnmatch.fnmatchcase(leave_out, pattern) else ""
            held = "the store has" if what == "dataset" else "there are"
            raise UsageError(f"{reference!r} matches no {what} name{besides}; {held} "
                             f"{', '.join(names) or f'no {what}s'}")
        expanded.extend(reference for reference in (f"{name}{selection}" for name in matched)
                        if reference not in expanded)
    return expanded
