"""Whether datasets can be combined: the first difference in fps, features, dtypes, shapes or video format."""

from __future__ import annotations

from collections.abc import Sequence

from flywheel.algebra.source import DatasetSource
from flywheel.errors import ConflictError

VIDEO_PROPERTIES = ("video.codec", "video.height", "video.width", "video.pix_fmt")


def first_difference(a: DatasetSource, b: DatasetSource) -> str | None:
    """A sentence naming the first way `b` differs from `a`, or None when they combine."""
    if float(a.info["fps"]) != float(b.info["fps"]):
        return f"fps {a.info['fps']} vs {b.info['fps']}"
    fa, fb = a.info["features"], b.info["features"]
    for name in sorted(set(fa) | set(fb)):
        if name not in fb:
            return f"feature {name!r} is missing from {b.label}"
        if name not in fa:
            return f"feature {name!r} is missing from {a.label}"
        if fa[name]["dtype"] != fb[name]["dtype"]:
            return f"feature {name!r} has dtype {fa[name]['dtype']} vs {fb[name]['dtype']}"
        if list(fa[name]["shape"]) != list(fb[name]["shape"]):
            return f"feature {name!r} has shape {tuple(fa[name]['shape'])} vs {tuple(fb[name]['shape'])}"
        if fa[name]["dtype"] == "video":
            ia, ib = fa[name].get("info", {}), fb[name].get("info", {})
            for prop in VIDEO_PROPERTIES:
                if ia.get(prop) != ib.get(prop):
                    return f"video {name!r} has {prop} {ia.get(prop)} vs {ib.get(prop)}"
    return None


def check_compatible(sources: Sequence[DatasetSource]) -> None:
    """Refuse inputs that cannot form one dataset, naming the first difference."""
    for other in sources[1:]:
        difference = first_difference(sources[0], other)
        if difference:
            raise ConflictError(
                f"cannot combine {sources[0].label} and {other.label}: {difference}"
            )
