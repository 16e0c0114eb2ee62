"""What `--renderer auto` chose on this machine, kept across processes so later sessions skip the probe.

Timing both renderers costs a rig worker about 1.3 s (EGL's plugin and context, two throwaway clients), once
per process: a tenth of each worker's time in a short two-worker session. The choice depends on the machine
(its GPU, EGL driver and pybullet build) and the cameras, so the key names them; a new GPU or driver device
changes the key and the renderers are timed again. Delete the file (`renderers.json` in FLYWHEEL_CACHE_DIR,
default ~/.cache/flywheel) to time them again by hand.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
from functools import lru_cache
from pathlib import Path

from flywheel.atomic_files import replace_text
from flywheel.config import user_cache_dir

FILE_NAME = "renderers.json"
RENDERER_NAMES = ("egl", "tiny")


def cache_file() -> Path:
    return user_cache_dir() / FILE_NAME


@lru_cache(maxsize=1)
def _machine() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        bullet = version("pybullet")
    except PackageNotFoundError:
        bullet = "unknown"
    devices = sorted(name for folder in ("/dev/dri", "/dev") if os.path.isdir(folder)
                     for name in os.listdir(folder) if name.startswith(("renderD", "card", "nvidia")))
    return f"{platform.node()}|pybullet {bullet}|{','.join(devices)}"


def choice_key(settings: str) -> str:
    """The cache key of a renderer choice for rig `settings` on this machine."""
    return f"{_machine()}|{settings}"


def recall(key: str) -> str | None:
    """The renderer chosen before for `key`; None when unknown (or the file is unreadable)."""
    try:
        chosen = json.loads(cache_file().read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return None
    return chosen if chosen in RENDERER_NAMES else None


def remember(key: str, name: str | None) -> None:
    """Keep `name` for `key` (None forgets it); best effort: a cache that cannot be written costs only time."""
    path = cache_file()
    try:
        entries = json.loads(path.read_text()) if path.exists() else {}
        entries = entries if isinstance(entries, dict) else {}
    except (OSError, ValueError):
        entries = {}
    if name is None:
        entries.pop(key, None)
    else:
        entries[key] = name
    with contextlib.suppress(OSError):  # two workers writing at once: one complete file wins
        replace_text(path, json.dumps(entries, indent=1, sort_keys=True))
