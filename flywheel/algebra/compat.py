"""Whether datasets can be combined: the first difference in fps, features, dtypes, shapes or video format."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from flywheel.algebra.source import DatasetSource
from flywheel.errors import ConflictError

VIDEO_PROPERTIES = ("video.codec", "video.height", "video.width", "video.pix_fmt")


class Difference(NamedTuple):
    """The first way two datasets differ: a sentence, and the feature it is about (None for the frame rate)."""

    sentence: str
    feature: str | None


def feature_difference(a: Mapping[str, Mapping[str, Any]], b: Mapping[str, Mapping[str, Any]], *, a_label: str,
                       b_label: str) -> str | None:
    """The first feature, by name, that one side lacks or holds with another dtype or shape; None when none."""
    difference = _feature_difference(a, b, a_label=a_label, b_label=b_label)
    return None if difference is None else difference.sentence


def _feature_difference(a: Mapping[str, Mapping[str, Any]], b: Mapping[str, Mapping[str, Any]], *, a_label: str,
                        b_label: str) -> Difference | None:
    for name in sorted(set(a) | set(b)):
        if name not in b:
            return Difference(f"feature {name!r} is missing from {b_label}", name)
        if name not in a:
            return Difference(f"feature {name!r} is missing from {a_label}", name)
        if a[name]["dtype"] != b[name]["dtype"]:
            return Difference(f"feature {name!r} has dtype {a[name]['dtype']} vs {b[name]['dtype']}", name)
        if tuple(a[name]["shape"]) != tuple(b[name]["shape"]):
            return Difference(f"feature {name!r} has shape {tuple(a[name]['shape'])} vs {tuple(b[name]['shape'])}",
                              name)
        reordered = _reordered_value(a[name], b[name])
        if reordered is not None:
            value, first, second = reordered
            return Difference(f"feature {name!r} orders its values differently: {value!r} is value {first} in "
                              f"{a_label} and value {second} in {b_label}", name)
    return None


def _reordered_value(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[str, int, int] | None:
    """A value name both vectors have at different positions (the same joints in another order would mix
    one joint's values into another's), or None. Wholly different names say nothing and pass: a real
    robot's joints may be named otherwise than the rig's."""
    first, second = value_names(a), value_names(b)
    if first is None or second is None:
        return None  # n-d features name axes (finger, axis), cameras name height, width, channels
    position = {value: index for index, value in enumerate(second)}
    for index, value in enumerate(first):
        if value in position and position[value] != index:
            return value, index, position[value]
    return None


def value_names(feature: Mapping[str, Any]) -> list[str] | None:
    """The names of a 1-D feature's values, as a list or in the `{"motors": [...]}` form of LeRobot's older
    datasets (kept by its v2.1 to v3.0 conversion); None where the feature does not name each value."""
    names = feature.get("names")
    if isinstance(names, Mapping) and len(names) == 1:
        names = next(iter(names.values()))
    if len(feature["shape"]) != 1 or not isinstance(names, list) or len(names) != feature["shape"][0]:
        return None
    return names if all(isinstance(n, str) for n in names) else None


def first_difference(a: DatasetSource, b: DatasetSource) -> Difference | None:
    """The first way `b` differs from `a`, or None when they combine."""
    if float(a.info["fps"]) != float(b.info["fps"]):
        return Difference(f"fps {a.info['fps']} vs {b.info['fps']}", None)
    fa, fb = a.info["features"], b.info["features"]
    difference = _feature_difference(fa, fb, a_label=a.label, b_label=b.label)
    if difference:
        return difference
    for name in sorted(fa):
        if fa[name]["dtype"] == "video":
            ia, ib = fa[name].get("info", {}), fb[name].get("info", {})
            for prop in VIDEO_PROPERTIES:
                if ia.get(prop) != ib.get(prop):
                    return Difference(f"video {name!r} has {prop} {ia.get(prop)} vs {ib.get(prop)}", name)
    return None


def incompatibility(sources: Sequence[DatasetSource]) -> tuple[str, Difference] | None:
    """'cannot combine A and B: ...' for the first input that differs from the first, and the difference."""
    for other in sources[1:]:
        difference = first_difference(sources[0], other)
        if difference:
            return f"cannot combine {sources[0].label} and {other.label}: {difference.sentence}", difference
    return None


def check_compatible(sources: Sequence[DatasetSource]) -> None:
    """Refuse inputs that cannot form one dataset, naming the first difference and a way round it."""
    found = incompatibility(sources)
    if found:
        sentence, difference = found
        raise ConflictError(f"{sentence}; {_way_round(difference, sources)}")


def _way_round(difference: Difference, sources: Sequence[DatasetSource]) -> str:
    if difference.feature is None:
        slower = min(sources, key=lambda source: float(source.info["fps"]))
        faster = max(sources, key=lambda source: float(source.info["fps"]))
        return (f"resample {faster.label} to {slower.info['fps']} fps first "
                f"(`flywheel resample {faster.label} --fps {slower.info['fps']} --into NAME`)")
    holder = next(source for source in reversed(sources) if difference.feature in source.info["features"])
    return f"leave it out first (`flywheel select {holder.label} --drop {difference.feature} --into NAME`)"
