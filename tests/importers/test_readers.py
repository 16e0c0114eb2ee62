"""Reading recordings: those their recorder did not close (each refusal names the tool that restores the file),
and MCAP's ROS 2 messages decoded as mcap_ros2 decodes them."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flywheel.errors import InvalidDatasetError
from flywheel.importers.readers import open_recording


def test_a_sqlite_bag_folder_without_its_metadata_names_the_reindex(tmp_path):
    from flywheel.importers.readers import expand_paths
    from flywheel.sample_recordings import write_rosbag2

    bag = write_rosbag2(tmp_path / "run")
    (bag / "metadata.yaml").unlink()  # what a recorder killed before closing leaves
    assert any(bag.glob("*.db3"))  # rosbag2's default storage
    with pytest.raises(InvalidDatasetError, match=r"without its metadata.yaml .*ros2 bag reindex"):
        expand_paths([str(bag)])


def test_a_cut_ros1_bag_and_an_active_one_name_rosbag_reindex(tmp_path):
    from flywheel.sample_recordings import write_rosbag1

    whole = write_rosbag1(tmp_path / "run.bag").read_bytes()
    cut, active = tmp_path / "cut.bag", tmp_path / "run.bag.active"
    for path in (cut, active):
        path.write_bytes(whole[: len(whole) * 6 // 10])
    with pytest.raises(InvalidDatasetError, match=r"cut.bag: unreadable ROS 1 bag; .*`rosbag reindex .*cut.bag`"):
        open_recording(cut)
    with pytest.raises(InvalidDatasetError, match=r"run.bag.active: an unfinished ROS 1 bag .*rosbag reindex"):
        open_recording(active)  # was: "not a ROS 1 bag (.bag), ROS 2 bag folder ... or MCAP file"


def test_a_glob_that_matches_nothing_says_so(tmp_path):
    from flywheel.importers.readers import expand_paths
    from flywheel.sample_recordings import write_mcap

    write_mcap(tmp_path / "run_1.mcap")
    assert expand_paths([str(tmp_path / "run_*.mcap")]) == [tmp_path / "run_1.mcap"]
    with pytest.raises(InvalidDatasetError, match=r"run_\*.bag: matches no file or folder$"):
        expand_paths([str(tmp_path / "run_*.bag")])  # it said "no such file or folder", as of a file named so


def _same_message(ours, theirs, where: str = "") -> None:
    """`ours` (rosbags' message objects) holds what `theirs` (mcap_ros2's) does, field by field."""
    from dataclasses import fields, is_dataclass

    import numpy as np

    if is_dataclass(ours):
        for field in (f for f in fields(ours) if not f.name.startswith("__")):  # rosbags' own __msgtype__
            _same_message(getattr(ours, field.name), getattr(theirs, field.name), f"{where}.{field.name}")
    elif isinstance(ours, np.ndarray):  # primitive arrays: numpy here, lists or bytes there
        expected = np.frombuffer(theirs, np.uint8) if isinstance(theirs, bytes) else np.asarray(theirs)
        assert ours.shape == expected.shape, where
        np.testing.assert_array_equal(ours, expected.astype(ours.dtype), err_msg=where)
    elif isinstance(ours, list):
        assert len(ours) == len(theirs), where
        for i, (a, b) in enumerate(zip(ours, theirs)):
            _same_message(a, b, f"{where}[{i}]")
    elif isinstance(ours, float):
        assert ours == theirs or (ours != ours and theirs != theirs), where  # NaN is NaN
    else:
        assert ours == theirs, where


def _decoded_both_ways(path):
    """Every message of an MCAP file, as the importer reads it and as mcap's reader with mcap_ros2 decodes it."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    recording = open_recording(path)
    try:
        topics = set(recording.topics())
        ours = [(m.topic, m.log_ns, m.message) for m in recording.messages(topics)]
    finally:
        recording.close()
    with open(path, "rb") as stream:
        theirs = [(c.topic, m.log_time, decoded) for _, c, m, decoded in
                  make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=topics)]
    return ours, theirs


@pytest.mark.parametrize("writer", ["scene", "compressed scene", "various types", "video packets"])
def test_ros2_mcap_messages_decode_as_mcap_ros2_decodes_them(writer, tmp_path):
    """MCAP's ROS 2 channels go through rosbags' CDR deserialiser (numpy arrays; it is the bags' decoder too):
    every field of every message is what mcap_ros2's decoder gives."""
    from flywheel import sample_recordings as samples

    from test_message_types import write_various

    path = {"scene": lambda p: samples.write_mcap(p), "compressed scene": lambda p: samples.write_mcap(p, compressed=True),
            "various types": write_various, "video packets": lambda p: samples.write_video_mcap(p)}[writer](
        tmp_path / "file.mcap")
    ours, theirs = _decoded_both_ways(path)
    assert len(ours) == len(theirs) > 30
    for (topic, stamp, message), (their_topic, their_stamp, decoded) in zip(ours, theirs):
        assert (topic, stamp) == (their_topic, their_stamp)
        assert type(message).__module__.startswith("rosbags"), topic
        _same_message(message, decoded, topic)


@given(names=st.lists(st.text(max_size=8), max_size=6), data=st.data(),
       taxels=st.lists(st.floats(width=32), max_size=40))
@settings(max_examples=40)
def test_any_joint_state_and_float_array_decodes_as_mcap_ros2_decodes_it(names, data, taxels):
    import tempfile
    from pathlib import Path

    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    values = st.lists(st.floats(), min_size=len(names), max_size=len(names))
    position, effort = data.draw(values), data.draw(values)
    types = get_typestore(Stores.ROS2_HUMBLE)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "drawn.mcap"
        with open(path, "wb") as stream:
            writer = Writer(stream)
            joints, floats = (writer.register_msgdef(name, types.generate_msgdef(name, ros_version=2)[0])
                              for name in ("sensor_msgs/msg/JointState", "std_msgs/msg/Float32MultiArray"))
            header = {"stamp": {"sec": 1, "nanosec": 5}, "frame_id": "base"}
            writer.write_message("/joints", joints, {"header": header, "name": names, "position": position,
                                                     "velocity": [], "effort": effort}, log_time=1, publish_time=1)
            writer.write_message("/taxels", floats, {"layout": {"dim": [{"label": "x", "size": len(taxels), "stride": 1}],
                                                                "data_offset": 0}, "data": taxels},
                                 log_time=2, publish_time=2)
            writer.finish()
        ours, theirs = _decoded_both_ways(path)
    assert len(ours) == len(theirs) == 2
    for (_, _, message), (_, _, decoded) in zip(ours, theirs):
        _same_message(message, decoded)


def test_a_channel_rosbags_cannot_read_is_read_by_mcap_ros2_from_then_on(tmp_path):
    """rosbags parses definitions leniently, so one it gets wrong shows only when a message is read: from that
    message on, the channel is decoded by mcap_ros2 (no such definition was found to write here, so rosbags'
    failure is stood in for)."""
    from mcap.reader import make_reader

    from flywheel import sample_recordings as samples
    from flywheel.importers import readers

    path = samples.write_mcap(tmp_path / "scene.mcap")
    with open(path, "rb") as stream:
        schema, channel, message = next(make_reader(stream).iter_messages(topics=["/arm/joint_states"]))
    calls = []

    def failing(data):
        calls.append(data)
        raise ValueError("a definition read wrongly")

    read = readers._falling_back(failing, schema)
    first, second = read(message.data), read(message.data)
    expected = readers._ros2_factory().decoder_for("cdr", schema)(message.data)
    assert len(calls) == 1 and list(first.position) == list(second.position) == list(expected.position)


def test_an_empty_definition_is_left_to_mcap_ros2_rather_than_read_as_a_message_without_fields():
    from types import SimpleNamespace

    from flywheel.importers.readers import RosbagsDecoderFactory

    empty = SimpleNamespace(name="my_pkg/msg/Grip", encoding="ros2msg", data=b"\n")
    assert RosbagsDecoderFactory("cdr").decoder_for("cdr", empty) is None
    defined = SimpleNamespace(name="my_pkg/msg/Grip", encoding="ros2msg", data=b"float32 force\n")
    assert RosbagsDecoderFactory("cdr").decoder_for("cdr", defined) is not None
