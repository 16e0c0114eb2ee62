"""Turning one decoded message into a feature value: a numeric vector or an RGB image."""

from __future__ import annotations

import functools
import io
from collections.abc import Callable
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError
from flywheel.importers.mapping import Source

JOINT_FIELDS = ("position", "velocity", "effort")


@functools.lru_cache(maxsize=None)
def message_kind(msgtype: str) -> str:
    """A type name as `pkg/Type`, whether ROS 2 (`pkg/msg/Type`) or ROS 1 spelled it (asked once per message)."""
    return msgtype.replace("/msg/", "/")


def is_image_type(msgtype: str) -> bool:
    return message_kind(msgtype) in ("sensor_msgs/Image", "sensor_msgs/CompressedImage")


def stamp_ns(message: Any) -> int | None:
    """The header stamp in ns, when the message has one."""
    header = getattr(message, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    seconds = getattr(stamp, "sec", getattr(stamp, "secs", None))
    nanos = getattr(stamp, "nanosec", getattr(stamp, "nsecs", 0))
    return None if seconds is None else int(seconds) * 1_000_000_000 + int(nanos)


def extract(message: Any, msgtype: str, source: Source, *, where: str) -> np.ndarray | str:
    """The value of `source` in `message`: float32 vector, uint8 (H, W, 3) for image types, text for String."""
    return extractor(msgtype, source)(message, where)


def extractor(msgtype: str, source: Source, *,
              learned: dict[Source, tuple[str, ...]] | None = None) -> Callable[[Any, Any], np.ndarray | str]:
    """`extract` for one message type and source, chosen once (an import calls it per message, 100 Hz+).
    `learned` holds the joint names of JointState sources the mapping names none for (see `_JointReader`)."""
    kind = message_kind(msgtype)
    if kind == "std_msgs/String" and source.field in (None, "data"):
        return lambda message, where: str(message.data)
    if kind == "sensor_msgs/Image":
        return lambda message, where: _raw_image(message, where=where)
    if kind == "sensor_msgs/CompressedImage":
        return lambda message, where: _compressed_image(message, where=where)
    if kind == "sensor_msgs/JointState" and source.field in JOINT_FIELDS:
        return _JointReader(source, learned)
    if not source.field:
        def missing(message: Any, where: Any):
            raise InvalidDatasetError(f"{where}: {msgtype} needs a 'field' (e.g. field = \"data\")")
        return missing
    path = _field_path(source.field)

    def by_path(message: Any, where: Any) -> np.ndarray:
        value = message
        for part in path:
            if isinstance(value, dict) and part in value:
                value = value[part]
            elif hasattr(value, part):
                value = getattr(value, part)
            else:
                raise InvalidDatasetError(f"{where}: {msgtype} has no field {source.field!r} "
                                          f"(at {part!r}; it has {', '.join(_fields(value)) or 'no fields'})")
        return _numbers(value, where=where, field=source.field)

    return by_path


@functools.lru_cache(maxsize=None)
def _field_path(field: str) -> tuple[str, ...]:
    return tuple(field.split("."))


def _fields(value: Any) -> list[str]:
    if isinstance(value, dict):
        return sorted(value)
    names = (getattr(value, "__dataclass_fields__", None) or getattr(value, "__slots__", None)
             or getattr(value, "__dict__", None) or {})
    return sorted(n for n in names if not n.startswith("_"))


def _numbers(value: Any, *, where: Any, field: str) -> np.ndarray:
    if isinstance(value, (bool, int, float, np.number, np.bool_)):
        return np.array([value], dtype=np.float32)
    if isinstance(value, (bytes, bytearray)):
        return np.frombuffer(value, dtype=np.uint8).astype(np.float32)
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            return np.asarray(value, dtype=np.float32).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidDatasetError(f"{where} field {field!r}: holds non-numeric values") from None
    for layout in (("x", "y", "z", "w"), ("x", "y", "z")):
        if all(hasattr(value, axis) for axis in layout):
            return np.array([getattr(value, axis) for axis in layout], dtype=np.float32)
    raise InvalidDatasetError(f"{where} field {field!r}: is {type(value).__name__}, not numbers; point 'field' at a numeric field")


class _JointReader:
    """One JointState field, with `names` selecting and ordering joints (the same names arrive every message).

    Without mapped names, the joints are those of the source's first message, in its order, learned once per
    import in `learned` (so every file's values line up with the feature's names); later messages are read
    by name, as drivers that merge joint states may change the order. Messages without names are positional.
    """

    __slots__ = ("source", "learned", "wanted", "names", "order")

    def __init__(self, source: Source, learned: dict[Source, tuple[str, ...]] | None = None) -> None:
        self.source, self.learned = source, learned
        self.wanted = tuple(source.names) if source.names is not None else None
        self.names: list[str] | None = None
        self.order: np.ndarray | None = None

    def __call__(self, message: Any, where: Any) -> np.ndarray:
        values = np.asarray(getattr(message, self.source.field), dtype=np.float32)
        names = message.name
        if self.wanted is None and self.learned is not None and len(names):
            self.wanted = self.learned.setdefault(self.source, tuple(names))
        if self.wanted is None:
            return values
        if len(values) != len(names):
            raise InvalidDatasetError(f"{where}: JointState has {len(names)} names but {len(values)} "
                                      f"{self.source.field} values")
        if names != self.names:
            names = list(names)
            missing = [n for n in self.wanted if n not in names]
            if missing:
                raise InvalidDatasetError(f"{where}: joint {missing[0]!r} not in the message (it has {', '.join(names)})")
            self.names, self.order = names, np.array([names.index(n) for n in self.wanted])
        return values[self.order]


def is_depth(message: Any, msgtype: str) -> bool:
    return message_kind(msgtype) == "sensor_msgs/Image" and str(getattr(message, "encoding", "")) == "16UC1"


def depth_image(message: Any, size: tuple[int, int] | None, *, where: str) -> np.ndarray:
    """A 16UC1 depth image as float32 (H, W) in its own units (exact: every uint16 is a float32);
    resized by nearest neighbour, so no depth is invented between surfaces."""
    height, width = int(message.height), int(message.width)
    step = int(getattr(message, "step", 0)) or width * 2
    data = np.frombuffer(bytes(message.data), dtype=">u2" if getattr(message, "is_bigendian", 0) else "<u2")
    if data.size * 2 < step * height:
        raise InvalidDatasetError(f"{where}: depth image data holds {data.size * 2} bytes, needs {step * height}")
    depth = data[: step * height // 2].reshape(height, step // 2)[:, :width]
    if size is not None and depth.shape != tuple(size):
        from PIL import Image

        depth = np.asarray(Image.fromarray(depth.astype(np.int32), mode="I").resize((size[1], size[0]), Image.NEAREST))
    return depth.astype(np.float32)


def _raw_image(message: Any, *, where: str) -> np.ndarray:
    height, width, encoding = int(message.height), int(message.width), str(message.encoding)
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)
    step = int(getattr(message, "step", 0)) or width * {"mono8": 1}.get(encoding, 3)
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(encoding)
    if channels is None:
        raise InvalidDatasetError(f"{where}: image encoding {encoding!r} is not supported (rgb8, bgr8, mono8; "
                                  "16UC1 depth becomes a numeric (H, W) feature)")
    if data.size < step * height:
        raise InvalidDatasetError(f"{where}: image data holds {data.size} bytes, needs {step * height}")
    rows = data[: step * height].reshape(height, step)[:, : width * channels]
    image = rows.reshape(height, width, channels)
    if encoding == "bgr8":
        image = image[:, :, ::-1]
    if channels == 1:
        image = np.repeat(image, 3, axis=2)
    return np.ascontiguousarray(image)


def _compressed_image(message: Any, *, where: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(bytes(message.data))) as picture:
            return np.asarray(picture.convert("RGB"))
    except (UnidentifiedImageError, OSError) as error:
        raise InvalidDatasetError(f"{where}: cannot decode {getattr(message, 'format', '?')} image ({error})") from None


def resized(image: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if size is None or image.shape[:2] == tuple(size):
        return image
    from PIL import Image

    return np.asarray(Image.fromarray(image).resize((size[1], size[0]), Image.BILINEAR))
