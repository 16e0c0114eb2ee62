"""Recordings their recorder did not close: each refusal names the tool that restores the file."""

import pytest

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
