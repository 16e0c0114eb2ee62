"""The encoder processes behind every recorded video: frames in, an AV1 or H.264 file and pixel counts out."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from flywheel.algebra.decode import decode_range
from flywheel.errors import InvalidDatasetError, UsageError
from flywheel.frame_pixels import value_counts
from flywheel.video_codecs import VIDEO_CODECS, video_codec
from flywheel.video_encoder import EncoderProcess, idle_encoder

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
    assert video.sampled_frames == 12  # all of them
    assert np.array_equal(video.sampled_counts, sum(value_counts(f) for f in frames))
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


@pytest.mark.parametrize("held_bytes", [None, 32 * 32 * 3 * 10])
def test_only_the_frames_lerobot_samples_are_counted(tmp_path, monkeypatch, held_bytes):
    """The counts of the frames `sample_indices` picks, whether the frames were held to the close or (past the
    encoder's memory budget, here 10 frames) counted on arrival. Forked, so the child sees the budget."""
    from lerobot.datasets.compute_stats import sample_indices

    from flywheel import video_encoder

    if held_bytes is not None:
        monkeypatch.setattr(video_encoder, "HELD_BYTES", held_bytes)
    frames = _frames(150, side=32)
    encoder = EncoderProcess("camera", fork=True)
    try:
        encoder.open(tmp_path / "a.mp4", fps=30, width=32, height=32, codec=video_codec("h264"))
        for frame in frames:
            encoder.frame(frame)
        video = encoder.close()
    finally:
        encoder.shutdown()
    picked = sample_indices(150)
    assert video.frames == 150 and video.sampled_frames == len(picked) == 100
    assert np.array_equal(video.sampled_counts, sum(value_counts(frames[i]) for i in picked))


def test_forked_encoders_end_when_their_pipe_closes(tmp_path):
    """A forked encoder closes what it inherited: the first one's pipe is not held open by the second."""
    first, second = EncoderProcess("left", fork=True), EncoderProcess("right", fork=True)
    try:
        first.open(tmp_path / "l.mp4", fps=30, width=64, height=64, codec=OPTIONS)
        first.frame(_frames(1)[0])
        assert first.close().frames == 1
        first.shutdown()  # waits for the child to see the end of its pipe
        assert first.child.poll() == 0 and second.alive
        os.kill(second.child.pid, signal.SIGKILL)
        second.child.wait()
        with pytest.raises(InvalidDatasetError, match="the video encoder for right stopped"):
            second.open(tmp_path / "r.mp4", fps=30, width=64, height=64, codec=OPTIONS)
            for frame in _frames(40):
                second.frame(frame)
            second.close()
    finally:
        first.shutdown()
        second.shutdown()


def test_an_encoder_whose_close_was_asked_for_is_busy_until_collected(tmp_path):
    encoder = idle_encoder("camera")
    encoder.open(tmp_path / "a.mp4", fps=30, width=64, height=64, codec=video_codec("h264"))
    for frame in _frames(5):
        encoder.frame(frame)
    pending = encoder.request_close()
    other = idle_encoder("camera")
    assert other is not encoder  # its reply has not been read: not reusable yet
    assert pending.result().frames == 5 and pending.result() is pending.result()
    assert idle_encoder("camera") in (encoder, other)
