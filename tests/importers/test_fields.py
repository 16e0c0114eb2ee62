"""`flywheel bag fields`: the field paths, joint lists and images of each topic, as mapping source lines."""

import json

import pytest

from flywheel.errors import InvalidDatasetError
from flywheel.importers.fields import topic_fields
from flywheel.importers.mapping import load_mapping
from flywheel.importers.run import import_recordings
from flywheel.sample_recordings import ARM, write_mcap, write_rosbag1
from test_message_types import FINGER_MSG, TACTILE_MSG, write_humble_bag


def test_each_topic_lists_what_a_mapping_can_name_with_the_first_values(tmp_path):
    found = {t.topic: t for t in topic_fields(write_rosbag1(tmp_path / "scene.bag"))}
    assert sorted(found) == ["/arm/joint_states", "/hand/joint_states", "/hand/tactile", "/wrist/image", "/wrist/wrench"]
    wrench = found["/wrist/wrench"]
    assert [(f.path, f.count, f.first) for f in wrench.fields] == [("wrench.force", 3, (1.0, 2.0, 0.0)),
                                                                   ("wrench.torque", 3, (0.0, 0.0, 0.0))]
    assert [(f.path, f.count) for f in found["/hand/tactile"].fields] == [("layout.data_offset", 1), ("data", 15)]
    assert found["/wrist/image"].image == "32x48 rgb8" and not found["/wrist/image"].fields
    (hand,) = found["/hand/joint_states"].joints
    assert hand.names == ("middle", "thumb", "index") and [f.count for f in hand.fields] == [3, 3, 3]


def test_drivers_sharing_a_joint_states_topic_show_as_two_lists_whose_lines_import(tmp_path, cli, store):
    bag = write_mcap(tmp_path / "shared.mcap", joint_topic="/joint_states")
    (topic,) = topic_fields(bag, ["/joint_states"])
    assert [joints.names for joints in topic.joints] == [tuple(ARM), ("middle", "thumb", "index")]
    code, out, _ = cli("bag", "fields", str(bag), "--topic", "/joint_states")
    assert code == 0 and "2 joint lists" in out
    sources = [line.split("  #")[0].strip() for line in out.splitlines() if line.startswith("  {")]
    mapping = tmp_path / "from_fields.toml"  # the printed lines are the mapping's sources as they stand
    mapping.write_text('fps = 30\ntask = "t"\n[features."observation.state"]\nsources = [\n'
                       + "".join(f"  {line},\n" for line in sources) + "]\n")
    version = import_recordings(store, [str(bag)], load_mapping(mapping), into="D_shared").commit.version
    assert version.summary.episodes == 1 and version.summary.frames == 31
    code, out, _ = cli("bag", "fields", str(bag), "--json")
    assert code == 0 and {t["topic"] for t in json.loads(out)} >= {"/joint_states", "/wrist/wrench"}


def test_a_custom_type_without_definitions_is_flagged_and_read_with_msg_files(tmp_path, cli, workspace):
    bag = write_humble_bag(tmp_path / "humble_run")
    (topic,) = topic_fields(bag)
    assert not topic.defined and not topic.fields
    code, out, _ = cli("bag", "fields", str(bag))
    assert code == 0 and "give its package's msg folder with --msg PATH" in out
    package = tmp_path / "hand_msgs" / "msg"
    package.mkdir(parents=True)
    (package / "Tactile.msg").write_text(TACTILE_MSG)
    (package / "Finger.msg").write_text(FINGER_MSG)
    code, out, _ = cli("bag", "fields", str(bag), "--msg", str(package))
    assert code == 0 and '{ topic = "/hand/tactile", field = "fingers.force" }  # 15 value(s): 0, 0, 1, 0, ...' in out


def test_a_topic_not_in_the_recording_is_named(tmp_path, cli, workspace):
    bag = write_mcap(tmp_path / "scene.mcap")
    with pytest.raises(InvalidDatasetError, match=r"scene.mcap: topic '/nope' is not in the recording \(it has /arm"):
        topic_fields(bag, ["/nope"])
    code, _, err = cli("bag", "fields", str(bag), "--topic", "/nope")
    assert code != 0 and err.count("\n") == 1 and "'/nope'" in err


def test_a_compressed_video_topic_is_shown_as_a_camera(tmp_path):
    from flywheel.sample_recordings import write_video_mcap

    found = {t.topic: t for t in topic_fields(write_video_mcap(tmp_path / "video.mcap"))}
    assert found["/wrist/video"].image == "video stream h264" and not found["/wrist/video"].fields
    found = {t.topic: t for t in topic_fields(write_video_mcap(tmp_path / "ffmpeg.mcap", ffmpeg_packets=True))}
    assert found["/wrist/video"].image == "video stream h264"
