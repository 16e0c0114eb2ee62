"""Turning one decoded message into a feature value: a numeric vector or an RGB image."""

from __future__ import annotations

import functools
import io
from collections.abc import Callable
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError
from flywheel.importers.mapping import Source
from flywheel.importers.video_packets import VIDEO_PACKET_TYPES

JOINT_FIELDS = ("position", "velocity", "effort")


@functools.lru_cache(maxsize=None)
def message_kind(msgtype: str) -> str:
    """A type name as `pkg/Type`, whether ROS 2 (`pkg/msg/Type`) or ROS 1 spelled it (asked once per message)."""
    return msgtype.replace("/msg/", "/")


def is_image_type(msgtype: str) -> bool:
    """A camera topic: frames as images, or as packets of a video stream (`importers.video_packets`)."""
    return message_kind(msgtype) in ("sensor_msgs/Image", "sensor_msgs/CompressedImage", *VIDEO_PACKET_TYPES)


def stamp_ns(message: Any) -> int | None:
    """The header stamp in ns, when the message has one (Foxglove's schemas call it `timestamp`, unheaded)."""
    header = getattr(message, "header", None)
    stamp = getattr(header, "stamp", None) if header is not None else getattr(message, "timestamp", None)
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
        return numbers_at(message, path, msgtype=msgtype, field=source.field, where=where)

    return by_path


def numbers_at(value: Any, path: tuple[str, ...], *, msgtype: str, field: str, where: Any) -> np.ndarray:
    """The numbers at `path` in a message; through an array of messages (a hand's `fingers`), the rest of the
    path is followed in each element and their numbers concatenated in order."""
    for depth, part in enumerate(path):
        if isinstance(value, (list, tuple)):
            pieces = [numbers_at(element, path[depth:], msgtype=msgtype, field=field, where=where) for element in value]
            return np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.float32)
        if isinstance(value, dict) and part in value:
            value = value[part]
        elif hasattr(value, part):
            value = getattr(value, part)
        else:
            raise InvalidDatasetError(f"{where}: {msgtype} has no field {field!r} "
                                      f"(at {part!r}; it has {', '.join(sorted(field_names(value))) or 'no fields'})")
    return _numbers(value, where=where, field=field)


@functools.lru_cache(maxsize=None)
def _field_path(field: str) -> tuple[str, ...]:
    return tuple(field.split("."))


def field_names(value: Any) -> list[str]:
    """A message's fields in declaration order (rosbags' dataclasses, mcap's decoded objects and JSON keep it);
    none for numbers, text and arrays."""
    if isinstance(value, dict):
        return list(value)
    names = (getattr(value, "__dataclass_fields__", None) or getattr(value, "__slots__", None)
             or getattr(value, "__dict__", None) or {})
    return [n for n in names if not n.startswith("_")]


def _numbers(value: Any, *, where: Any, field: str) -> np.ndarray:
    if isinstance(value, (bool, int, float, np.number, np.bool_)):
        return np.array([value], dtype=np.float32)
    if isinstance(value, (bytes, bytearray)):
        return np.frombuffer(value, dtype=np.uint8).astype(np.float32)
    if isinstance(value, (list, tuple, np.ndarray)):
        try:
            return np.asarray(value, dtype=np.float32).reshape(-1)
        except (TypeError, ValueError):
            if isinstance(value, (list, tuple)) and value and all(field_names(v) for v in value):  # e.g. Vector3[]
                return np.concatenate([_numbers(v, where=where, field=field) for v in value])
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
    With mapped names, a message holding none of them is another driver's on a shared topic (an arm's and a
    hand's drivers both publishing /joint_states) and is not this source's sample: the reader returns None.
    """

    __slots__ = ("source", "learned", "wanted", "names", "order", "others")

    def __init__(self, source: Source, learned: dict[Source, tuple[str, ...]] | None = None) -> None:
        self.source, self.learned = source, learned
        self.wanted = tuple(source.names) if source.names is not None else None
        self.names: list[str] | None = None
        self.order: np.ndarray | None = None
        self.others: set[tuple[str, ...]] = set()  # name lists of other drivers' messages, skipped

    def __call__(self, message: Any, where: Any) -> np.ndarray | None:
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
            if tuple(names) in self.others:
                return None
            names = list(names)
            missing = [n for n in self.wanted if n not in names]
            if missing and self.source.names is not None and len(missing) == len(self.wanted):
                self.others.add(tuple(names))
                return None
            if missing:
                raise InvalidDatasetError(f"{where}: joint {missing[0]!r} not in the message (it has "
                                          f"{', '.join(names)}){self._hint()}")
            self.names, self.order = names, np.array([names.index(n) for n in self.wanted])
        return values[self.order]

    def _hint(self) -> str:
        if self.source.names is None:
            return (f"; {self.source.topic} carries messages with other joints (two drivers on one topic?): "
                    "name each source's joints with names = [...] in the mapping")
        return ""


# how each sensor_msgs/Image encoding (REP 118 and OpenCV's names) is laid out: its channels, the order
# to take them in for RGB, and the bytes per channel; 16-bit colour keeps its high byte
_COLOUR = {
    "rgb8": (3, (0, 1, 2), 1), "bgr8": (3, (2, 1, 0), 1), "8UC3": (3, (2, 1, 0), 1),
    "rgba8": (4, (0, 1, 2), 1), "bgra8": (4, (2, 1, 0), 1), "8UC4": (4, (2, 1, 0), 1),
    "mono8": (1, (0, 0, 0), 1), "8UC1": (1, (0, 0, 0), 1),
    "rgb16": (3, (0, 1, 2), 2), "bgr16": (3, (2, 1, 0), 2), "rgba16": (4, (0, 1, 2), 2),
    "bgra16": (4, (2, 1, 0), 2), "mono16": (1, (0, 0, 0), 2),
}
_YUV422 = {"yuv422": (1, 0, 2), "uyvy": (1, 0, 2), "yuv422_yuy2": (0, 1, 3), "yuyv": (0, 1, 3)}  # Y, U, V offsets
_DEPTH = {"16UC1": "u2", "32FC1": "f4"}
_COMPRESSED_DEPTH_HEADER = 12  # compressed_depth_image_transport's format and quantisation, before the PNG
SUPPORTED_ENCODINGS = (*_COLOUR, *_YUV422)


def is_depth(message: Any, msgtype: str) -> bool:
    kind = message_kind(msgtype)
    if kind == "sensor_msgs/CompressedImage":
        return "compresseddepth" in str(getattr(message, "format", "")).lower()
    return kind == "sensor_msgs/Image" and str(getattr(message, "encoding", "")) in _DEPTH


def depth_image(message: Any, size: tuple[int, int] | None, *, where: str) -> np.ndarray:
    """A depth image as float32 (H, W) in its own units (16UC1: exact, every uint16 is a float32; 32FC1:
    NaN and infinity, REP 118's "no reading", become 0 as in 16UC1); resized by nearest neighbour, so no
    depth is invented between surfaces. A compressedDepth message is a 16UC1 PNG behind a 12-byte header."""
    if not hasattr(message, "encoding"):
        depth = _compressed_depth(message, where=where)
    else:
        depth = _raw_depth(message, where=where)
    if size is not None and depth.shape != tuple(size):
        from PIL import Image

        depth = np.asarray(Image.fromarray(depth, mode="F").resize((size[1], size[0]), Image.NEAREST))
    return depth


def _raw_depth(message: Any, *, where: str) -> np.ndarray:
    height, width, encoding = int(message.height), int(message.width), str(message.encoding)
    kind = _DEPTH[encoding]
    item = int(kind[1])
    step = int(getattr(message, "step", 0)) or width * item
    data = np.frombuffer(bytes(message.data), dtype=(">" if getattr(message, "is_bigendian", 0) else "<") + kind)
    if data.size * item < step * height or step % item:
        raise InvalidDatasetError(f"{where}: {encoding} depth image data holds {data.size * item} bytes, "
                                  f"needs {step * height} (step {step})")
    depth = data[: step * height // item].reshape(height, step // item)[:, :width].astype(np.float32)
    depth[~np.isfinite(depth)] = 0.0
    return depth


def _compressed_depth(message: Any, *, where: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    form = str(getattr(message, "format", ""))
    if not form.startswith("16UC1"):
        raise InvalidDatasetError(f"{where}: compressedDepth format {form!r} is not supported (16UC1 PNG only; "
                                  "record the raw 32FC1 topic, or 16UC1)")
    try:
        with Image.open(io.BytesIO(bytes(message.data)[_COMPRESSED_DEPTH_HEADER:])) as picture:
            return np.asarray(picture, dtype=np.float32)
    except (UnidentifiedImageError, OSError) as error:
        raise InvalidDatasetError(f"{where}: cannot decode compressedDepth image ({error})") from None


def _raw_image(message: Any, *, where: str) -> np.ndarray:
    height, width, encoding = int(message.height), int(message.width), str(message.encoding)
    if encoding in _YUV422:
        return _yuv422_image(message, encoding, where=where)
    layout = _COLOUR.get(encoding)
    if layout is None:
        raise InvalidDatasetError(f"{where}: image encoding {encoding!r} is not supported "
                                  f"({', '.join(SUPPORTED_ENCODINGS)}; 16UC1, 32FC1 depth become numeric (H, W) features)")
    channels, order, item = layout
    step = int(getattr(message, "step", 0)) or width * channels * item
    rows = _rows(message, height, step, width * channels * item, where=where)
    if item == 2:  # the high byte of each 16-bit value
        rows = rows[:, 0::2] if getattr(message, "is_bigendian", 0) else rows[:, 1::2]
    image = rows.reshape(height, width, channels)[:, :, list(order)]
    return np.ascontiguousarray(image)


def _yuv422_image(message: Any, encoding: str, *, where: str) -> np.ndarray:
    """Packed 4:2:2 (two pixels in four bytes) to RGB with BT.601's studio-range coefficients, as OpenCV does."""
    height, width = int(message.height), int(message.width)
    if width % 2:
        raise InvalidDatasetError(f"{where}: {encoding} image width {width} is odd; 4:2:2 pairs pixels")
    step = int(getattr(message, "step", 0)) or width * 2
    pairs = _rows(message, height, step, width * 2, where=where).reshape(height, width // 2, 4).astype(np.float32)
    y_first, u_at, v_at = _YUV422[encoding]
    luma = np.stack([pairs[..., y_first], pairs[..., y_first + 2]], axis=-1).reshape(height, width)
    u = np.repeat(pairs[..., u_at], 2, axis=1) - 128.0
    v = np.repeat(pairs[..., v_at], 2, axis=1) - 128.0
    y = (luma - 16.0) * 1.164
    rgb = np.stack([y + 1.596 * v, y - 0.392 * u - 0.813 * v, y + 2.017 * u], axis=-1)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _rows(message: Any, height: int, step: int, row_bytes: int, *, where: str) -> np.ndarray:
    """The image's rows as bytes (H, row_bytes), dropping the padding `step` leaves at each row's end."""
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)
    if step < row_bytes or data.size < step * height:
        raise InvalidDatasetError(f"{where}: {message.encoding} image data holds {data.size} bytes, needs "
                                  f"{max(step, row_bytes) * height} ({height} rows of {row_bytes}, step {step})")
    return data[: step * height].reshape(height, step)[:, :row_bytes]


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
