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
