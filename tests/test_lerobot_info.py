"""The info.json pieces Flywheel writes without importing LeRobot's heavy modules equal LeRobot 0.4.4's own."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from flywheel import lerobot_info
from flywheel.lerobot_format import SUPPORTED_CODEBASE_VERSIONS


def test_the_positional_features_file_sizes_and_av1_settings_are_lerobots():
    from lerobot.datasets import utils
    from lerobot.datasets.video_utils import _get_codec_options

    assert list(lerobot_info.DEFAULT_FEATURES.items()) == list(utils.DEFAULT_FEATURES.items())
    assert (lerobot_info.CHUNKS_SIZE, lerobot_info.DATA_FILES_SIZE_IN_MB, lerobot_info.VIDEO_FILES_SIZE_IN_MB) == (
        utils.DEFAULT_CHUNK_SIZE, utils.DEFAULT_DATA_FILE_SIZE_IN_MB, utils.DEFAULT_VIDEO_FILE_SIZE_IN_MB)
    assert (lerobot_info.DATA_PATH, lerobot_info.VIDEO_PATH) == (utils.DEFAULT_DATA_PATH, utils.DEFAULT_VIDEO_PATH)
    assert lerobot_info.AV1_OPTIONS == _get_codec_options("libsvtav1", 2, 30)


@pytest.mark.parametrize("use_videos, robot_type", [(True, "ur3e_xhand"), (False, None)])
def test_an_empty_datasets_info_is_lerobots_key_for_key(use_videos, robot_type):
    from lerobot.datasets.utils import create_empty_dataset_info

    features = {"observation.state": {"dtype": "float32", "shape": (18,), "names": None}}
    ours = lerobot_info.empty_dataset_info(SUPPORTED_CODEBASE_VERSIONS[0], 30, features, use_videos=use_videos,
                                           robot_type=robot_type)
    theirs = create_empty_dataset_info(SUPPORTED_CODEBASE_VERSIONS[0], 30, features, use_videos, robot_type)
    assert list(ours.items()) == list(theirs.items())


def test_video_info_is_lerobots_for_the_videos_flywheel_and_lerobot_write(rig_session, sample_source):
    from lerobot.datasets.video_utils import get_video_info

    store, report = rig_session  # H.264, written by the rig
    videos = sorted(store.path(report.commit.version).glob("videos/*/*/*.mp4"))
    videos += sorted(sample_source.glob("videos/*/*/*.mp4"))  # AV1, written by LeRobot
    assert len(videos) >= 4
    for video in videos:
        assert list(lerobot_info.video_info(video).items()) == list(get_video_info(video).items()), video
    info = json.loads((store.path(report.commit.version) / "meta" / "info.json").read_text())
    wrist = next(v for v in videos if "observation.images.wrist" in str(v))
    assert info["features"]["observation.images.wrist"]["info"] == get_video_info(wrist)


def test_importing_a_recording_imports_neither_torch_nor_lerobots_dataset_utils(workspace, tmp_path):
    from flywheel.sample_recordings import sample_mapping, write_mcap

    recording = write_mcap(tmp_path / "run.mcap")
    mapping = tmp_path / "mapping.toml"
    mapping.write_text(sample_mapping())
    probe = ("import sys, runpy\nsys.argv = ['flywheel', 'import', *sys.argv[1:]]\n"
             "try:\n    runpy.run_module('flywheel', run_name='__main__')\nexcept SystemExit as e:\n    code = e.code\n"
             "print('HEAVY=' + ','.join(m for m in ('torch', 'lerobot.datasets.utils', 'lerobot.datasets.video_utils') "
             "if m in sys.modules), file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", probe, str(recording), "--mapping", str(mapping), "--into", "D_run"],
                          cwd=workspace, capture_output=True, text=True)
    assert "imported 1 episode(s)" in done.stdout, done.stderr
    assert done.stderr.rstrip().endswith("HEAVY="), done.stderr
