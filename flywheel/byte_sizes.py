"""Byte sizes as people write them in settings: "50GB", "1.5 GiB", "800MB", "1000000"."""

from __future__ import annotations

import re

UNITS = {"": 1, "b": 1, "kb": 10 ** 3, "mb": 10 ** 6, "gb": 10 ** 9, "tb": 10 ** 12,
         "kib": 2 ** 10, "mib": 2 ** 20, "gib": 2 ** 30, "tib": 2 ** 40}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([a-zA-Z]*)\s*$")


def parse_byte_size(text: str) -> int:
    """A number of bytes, with an optional decimal (kB, MB, GB, TB) or binary (KiB, MiB, GiB, TiB) unit;
    ValueError with what is accepted otherwise."""
    match = _SIZE.match(text)
    unit = match.group(2).lower() if match else None
    if match is None or unit not in UNITS:
        raise ValueError(f"{text!r} is not a size; write a number of bytes with an optional unit, e.g. \"50GB\" "
                         "or \"800MiB\"")
    return int(float(match.group(1)) * UNITS[unit])

