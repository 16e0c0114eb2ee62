"""The codecs a recording can encode its cameras with, registered under the name info.json records."""

from __future__ import annotations

from dataclasses import dataclass

from flywheel.errors import UsageError
from flywheel.lerobot_info import AV1_OPTIONS


@dataclass(frozen=True)
class VideoCodec:
    """How a recording encodes its cameras (registered under the name info.json records as video.codec)."""

    encoder: str  # the FFmpeg encoder PyAV opens
    options: dict[str, str]
    max_fps: int | None = None  # the highest frame rate the encoder opens at (None: no limit short of FFmpeg's)

    def check_rate(self, fps: float, *, what: str) -> None:
        """Refuse a rate the encoder will not open at, before anything is decoded or written."""
        if self.max_fps is not None and fps > self.max_fps:
            raise UsageError(f"{what}: {fps:g} fps is more than {self.encoder} encodes (at most {self.max_fps} "
                             "fps); choose a lower rate")


# av1: LeRobot's own recording settings. h264: x264's fastest preset, a keyframe every 2 frames as LeRobot
# uses for random access; on the rig's 128 px frames it took 0.45 ms per frame against SVT-AV1's 1.6 ms, at
# 39.4 dB PSNR against 38.5 and 1.3x the bytes (README, Performance), so a rig worker's encoders stay small.
# One thread: frames this small gain nothing from x264's threads, which cost a tenth more CPU (0.39 against
# 0.43 ms per frame), and with two workers that CPU is the other worker's core.
SVT_AV1_MAX_FPS = 240  # measured: this PyAV's libsvtav1 opens at 240 fps and refuses 241 ("Invalid argument")
_CODECS = {
    "av1": lambda: VideoCodec("libsvtav1", dict(AV1_OPTIONS), max_fps=SVT_AV1_MAX_FPS),
    "h264": lambda: VideoCodec("libx264", {"g": "2", "crf": "26", "preset": "ultrafast", "threads": "1"}),
}
VIDEO_CODECS = tuple(_CODECS)


def video_codec(name: str) -> VideoCodec:
    """The registered codec `name`; a UsageError listing the known ones otherwise."""
    if name not in _CODECS:
        raise UsageError(f"unknown video codec {name!r}; choose one of {', '.join(VIDEO_CODECS)}")
    return _CODECS[name]()
