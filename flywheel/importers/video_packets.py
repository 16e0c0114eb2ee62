"""Camera topics that carry a compressed video stream, one access unit per message (foxglove_msgs/CompressedVideo).

Foxglove's recorders and bridges send cameras this way (H.264 or H.265, also VP9 and AV1) because it is a
tenth of the bytes of JPEG frames. A frame depends on the ones before it, so each topic gets one decoder
for the whole file; every packet carries the stamp of its message as its timestamp, and each decoded
frame comes back with its own packet's stamp, whatever delay or reordering the decoder has. Packets
before the stream's first keyframe cannot be decoded (a recording that started mid-stream) and are
passed over; a packet that fails after frames have come is an error naming the topic and time.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

from flywheel.errors import InvalidDatasetError

# Foxglove's CompressedVideo names its stream in `format` ("h264"); ffmpeg_image_transport's FFMPEGPacket
# names the encoder that made it in `encoding` ("libx264", "h264_nvenc", "hevc_vaapi", ...)
VIDEO_PACKET_TYPES = ("foxglove_msgs/CompressedVideo", "ffmpeg_image_transport_msgs/FFMPEGPacket")
DECODERS = {"h264": "h264", "h265": "hevc", "hevc": "hevc", "vp9": "vp9", "av1": "av1"}  # format -> FFmpeg decoder
_ENCODER_STREAMS = (("264", "h264"), ("265", "hevc"), ("hevc", "hevc"), ("vp9", "vp9"), ("av1", "av1"))
_NANOSECONDS = Fraction(1, 1_000_000_000)


def stream_format(message: Any) -> str:
    """The stream a packet message carries, as a key of DECODERS (or what the message says, if none fits)."""
    if hasattr(message, "format"):
        return str(message.format).strip().lower()
    encoder = str(getattr(message, "encoding", "")).strip().lower()
    return next((stream for part, stream in _ENCODER_STREAMS if part in encoder), encoder)


class PacketDecoder:
    """The frames of one topic's video stream, fed a message at a time."""

    def __init__(self) -> None:
        self._context: Any = None
        self._format: str | None = None
        self.fed = self.decoded = 0

    def feed(self, message: Any, stamp_ns: int, *, where: Any) -> list[tuple[int, np.ndarray]]:
        """(stamp, RGB frame) of every frame this message's packet completes (none before the first keyframe)."""
        import av

        self._open(stream_format(message), where=where)
        packet = av.Packet(bytes(message.data))
        packet.pts, packet.time_base = stamp_ns, _NANOSECONDS
        self.fed += 1
        try:
            frames = self._context.decode(packet)
        except av.error.FFmpegError as error:
            if self.decoded == 0:  # before the first keyframe: nothing to decode against yet
                return []
            raise InvalidDatasetError(f"{where}: {self._format} packet does not decode ({error})") from None
        self.decoded += len(frames)
        return [(int(frame.pts), frame.to_ndarray(format="rgb24")) for frame in frames]

    def check_decoded(self, topic: str, path) -> None:
        """Raise when packets came and not one frame decoded: the stream never reached a keyframe."""
        if self.fed and not self.decoded:
            raise InvalidDatasetError(f"{path}: topic {topic}: none of its {self.fed} {self._format} packets decodes "
                                      "(the recording holds no keyframe of the stream: record longer, or have the "
                                      "encoder send keyframes more often)")

    def _open(self, video_format: str, *, where: Any) -> None:
        if self._context is not None:
            if video_format != self._format:
                raise InvalidDatasetError(f"{where}: video format changed from {self._format!r} to {video_format!r}")
            return
        if video_format not in DECODERS:
            raise InvalidDatasetError(f"{where}: video format {video_format!r} is not one of "
                                      f"{', '.join(sorted(DECODERS))}")
        import av

        self._context = av.CodecContext.create(DECODERS[video_format], "r")
        self._format = video_format
