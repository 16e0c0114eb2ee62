"""Message types beyond the sample scene, custom definitions, JSON MCAP, bad time; and the CLI."""

import json

import numpy as np
import pytest

from flywheel.errors import InvalidDatasetError
from flywheel.importers.mapping import load_mapping
from flywheel.importers.run import import_recordings

GRIP_MSG = "float32 force\nfloat32[3] direction\n"


def _stamp(t):
    return {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}


def write_various(path, *, backwards_at=None):
    """An MCAP (ROS 2 CDR) with Pose/Twist stamped, Bool, Joy, Float64MultiArray, bgr8 and mono8 images
    and a custom type whose definition is embedded."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        schema = {name: writer.register_msgdef(name, ts.generate_msgdef(name, ros_version=2)[0]) for name in (
            "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TwistStamped", "std_msgs/msg/Bool",
            "sensor_msgs/msg/Joy", "std_msgs/msg/Float64MultiArray", "sensor_msgs/msg/Image")}
        schema["my_pkg/msg/Grip"] = writer.register_msgdef("my_pkg/msg/Grip", GRIP_MSG)
        for k in range(31):
            t = 1_000_000_000 + k * 33_333_333
            stamp_t = t - 500_000_000 if backwards_at is not None and k == backwards_at else t
            header = {"stamp": _stamp(stamp_t), "frame_id": "base"}
            image = np.full((32, 48, 3), [10, 20, 30 + k], dtype=np.uint8)
            messages = [
                ("/pose", "geometry_msgs/msg/PoseStamped", {"header": header, "pose": {
                    "position": {"x": k * 1.0, "y": 2.0, "z": 3.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}),
                ("/twist", "geometry_msgs/msg/TwistStamped", {"header": header, "twist": {
                    "linear": {"x": 0.5, "y": 0.0, "z": -0.5}, "angular": {"x": 0.0, "y": 0.0, "z": 0.1}}}),
                ("/clutch", "std_msgs/msg/Bool", {"data": k % 2 == 0}),
                ("/joy", "sensor_msgs/msg/Joy", {"header": header, "axes": [0.1, -0.2], "buttons": [1, 0, k % 2]}),
                ("/gains", "std_msgs/msg/Float64MultiArray", {"layout": {"dim": [], "data_offset": 0},
                                                               "data": [1.0, 2.0, float(k)]}),
                ("/cam/bgr", "sensor_msgs/msg/Image", {"header": header, "height": 32, "width": 48, "encoding": "bgr8",
                                                       "is_bigendian": 0, "step": 144, "data": image.tobytes()}),
                ("/cam/mono", "sensor_msgs/msg/Image", {"header": header, "height": 32, "width": 48, "encoding": "mono8",
                                                        "is_bigendian": 0, "step": 48,
                                                        "data": np.full((32, 48), 100 + k, np.uint8).tobytes()}),
                ("/grip", "my_pkg/msg/Grip", {"force": 1.5 + k, "direction": [1.0, 0.0, 0.0]}),
            ]
            for topic, kind, body in messages:
                writer.write_message(topic, schema[kind], body, log_time=t, publish_time=t)
        writer.finish()
    return path


VARIOUS = '''
fps = 30
task = "test"
[features."observation.pose"]
sources = [{ topic = "/pose", field = "pose.position" }, { topic = "/pose", field = "pose.orientation" }]
[features."observation.twist"]
sources = [{ topic = "/twist", field = "twist.linear" }]
[features."observation.clutch"]
sources = [{ topic = "/clutch", field = "data" }]
stamp = "log"
[features."observation.joy"]
sources = [{ topic = "/joy", field = "axes" }, { topic = "/joy", field = "buttons" }]
[features."observation.gains"]
sources = [{ topic = "/gains", field = "data" }]
stamp = "log"
[features."observation.grip"]
sources = [{ topic = "/grip", field = "force" }, { topic = "/grip", field = "direction" }]
stamp = "log"
[features."observation.images.bgr"]
sources = [{ topic = "/cam/bgr" }]
[features."observation.images.mono"]
sources = [{ topic = "/cam/mono" }]
'''


def test_every_message_type_round_trips(store, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = write_various(tmp_path / "various.mcap")
    (tmp_path / "various.toml").write_text(VARIOUS)
    version = import_recordings(store, [str(path)], load_mapping(tmp_path / "various.toml"), into="D_v").commit.version
    frame = LeRobotDataset("t/v", root=store.path(version), video_backend="pyav")[5]
    np.testing.assert_array_equal(frame["observation.pose"].numpy(), [5.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(frame["observation.twist"].numpy(), [0.5, 0.0, -0.5])
    np.testing.assert_array_equal(frame["observation.clutch"].numpy(), [0.0])
    np.testing.assert_array_almost_equal(frame["observation.joy"].numpy(), [0.1, -0.2, 1.0, 0.0, 1.0])
    np.testing.assert_array_equal(frame["observation.gains"].numpy(), [1.0, 2.0, 5.0])
    np.testing.assert_array_equal(frame["observation.grip"].numpy(), [6.5, 1.0, 0.0, 0.0])
    bgr = (frame["observation.images.bgr"].numpy().transpose(1, 2, 0) * 255).round()
    assert np.abs(bgr - np.array([35, 20, 10])).mean() < 8  # bgr8 arrives as RGB
    mono = (frame["observation.images.mono"].numpy() * 255).round()
    assert np.abs(mono - 105).mean() < 8 and mono.shape[0] == 3


def test_images_too_small_to_encode_are_refused(store, tmp_path):
    from flywheel.sample_recordings import write_mcap

    path = write_mcap(tmp_path / "scene.mcap")
    (tmp_path / "tiny.toml").write_text('fps = 30\ntask = "t"\n[features."observation.images.wrist"]\n'
                                       'sources = [{ topic = "/wrist/image" }]\nresize = [8, 8]\n')
    with pytest.raises(InvalidDatasetError, match="scene.mcap: feature observation.images.wrist: .*too small to encode"):
        import_recordings(store, [str(path)], load_mapping(tmp_path / "tiny.toml"), into="D_tiny")


def test_a_camera_rate_the_av1_encoder_refuses_is_named(store, tmp_path):
    from flywheel.errors import UsageError
    from flywheel.sample_recordings import write_mcap

    path = write_mcap(tmp_path / "scene.mcap")
    (tmp_path / "fast.toml").write_text('fps = 500\ntask = "t"\n[features."observation.images.wrist"]\n'
                                       'sources = [{ topic = "/wrist/image" }]\n')
    with pytest.raises(UsageError, match=r"camera observation.images.wrist: 500 fps is more than libsvtav1 encodes "
                                         r"\(at most 240 fps\)"):  # was "Invalid argument: 'avcodec_open2(libsvtav1)'"
        import_recordings(store, [str(path)], load_mapping(tmp_path / "fast.toml"), into="D_fast")
    assert store.catalog.latest("D_fast") is None


def test_time_going_backwards_is_named(store, tmp_path):
    path = write_various(tmp_path / "backwards.mcap", backwards_at=10)
    (tmp_path / "various.toml").write_text(VARIOUS)
    with pytest.raises(InvalidDatasetError, match="backwards.mcap.*topic /pose: time goes backwards"):
        import_recordings(store, [str(path)], load_mapping(tmp_path / "various.toml"), into="D_b")


def test_json_encoded_mcap(store, tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema(name="Arm", encoding="jsonschema", data=b"{}")
        channel = writer.register_channel(topic="/arm", message_encoding="json", schema_id=schema)
        for k in range(10):
            body = json.dumps({"q": [k * 0.1, 1.0], "header": {"stamp": {"sec": 1, "nanosec": k * 100_000_000}}})
            writer.add_message(channel, log_time=10**9 + k * 10**8, publish_time=0, data=body.encode(), sequence=k)
        writer.finish()
    (tmp_path / "json.toml").write_text('fps = 10\ntask = "t"\n[features."observation.state"]\n'
                                        'sources = [{ topic = "/arm", field = "q" }]\n')
    version = import_recordings(store, [str(path)], load_mapping(tmp_path / "json.toml"), into="D_json").commit.version
    assert version.summary.frames == 10


def test_cli_bag_info_import_and_errors(cli, workspace, tmp_path):
    from flywheel.sample_recordings import sample_mapping, write_rosbag2

    bag = write_rosbag2(tmp_path / "run_ros2")
    mapping = tmp_path / "map.toml"
    mapping.write_text(sample_mapping())
    code, out, _ = cli("bag", "info", str(bag), "--json")
    assert code == 0 and json.loads(out)[0]["messages"] == 435
    code, out, _ = cli("import", str(bag), "--mapping", str(mapping), "--into", "D_real", "--json")
    data = json.loads(out)
    assert code == 0 and data["episodes"] == 1 and data["version"]["version"] == "v1"
    code, out, _ = cli("import", str(bag), "--mapping", str(mapping), "--into", "D_real")
    assert code == 0 and "already imported" in out
    more = [write_rosbag2(tmp_path / f"take_{i}", skip_arm_between=(0.2 * i, 0.2 * i + 0.02)) for i in (1, 2)]
    code, out, _ = cli("import", str(bag), *map(str, more), "--mapping", str(mapping), "--into", "D_real",
                       "--commit-every", "1")
    assert code == 0 and "into D_real@v3" in out and "in 2 versions: D_real@v2, D_real@v3" in out, out
    code, out, _ = cli("import", str(more[0]), "--mapping", str(mapping), "--into", "D_new", "--commit-every", "1",
                       "--json")
    assert code == 0 and json.loads(out)["versions"] == ["D_new@v1"]
    code, _, err = cli("import", str(bag), "--mapping", str(mapping), "--into", "D_x", "--commit-every", "0")
    assert code == 2 and "--commit-every 0" in err and err.count("\n") == 1
    assert "[features." in cli("import", "--example-mapping")[1]
    code, _, err = cli("import", str(tmp_path / "missing.mcap"), "--mapping", str(mapping), "--into", "D_x")
    assert code == 5 and "missing.mcap: no such file" in err and err.count("\n") == 1
    code, _, err = cli("import", str(bag), "--into", "D_x")
    assert code == 2 and "--mapping" in err


def test_ros1_encoded_mcap_and_string_feature(store, tmp_path):
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "ros1.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        channels = {}
        for topic, kind in (("/joints", "sensor_msgs/msg/JointState"), ("/phase", "std_msgs/msg/String")):
            text, _ = ts.generate_msgdef(kind, ros_version=1)
            schema = writer.register_schema(name=kind.replace("/msg/", "/"), encoding="ros1msg", data=text.encode())
            channels[topic] = (kind, writer.register_channel(topic=topic, message_encoding="ros1", schema_id=schema))
        T = ts.types
        for k in range(20):
            t = 10**9 + k * 50_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            joints = T["sensor_msgs/msg/JointState"](header=T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=""),
                                                     name=["a", "b"], position=np.array([k, -k], dtype=np.float64),
                                                     velocity=np.zeros(2), effort=np.zeros(2))
            phase = T["std_msgs/msg/String"](data="approach" if k < 10 else "lift")
            for topic, message in (("/joints", joints), ("/phase", phase)):
                kind, channel = channels[topic]
                writer.add_message(channel, log_time=t, publish_time=t, data=ts.serialize_ros1(message, kind), sequence=k)
        writer.finish()
    (tmp_path / "ros1.toml").write_text(
        'fps = 20\ntask = "t"\n[features."observation.state"]\n'
        'sources = [{ topic = "/joints", field = "position", names = ["b", "a"] }]\n'
        '[features."phase"]\nsources = [{ topic = "/phase" }]\nstamp = "log"\n')
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    version = import_recordings(store, [str(path)], load_mapping(tmp_path / "ros1.toml"), into="D_r1").commit.version
    assert version.summary.features["phase"].dtype == "string"
    dataset = LeRobotDataset("t/r1", root=store.path(version), video_backend="pyav")
    assert len(dataset) == 20
    np.testing.assert_array_equal(dataset[12]["observation.state"].numpy(), [-12.0, 12.0])
    assert dataset[12]["phase"] == "lift" and dataset[3]["phase"] == "approach"


def test_split_on_a_marker_topic(store, tmp_path):
    from flywheel.importers.run import Splitting
    from flywheel.sample_recordings import sample_mapping, write_mcap

    path = write_mcap(tmp_path / "scene.mcap")
    (tmp_path / "map.toml").write_text(sample_mapping())
    # the camera serves as a (very frequent) marker: each frame starts an episode and still feeds its feature
    report = import_recordings(store, [str(path)], load_mapping(tmp_path / "map.toml"), into="D_s",
                               splitting=Splitting(on_topic="/wrist/image"), skip_bad=False)
    assert report.episodes >= 2
    episodes = store.catalog.episodes(report.commit.version.key)
    assert [e.metadata["episode_in_file"] for e in episodes] == list(range(len(episodes)))
    assert all(e.metadata["source_origin_ns"] == 1_700_000_000_000_000_000 for e in episodes)


def test_depth_images_become_exact_numeric_features(store, tmp_path):
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    depth = (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) * 7) % 5000
    path = tmp_path / "depth.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        schema = writer.register_msgdef("sensor_msgs/msg/Image", ts.generate_msgdef("sensor_msgs/msg/Image", ros_version=2)[0])
        for k in range(6):
            t = 10**9 + k * 100_000_000
            writer.write_message("/depth", schema, {
                "header": {"stamp": _stamp(t), "frame_id": "cam"}, "height": 48, "width": 64, "encoding": "16UC1",
                "is_bigendian": 0, "step": 128, "data": (depth + k).astype("<u2").tobytes()}, log_time=t, publish_time=t)
        writer.finish()
    (tmp_path / "depth.toml").write_text('fps = 10\ntask = "t"\n[features."observation.depth.wrist"]\n'
                                         'sources = [{ topic = "/depth" }]\nresize = [24, 32]\n')
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    version = import_recordings(store, [str(path)], load_mapping(tmp_path / "depth.toml"), into="D_depth").commit.version
    assert version.summary.features["observation.depth.wrist"].shape == (24, 32)
    frame = LeRobotDataset("t/d", root=store.path(version), video_backend="pyav")[2]["observation.depth.wrist"].numpy()
    np.testing.assert_array_equal(frame, (depth + 2)[1::2, 1::2].astype(np.float32))  # nearest: pixel centres


def _joint_states_mcap(path, orders):
    """A ROS 1-encoded MCAP of /joints JointStates at 20 Hz, message k naming its joints in orders[k % len]."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    kind = "sensor_msgs/msg/JointState"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        text, _ = ts.generate_msgdef(kind, ros_version=1)
        schema = writer.register_schema(name="sensor_msgs/JointState", encoding="ros1msg", data=text.encode())
        channel = writer.register_channel(topic="/joints", message_encoding="ros1", schema_id=schema)
        T = ts.types
        for k in range(20):
            t = 10**9 + k * 50_000_000
            names = orders[k % len(orders)]
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            position = np.array([{"elbow": k, "shoulder": -k, "wrist": 100 + k}[n] for n in names], dtype=np.float64)
            message = T["sensor_msgs/msg/JointState"](header=T["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=""),
                                                      name=list(names), position=position,
                                                      velocity=np.zeros(len(names)), effort=np.zeros(len(names)))
            writer.add_message(channel, log_time=t, publish_time=t, data=ts.serialize_ros1(message, kind), sequence=k)
        writer.finish()
    return path


def test_joints_without_mapped_names_are_named_and_read_by_the_messages_names(store, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    first = _joint_states_mcap(tmp_path / "a.mcap", [("shoulder", "elbow", "wrist"), ("wrist", "shoulder", "elbow")])
    second = _joint_states_mcap(tmp_path / "b.mcap", [("elbow", "wrist", "shoulder")])  # another order throughout
    (tmp_path / "joints.toml").write_text('fps = 20\ntask = "t"\n[features."observation.state"]\n'
                                          'sources = [{ topic = "/joints", field = "position" }]\n')
    version = import_recordings(store, [str(first), str(second)], load_mapping(tmp_path / "joints.toml"),
                                into="D_joints").commit.version
    dataset = LeRobotDataset("t/joints", root=store.path(version), video_backend="pyav")
    assert dataset.meta.features["observation.state"]["names"] == ["shoulder", "elbow", "wrist"]  # the first message's
    for index in (0, 1, 7, 20, 33):  # frames of both files, from messages in either order
        k = int(dataset[index]["frame_index"])
        np.testing.assert_array_equal(dataset[index]["observation.state"].numpy(), [-k, k, 100 + k])


def _image_message(encoding, data, *, height, width, step, is_bigendian=0):
    from rosbags.typesys import Stores, get_typestore

    T = get_typestore(Stores.ROS2_HUMBLE).types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam")
    return T["sensor_msgs/msg/Image"](header=header, height=height, width=width, encoding=encoding,
                                      is_bigendian=is_bigendian, step=step, data=np.frombuffer(data, np.uint8))


@pytest.mark.parametrize("encoding, channels, order", [
    ("rgb8", 3, [0, 1, 2]), ("bgr8", 3, [2, 1, 0]), ("8UC3", 3, [2, 1, 0]), ("rgba8", 4, [0, 1, 2]),
    ("bgra8", 4, [2, 1, 0]), ("8UC4", 4, [2, 1, 0]), ("mono8", 1, [0, 0, 0]), ("8UC1", 1, [0, 0, 0]),
])
def test_eight_bit_encodings_arrive_as_rgb_with_row_padding_dropped(encoding, channels, order):
    from flywheel.importers.extract import extract
    from flywheel.importers.mapping import Source

    pixels = np.random.default_rng(0).integers(0, 256, (5, 6, channels), dtype=np.uint8)
    padded = np.concatenate([pixels.reshape(5, 6 * channels), np.full((5, 3), 77, np.uint8)], axis=1)  # 3 bytes of padding
    message = _image_message(encoding, padded.tobytes(), height=5, width=6, step=6 * channels + 3)
    image = extract(message, "sensor_msgs/msg/Image", Source(topic="/cam"), where="f.mcap")
    np.testing.assert_array_equal(image, pixels[:, :, order])


@pytest.mark.parametrize("encoding", ["rgb16", "bgr16", "mono16"])
@pytest.mark.parametrize("big_endian", [0, 1])
def test_sixteen_bit_encodings_keep_their_high_byte(encoding, big_endian):
    from flywheel.importers.extract import extract
    from flywheel.importers.mapping import Source

    channels = 1 if encoding == "mono16" else 3
    values = np.random.default_rng(1).integers(0, 65536, (4, 6, channels)).astype(">u2" if big_endian else "<u2")
    message = _image_message(encoding, values.tobytes(), height=4, width=6, step=6 * channels * 2, is_bigendian=big_endian)
    image = extract(message, "sensor_msgs/msg/Image", Source(topic="/cam"), where="f.mcap")
    expected = (values.astype(np.int64) >> 8).astype(np.uint8)
    expected = {"rgb16": expected, "bgr16": expected[:, :, ::-1], "mono16": np.repeat(expected, 3, axis=2)}[encoding]
    np.testing.assert_array_equal(image, expected)


@pytest.mark.parametrize("encoding, opencv_code", [("yuv422", "COLOR_YUV2RGB_UYVY"), ("uyvy", "COLOR_YUV2RGB_UYVY"),
                                                   ("yuv422_yuy2", "COLOR_YUV2RGB_YUYV"), ("yuyv", "COLOR_YUV2RGB_YUYV")])
def test_packed_yuv422_converts_as_opencv_does(encoding, opencv_code):
    import cv2

    from flywheel.importers.extract import extract
    from flywheel.importers.mapping import Source

    packed = np.random.default_rng(2).integers(16, 236, (6, 8, 2), dtype=np.uint8)  # 8 pixels a row, two bytes each
    message = _image_message(encoding, packed.tobytes(), height=6, width=8, step=16)
    image = extract(message, "sensor_msgs/msg/Image", Source(topic="/cam"), where="f.mcap")
    reference = cv2.cvtColor(packed, getattr(cv2, opencv_code))
    assert image.shape == reference.shape == (6, 8, 3)
    assert np.abs(image.astype(int) - reference.astype(int)).max() <= 2  # OpenCV rounds in fixed point


def test_unsupported_and_short_images_are_refused_naming_the_encoding():
    from flywheel.importers.extract import extract
    from flywheel.importers.mapping import Source

    bayer = _image_message("bayer_rggb8", bytes(24), height=4, width=6, step=6)
    with pytest.raises(InvalidDatasetError, match=r"f.mcap: image encoding 'bayer_rggb8' is not supported \(rgb8, bgr8"):
        extract(bayer, "sensor_msgs/msg/Image", Source(topic="/cam"), where="f.mcap")
    short = _image_message("rgba8", bytes(90), height=4, width=6, step=24)
    with pytest.raises(InvalidDatasetError, match=r"f.mcap: rgba8 image data holds 90 bytes, needs 96 \(4 rows of 24"):
        extract(short, "sensor_msgs/msg/Image", Source(topic="/cam"), where="f.mcap")
    odd = _image_message("yuv422", bytes(30), height=3, width=5, step=10)
    with pytest.raises(InvalidDatasetError, match="width 5 is odd"):
        extract(odd, "sensor_msgs/msg/Image", Source(topic="/cam"), where="f.mcap")


def test_float_and_compressed_depth_become_numeric_features(store, tmp_path):
    """32FC1 (metres, NaN where nothing was measured: REP 118) and compressed_depth_image_transport's
    16UC1 PNG behind its 12-byte header, as depth cameras' ROS drivers publish them."""
    import cv2
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    metres = np.linspace(0.3, 4.0, 12 * 16, dtype=np.float32).reshape(12, 16)
    metres[2, 3], metres[5, 7] = np.nan, np.inf
    millimetres = (np.arange(12 * 16, dtype=np.uint16).reshape(12, 16) * 97) % 6000
    encoded, png = cv2.imencode(".png", millimetres)  # what the transport itself calls (cv::imencode)
    assert encoded
    path = tmp_path / "depth.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        raw = writer.register_msgdef("sensor_msgs/msg/Image", ts.generate_msgdef("sensor_msgs/msg/Image", ros_version=2)[0])
        packed = writer.register_msgdef("sensor_msgs/msg/CompressedImage",
                                        ts.generate_msgdef("sensor_msgs/msg/CompressedImage", ros_version=2)[0])
        for k in range(5):
            t = 10**9 + k * 100_000_000
            header = {"stamp": _stamp(t), "frame_id": "cam"}
            writer.write_message("/depth/float", raw, {"header": header, "height": 12, "width": 16, "encoding": "32FC1",
                                                       "is_bigendian": 0, "step": 64, "data": (metres + k).tobytes()},
                                 log_time=t, publish_time=t)
            writer.write_message("/depth/compressed", packed, {"header": header, "format": "16UC1; compressedDepth png",
                                                               "data": bytes(12) + png.tobytes()}, log_time=t, publish_time=t)
        writer.finish()
    (tmp_path / "depth.toml").write_text('fps = 10\ntask = "t"\n[features."observation.depth.float"]\n'
                                         'sources = [{ topic = "/depth/float" }]\n'
                                         '[features."observation.depth.packed"]\nsources = [{ topic = "/depth/compressed" }]\n')
    version = import_recordings(store, [str(path)], load_mapping(tmp_path / "depth.toml"), into="D_depth").commit.version
    frame = LeRobotDataset("t/d", root=store.path(version), video_backend="pyav")[3]
    expected = np.where(np.isfinite(metres), metres + 3, 0.0).astype(np.float32)
    np.testing.assert_array_equal(frame["observation.depth.float"].numpy(), expected)
    np.testing.assert_array_equal(frame["observation.depth.packed"].numpy(), millimetres.astype(np.float32))


TACTILE_MSG = "std_msgs/Header header\nFinger[5] fingers\n"
FINGER_MSG = "float32[3] force\n"


def write_humble_bag(path):
    """A ROS 2 Humble sqlite3 bag (metadata version 5, schema 3): no message definitions are stored, so its
    custom tactile type is known only to whoever has the .msg files. rosbags writes versions 8 and 9 only,
    so one is written and brought to Humble's layout (the tables and fields Humble does not have dropped)."""
    import sqlite3

    import yaml
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register({**get_types_from_msg(TACTILE_MSG, "hand_msgs/msg/Tactile"),
                 **get_types_from_msg(FINGER_MSG, "hand_msgs/msg/Finger")})
    Tactile, Finger = ts.types["hand_msgs/msg/Tactile"], ts.types["hand_msgs/msg/Finger"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9) as writer:
        connection = writer.add_connection("/hand/tactile", "hand_msgs/msg/Tactile", typestore=ts)
        for k in range(31):
            t = 1_000_000_000 + k * 33_333_333
            fingers = [Finger(force=np.array([k, finger, 1.0], dtype=np.float32)) for finger in range(5)]
            message = Tactile(header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="hand"),
                              fingers=fingers)
            writer.write(connection, t, ts.serialize_cdr(message, "hand_msgs/msg/Tactile"))
    (database,) = path.glob("*.db3")
    with sqlite3.connect(database) as db:
        db.execute("DROP TABLE message_definitions")
        db.execute("DROP TABLE metadata")
        db.execute("UPDATE schema SET schema_version = 3, ros_distro = 'humble'")
        db.execute("ALTER TABLE topics DROP COLUMN type_description_hash")
    metadata = yaml.safe_load((path / "metadata.yaml").read_text())
    info = metadata["rosbag2_bagfile_information"]
    info["version"] = 5
    for key in ("custom_data", "ros_distro"):
        info.pop(key, None)
    for topic in info["topics_with_message_count"]:
        topic["topic_metadata"].pop("type_description_hash", None)
        topic["topic_metadata"]["offered_qos_profiles"] = ""
    (path / "metadata.yaml").write_text(yaml.safe_dump(metadata))
    return path


def test_custom_types_of_a_bag_without_definitions_come_from_msg_files(store, tmp_path, cli, workspace):
    from flywheel.importers.message_definitions import load_message_definitions

    bag = write_humble_bag(tmp_path / "humble_run")
    package = tmp_path / "src" / "hand_msgs" / "msg"
    package.mkdir(parents=True)
    (package / "Tactile.msg").write_text(TACTILE_MSG)
    (package / "Finger.msg").write_text(FINGER_MSG)
    mapping_file = tmp_path / "map.toml"
    mapping_file.write_text('fps = 30\ntask = "t"\n[features."observation.tactile.force"]\n'
                            'sources = [{ topic = "/hand/tactile", field = "fingers.force" }]\nshape = [5, 3]\n')
    mapping = load_mapping(mapping_file)
    with pytest.raises(InvalidDatasetError, match=r"topic /hand/tactile: message type hand_msgs/msg/Tactile is not "
                                                  r"defined in the recording .* give its package's msg folder with --msg"):
        import_recordings(store, [str(bag)], mapping, into="D_hand")  # it said "unreadable recording ('hand_msgs...')"
    code, out, _ = cli("bag", "info", str(bag), "--json")  # says so before an import is tried
    assert code == 0 and [t["defined"] for t in json.loads(out)[0]["topics"]] == [False]
    assert "needs its package's msg folder (--msg PATH)" in cli("bag", "info", str(bag))[1]
    definitions = load_message_definitions([tmp_path / "src"])
    assert sorted(definitions) == ["hand_msgs/msg/Finger", "hand_msgs/msg/Tactile"]
    report = import_recordings(store, [str(bag)], mapping, into="D_hand", definitions=definitions)
    version = report.commit.version
    assert version.lineage.params["message_definitions"] == definitions  # what decoded it, kept with the version
    from flywheel.tables import column_values, read_parquet

    frames = read_parquet(store.path(version) / "data" / "chunk-000" / "file-000.parquet")
    forces = column_values(frames["observation.tactile.force"])
    assert forces.shape[1:] == (5, 3) and np.array_equal(forces[:, :, 1], np.tile(np.arange(5.0), (len(forces), 1)))
    code, out, err = cli("import", str(bag), "--mapping", str(mapping_file), "--into", "D_cli",
                         "--msg", str(package / "Tactile.msg"), "--msg", str(package / "Finger.msg"))
    assert code == 0, err
    for wrong, message in ((tmp_path / "map.toml", "is read from PKG/msg/NAME.msg"),
                           (tmp_path / "nowhere", "no such file or folder"),
                           (bag, "no .msg file in it")):
        code, _, err = cli("import", str(bag), "--mapping", str(mapping_file), "--into", "D_x", "--msg", str(wrong))
        assert code == 2 and message in err and err.count("\n") == 1, err


def test_a_field_path_through_an_array_of_messages_takes_it_from_each_element():
    from rosbags.typesys import Stores, get_typestore

    from flywheel.importers.extract import extract
    from flywheel.importers.mapping import Source

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Pose, Point, Quaternion = (ts.types[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    poses = [Pose(position=Point(x=i, y=10 + i, z=20 + i), orientation=Quaternion(x=0, y=0, z=0, w=1)) for i in range(3)]
    message = ts.types["geometry_msgs/msg/PoseArray"](header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
                                                      poses=poses)
    where = "poses.bag: topic /objects"
    got = extract(message, "geometry_msgs/msg/PoseArray", Source("/objects", "poses.position.x"), where=where)
    assert got.tolist() == [0, 1, 2]
    got = extract(message, "geometry_msgs/msg/PoseArray", Source("/objects", "poses.position"), where=where)
    assert got.tolist() == [0, 10, 20, 1, 11, 21, 2, 12, 22]  # each Point as x, y, z, in the array's order
    with pytest.raises(InvalidDatasetError, match="field 'poses': is .*Pose, not numbers"):  # position and orientation
        extract(message, "geometry_msgs/msg/PoseArray", Source("/objects", "poses"), where=where)
    with pytest.raises(InvalidDatasetError, match=r"has no field 'poses.pos' \(at 'pos'; it has orientation, position\)"):
        extract(message, "geometry_msgs/msg/PoseArray", Source("/objects", "poses.pos"), where=where)


@pytest.mark.parametrize("files, message", [
    ({"hand_msgs/msg/Tactile.msg": "float32[ x\n"}, r"hand_msgs/msg/Tactile: not a valid message definition"),
    ({"hand_msgs/msg/Tactile.msg": TACTILE_MSG}, r"hand_msgs/msg/Tactile field 'fingers' is of type "
                                                 r"hand_msgs/msg/Finger, which no .msg file given defines"),
    ({"std_msgs/msg/Header.msg": "float64 z\n"}, r"'std_msgs/msg/Header' is already present with different definition"),
])
def test_msg_files_that_cannot_decode_a_bag_are_refused_before_it_is_read(tmp_path, files, message):
    from flywheel.errors import UsageError
    from flywheel.importers.message_definitions import load_message_definitions

    for relative, text in files.items():
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text(text)
    with pytest.raises(UsageError, match=message):
        load_message_definitions([tmp_path])
