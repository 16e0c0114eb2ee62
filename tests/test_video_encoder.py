"""The encoder processes behind every recorded video: frames in, an AV1 or H.264 file and pixel counts out."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from flywheel.algebra.decode import decode_range
from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.video_encoder import VIDEO_CODECS, EncoderProcess, idle_encoder, value_counts, video_codec

OPTIONS = video_codec("av1")  # LeRobot's libsvtav1 options


def _frames(count: int, side: int = 64) -> np.ndarray:
    """Smooth moving gradients (noise would not survive AV1 closely enough to compare)."""
    y, x = np.mgrid[0:side, 0:side]
    return np.stack([np.stack([(x * 3 + t * 5) % 256, (y * 2 + t) % 256, (x + y + 40) % 256], axis=-1)
                     for t in range(count)]).astype(np.uint8)


@pytest.mark.parametrize("codec", VIDEO_CODECS)
def test_frames_are_encoded_and_counted(tmp_path, codec):
    from lerobot.datasets.video_utils import get_video_info

    frames = _frames(12)
    encoder = idle_encoder("camera")
    encoder.open(tmp_path / "a.mp4", fps=30, width=64, height=64, codec=video_codec(codec))
    for frame in frames:
        encoder.frame(frame)
    video = encoder.close()
    assert video.frames == 12 and video.path == tmp_path / "a.mp4"
    assert np.array_equal(video.counts, np.stack([value_counts(f) for f in frames]))
    decoded = decode_range(video.path, 0.0, 12, fps=30.0).transpose(0, 2, 3, 1)
    assert np.abs(decoded.astype(int) - frames.astype(int)).mean() < 3  # at LeRobot's quality or better
    assert get_video_info(video.path)["video.codec"] == codec  # what info.json will say
    assert idle_encoder("other") is encoder  # reused once idle: one child per camera, not per episode


def test_an_unknown_codec_names_the_known_ones():
    with pytest.raises(UsageError, match="unknown video codec 'vp9'; choose one of av1, h264"):
        video_codec("vp9")


def test_two_files_at_once_use_two_encoders(tmp_path):
    first = idle_encoder("left")
    first.open(tmp_path / "l.mp4", fps=30, width=64, height=64, codec=OPTIONS)
    second = idle_encoder("right")
    assert second is not first
    second.open(tmp_path / "r.mp4", fps=30, width=64, height=64, codec=OPTIONS)
    for frame in _frames(3):
        first.frame(frame)
        second.frame(frame[::-1])
    assert first.close().frames == second.close().frames == 3


def test_discard_removes_the_file(tmp_path):
    encoder = idle_encoder("camera")
    encoder.open(tmp_path / "gone.mp4", fps=30, width=64, height=64, codec=OPTIONS)
    for frame in _frames(4):
        encoder.frame(frame)
    encoder.discard()
    assert not (tmp_path / "gone.mp4").exists() and encoder.path is None


def test_an_encoding_error_is_reported_at_close(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    encoder = idle_encoder("wrist")
    encoder.open(blocked / "x.mp4", fps=30, width=64, height=64, codec=OPTIONS)
    encoder.frame(_frames(1)[0])
    with pytest.raises(InvalidDatasetError, match="encoding wrist failed"):
        encoder.close()
    encoder.open(tmp_path / "ok.mp4", fps=30, width=64, height=64, codec=OPTIONS)  # still serves the next file
    encoder.frame(_frames(1)[0])
    assert encoder.close().frames == 1


def test_a_dead_encoder_is_a_one_line_error(tmp_path):
    encoder = EncoderProcess("left")
    encoder.open(tmp_path / "x.mp4", fps=30, width=64, height=64, codec=OPTIONS)
    os.kill(encoder.child.pid, signal.SIGKILL)
    encoder.child.wait()
    with pytest.raises(InvalidDatasetError, match="the video encoder for left stopped"):
        for frame in _frames(40):  # the first writes may still land in the pipe
            encoder.frame(frame)
        encoder.close()


def test_encoders_started_ahead_are_the_ones_files_use(tmp_path):
    from flywheel.video_encoder import _live_pool, start_encoders

    wanted = [f"camera{i}" for i in range(sum(e.path is None for e in _live_pool()) + 2)]
    start_encoders(wanted)
    idle = [encoder for encoder in _live_pool() if encoder.path is None]
    assert len(idle) == len(wanted)
    start_encoders(wanted)  # enough are idle: none more
    assert len([encoder for encoder in _live_pool() if encoder.path is None]) == len(wanted)
    used = idle_encoder("left")
    assert used in idle
    used.open(tmp_path / "a.mp4", fps=30, width=64, height=64, codec=OPTIONS)
    used.frame(_frames(1)[0])
    assert used.close().frames == 1
