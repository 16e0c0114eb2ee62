"""Sample robot recordings written with the real writers (rosbags ROS 1, ROS 2 sqlite3 / mcap; mcap_ros2).

One scene: arm joints (6) and hand joints (3, published out of order) at 100 Hz, a tactile array (15
floats) and a wrist wrench at 100 Hz, an RGB camera at 30 Hz; 1 s long. The demo imports one; the
tests import every format and compare the frames with the values below.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

ARM = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
HAND = ["thumb", "index", "middle"]
DURATION_NS = 1_000_000_000
FAST_NS = 10_000_000  # 100 Hz
CAMERA_NS = 33_333_333  # 30 Hz
START_NS = 1_700_000_000_000_000_000


def arm_position(t_ns: int) -> np.ndarray:
    return (np.arange(6) * 0.1 + (t_ns - START_NS) / 1e9).astype(np.float64)


def tactile(t_ns: int) -> np.ndarray:
    return (np.arange(15) + (t_ns - START_NS) / 1e8).astype(np.float32)


def camera(t_ns: int) -> np.ndarray:
    step = (t_ns - START_NS) // CAMERA_NS
    ys, xs = np.mgrid[0:32, 0:48]
    return np.stack([(xs * 5 + step * 7) % 256, (ys * 7) % 256, np.full_like(xs, 128)], axis=-1).astype(np.uint8)


def scene(*, compressed: bool = False, skip_arm_between: tuple[float, float] | None = None,
          silence_between: tuple[float, float] | None = None,
          joint_topic: str | None = None) -> list[tuple[int, str, str, str]]:
    """The events of the scene; `joint_topic` has the arm's and the hand's drivers both publish their
    JointStates there (as two drivers publishing /joint_states do), instead of on a topic each."""
    events = []
    arm_topic, hand_topic = (joint_topic, joint_topic) if joint_topic else ("/arm/joint_states", "/hand/joint_states")
    for t in range(START_NS, START_NS + DURATION_NS + 1, FAST_NS):
        if skip_arm_between is None or not (skip_arm_between[0] <= (t - START_NS) / 1e9 < skip_arm_between[1]):
            events.append((t, arm_topic, "sensor_msgs/msg/JointState", "arm"))
        events.append((t + (FAST_NS // 2 if joint_topic else 0), hand_topic, "sensor_msgs/msg/JointState", "hand"))
        events.append((t, "/hand/tactile", "std_msgs/msg/Float32MultiArray", "tactile"))
        events.append((t, "/wrist/wrench", "geometry_msgs/msg/WrenchStamped", "wrench"))
    kind = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    topic = "/wrist/image/compressed" if compressed else "/wrist/image"
    for index in range(DURATION_NS // CAMERA_NS + 1):
        events.append((START_NS + index * CAMERA_NS, topic, kind, "camera"))
    if silence_between is not None:
        events = [e for e in events if not silence_between[0] <= (e[0] - START_NS) / 1e9 < silence_between[1]]
    return sorted(events, key=lambda e: (e[0], e[1]))


def header(ts, t: int, frame: str = "base"):
    """A Header for ROS 2 or, with its sequence number, ROS 1."""
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
    extra = {"seq": 0} if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__ else {}
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)


def build(ts, kind: str, t: int):
    """A rosbags message object of one event."""
    T = ts.types
    header_ = header(ts, t)
    if kind == "arm":
        return T["sensor_msgs/msg/JointState"](header=header_, name=ARM, position=arm_position(t),
                                               velocity=np.zeros(6), effort=np.zeros(6))
    if kind == "hand":
        values = np.array([3.0, 1.0, 2.0]) + (t - START_NS) / 1e9
        return T["sensor_msgs/msg/JointState"](header=header_, name=["middle", "thumb", "index"], position=values,
                                               velocity=np.zeros(3), effort=np.zeros(3))
    if kind == "tactile":
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        return T["std_msgs/msg/Float32MultiArray"](layout=layout, data=tactile(t))
    if kind == "wrench":
        vector = T["geometry_msgs/msg/Vector3"]
        wrench = T["geometry_msgs/msg/Wrench"](force=vector(x=1.0, y=2.0, z=(t - START_NS) / 1e9),
                                               torque=vector(x=0.0, y=0.0, z=0.0))
        return T["geometry_msgs/msg/WrenchStamped"](header=header_, wrench=wrench)
    image = camera(t)
    return T["sensor_msgs/msg/Image"](header=header_, height=image.shape[0], width=image.shape[1], encoding="rgb8",
                                      is_bigendian=0, step=image.shape[1] * 3, data=image.reshape(-1))


def build_compressed(ts, t: int):
    from PIL import Image

    T = ts.types
    buffer = io.BytesIO()
    Image.fromarray(camera(t)).save(buffer, format="PNG")
    return T["sensor_msgs/msg/CompressedImage"](header=header(ts, t, "cam"),
                                                format="png", data=np.frombuffer(buffer.getvalue(), dtype=np.uint8))


def _message(ts, kind, t, compressed):
    return build_compressed(ts, t) if kind == "camera" and compressed else build(ts, kind, t)


def _write_rosbags(writer, ts, serialize, *, compressed: bool, **options) -> None:
    """The scene through a rosbags writer (ROS 1 or ROS 2), one connection per topic."""
    connections = {}
    for t, topic, msgtype, kind in scene(compressed=compressed, **options):
        if topic not in connections:
            connections[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        writer.write(connections[topic], t, serialize(_message(ts, kind, t, compressed), msgtype))


def write_rosbag2(path: Path, *, storage: str = "sqlite3", compressed: bool = False, zstd: str | None = None,
                  **options) -> Path:
    """A ROS 2 bag folder (sqlite3 or mcap storage) written with rosbags; `zstd` "file" or "message" compresses
    it as `ros2 bag record --compression-mode` does (a .db3.zstd file, or each message)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=9, storage_plugin=plugin)
    if zstd is not None:
        writer.set_compression(CompressionMode[zstd.upper()], CompressionFormat.ZSTD)
    with writer:
        _write_rosbags(writer, ts, ts.serialize_cdr, compressed=compressed, **options)
    return path


def write_rosbag1(path: Path, *, compressed: bool = False, **options) -> Path:
    """A ROS 1 bag written with rosbags."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as writer:
        _write_rosbags(writer, ts, ts.serialize_ros1, compressed=compressed, **options)
    return path


def write_mcap(path: Path, *, compressed: bool = False, stored_order: str = "time", chunk_bytes: int | None = None,
               **options) -> Path:
    """A plain MCAP file written with mcap_ros2's writer (ROS 2 CDR), message definitions embedded.

    `stored_order` "time" writes messages in log-time order, as recorders do; "reversed" writes them last to
    first, in one chunk; "reversed-chunks" writes each message in a chunk of its own, last to first, so the
    chunk index itself is out of time order. Both are legal MCAP: readers order by log time. `chunk_bytes`
    sets the writer's chunk size (a recorder's files hold many chunks).
    """
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    events = scene(compressed=compressed, **options)
    chunk_size = chunk_bytes or {"time": 1024 * 1024, "reversed": 2**30, "reversed-chunks": 1}[stored_order]
    if stored_order != "time":
        events = events[::-1]
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size)
        schemas = {}
        for t, topic, msgtype, kind in events:
            if msgtype not in schemas:
                text, _ = ts.generate_msgdef(msgtype, ros_version=2)
                schemas[msgtype] = writer.register_msgdef(msgtype, text)
            writer.write_message(topic, schemas[msgtype], _as_dict(_message(ts, kind, t, compressed)),
                                 log_time=t, publish_time=t)
        writer.finish()
    return path


def _as_dict(message):
    from dataclasses import fields, is_dataclass

    if is_dataclass(message):
        return {f.name: _as_dict(getattr(message, f.name)) for f in fields(message) if not f.name.startswith("__")}
    if isinstance(message, np.ndarray):
        return message.tolist() if message.dtype != np.uint8 else bytes(message)
    if isinstance(message, list):
        return [_as_dict(m) for m in message]
    return message


SAMPLE_MAPPING = '''
fps = 30
task = "pick up the object on the table and place it in the box"

[features."observation.state"]
sources = [
  { topic = "/arm/joint_states", field = "position", names = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"] },
  { topic = "/hand/joint_states", field = "position", names = ["thumb", "index", "middle"] },
]
max_age = 0.05

[features."observation.tactile.force"]
sources = [{ topic = "/hand/tactile", field = "data" }]
shape = [5, 3]

[features."observation.effort"]
sources = [{ topic = "/wrist/wrench", field = "wrench.force" }]
sync = "nearest"

[features."observation.images.wrist"]
sources = [{ topic = "TOPIC" }]
max_age = 0.05
'''

WRITERS = {"ros1": write_rosbag1, "ros2-sqlite3": write_rosbag2,
           "ros2-mcap": lambda path, **options: write_rosbag2(path, storage="mcap", **options), "mcap": write_mcap}
SUFFIX = {"ros1": ".bag", "ros2-sqlite3": "", "ros2-mcap": "", "mcap": ".mcap"}


def sample_mapping(camera_topic: str = "/wrist/image") -> str:
    """The mapping that turns the sample scene into the data contract's features."""
    return SAMPLE_MAPPING.replace("TOPIC", camera_topic)


COMPRESSED_VIDEO_MSG = ("builtin_interfaces/Time timestamp\nstring frame_id\nuint8[] data\nstring format\n"
                        "================================================================================\n"
                        "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")


FFMPEG_PACKET_MSG = ("std_msgs/Header header\nint32 width\nint32 height\nstring encoding\nuint64 pts\nuint8 flags\n"
                     "bool is_bigendian\nuint8[] data\n"
                     "================================================================================\n"
                     "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
                     "================================================================================\n"
                     "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")


def write_video_mcap(path: Path, *, skip_packets: int = 0, keyframe_every: int = 10, video_format: str = "h264",
                     frames: int = 30, ffmpeg_packets: bool = False) -> Path:
    """An MCAP file whose camera is a foxglove_msgs/CompressedVideo stream (H.264 by libx264, zero latency,
    a keyframe every `keyframe_every` frames; the first `skip_packets` packets left out, as a recording
    started mid-stream) at 30 Hz, stamped in `timestamp` and logged 5 ms later, beside the arm's JointStates
    at 60 Hz; with `ffmpeg_packets`, ffmpeg_image_transport's FFMPEGPacket messages (header-stamped, the
    encoder named in `encoding`) instead. The camera's frames are `camera(t)` of the scene."""
    from fractions import Fraction

    import av
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    encoder = av.CodecContext.create("libx264" if video_format == "h264" else video_format, "w")
    encoder.width, encoder.height, encoder.pix_fmt = 48, 32, "yuv420p"
    encoder.time_base, encoder.framerate, encoder.gop_size = Fraction(1, 30), Fraction(30), keyframe_every
    encoder.options = {"tune": "zerolatency", "preset": "ultrafast", "crf": "12"}
    packets = []
    for index in range(frames):
        picture = av.VideoFrame.from_ndarray(camera(START_NS + index * CAMERA_NS), format="rgb24").reformat(format="yuv420p")
        picture.pts = index
        packets.extend(bytes(packet) for packet in encoder.encode(picture))
    packets.extend(bytes(packet) for packet in encoder.encode(None))
    text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        video = (writer.register_msgdef("ffmpeg_image_transport_msgs/msg/FFMPEGPacket", FFMPEG_PACKET_MSG)
                 if ffmpeg_packets else writer.register_msgdef("foxglove_msgs/msg/CompressedVideo", COMPRESSED_VIDEO_MSG))
        joints = writer.register_msgdef("sensor_msgs/msg/JointState", text)
        for step in range(frames * 2):
            t = START_NS + step * CAMERA_NS // 2
            stamp = {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}
            writer.write_message("/arm/joint_states", joints, {"header": {"stamp": stamp, "frame_id": "base"},
                                 "name": ARM, "position": arm_position(t).tolist(), "velocity": [], "effort": []},
                                 log_time=t, publish_time=t)
            index = step // 2
            if step % 2 == 0 and index >= skip_packets:
                t_cam = START_NS + index * CAMERA_NS
                cam_stamp = {"sec": t_cam // 1_000_000_000, "nanosec": t_cam % 1_000_000_000}
                body = ({"header": {"stamp": cam_stamp, "frame_id": "cam"}, "width": 48, "height": 32,
                         "encoding": "libx264", "pts": index, "flags": 0, "is_bigendian": False,
                         "data": packets[index]} if ffmpeg_packets else
                        {"timestamp": cam_stamp, "frame_id": "cam", "data": packets[index], "format": video_format})
                writer.write_message("/wrist/video", video, body, log_time=t_cam + 5_000_000, publish_time=t_cam)
        writer.finish()
    return path
