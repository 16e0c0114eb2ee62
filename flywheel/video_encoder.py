"""Encoding a camera's frames in a process of its own, beside the one that records them.

The recording process (a rig worker, an import) renders or decodes frames; encoding them in threads of
the same process made the two fight over the GIL and slowed the simulation by a third. Each camera gets
a small child interpreter (`python -m flywheel.video_encoder`, which imports only PyAV and numpy) that
reads frames from a pipe, encodes them with LeRobot's codec options and counts the pixel values of
the frames LeRobot's statistics sample, so its per-episode image statistics come back without a second
pass. A full pipe blocks the writer: frames are never dropped. The child outlives episodes: one per
camera per process. A rig worker forks its encoders instead (`start_encoders(..., fork=True)`): they
start with PyAV already imported, which spares each a quarter second of CPU per session.

Wire format, both directions: one opcode byte, a 4-byte little-endian length, the payload.
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import struct
import subprocess
import sys
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from flywheel.errors import InvalidDatasetError
from flywheel.frame_pixels import contiguous_pixels, value_counts
from flywheel.video_codecs import VideoCodec

OPEN, FRAME, CLOSE, DISCARD, REPLY_OK, REPLY_ERROR = b"O", b"F", b"C", b"D", b"K", b"E"
_HEADER = struct.Struct("<cI")
CPUS_ENV = "FLYWHEEL_ENCODER_CPUS"
PIPE_BYTES = 1 << 20  # room for a few frames, so the recorder rarely waits on the encoder
# A file's frames are kept (up to this many bytes) until its close, when the frames LeRobot's statistics
# sample are known and only those are counted: a third of a rig episode's frames, and counting took half
# of the encoder's CPU per frame (0.17 of 0.35 ms at 128 px). Past it, every frame is counted on arrival.
HELD_BYTES = 64 << 20


@dataclass(frozen=True)
class EncodedVideo:
    """What closing an episode's video gives back: the file, its frame count, the sampled frames' pixel counts."""

    path: Path
    frames: int
    sampled_frames: int  # the frames LeRobot's statistics sample: `compute_stats.sample_indices(frames)`
    sampled_counts: np.ndarray  # (channels, 256) int64: how often each value occurs per channel in those frames


class PendingVideo:
    """A video whose close was asked for: the encoder finishes it (and counts) while the caller goes on."""

    def __init__(self, encoder: EncoderProcess) -> None:
        self.encoder = encoder
        self._outcome: EncodedVideo | InvalidDatasetError | None = None

    def result(self) -> EncodedVideo:
        """Wait for the encoder (once: the reply is read a single time); raises InvalidDatasetError, every time
        it is asked, when encoding failed."""
        if self._outcome is None:
            try:
                self._outcome = self.encoder.collect()
            except InvalidDatasetError as error:
                self._outcome = error
        if isinstance(self._outcome, InvalidDatasetError):
            raise self._outcome
        return self._outcome




class EncoderProcess:
    """Parent side: one child encoding one camera's episodes, one file at a time."""

    def __init__(self, label: str, *, cpus: frozenset[int] | None = None, fork: bool = False) -> None:
        self.label = label
        if fork:
            self.child = _ForkedChild(cpus)
        else:
            environment = dict(os.environ)
            if cpus:
                environment[CPUS_ENV] = ",".join(map(str, sorted(cpus)))
            self.child = subprocess.Popen([sys.executable, "-m", "flywheel.video_encoder"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, bufsize=0,
                                          env=environment)
        _widen_pipe(self.child.stdin)
        self.path: Path | None = None
        self.sent = 0
        self._sampled = np.zeros(0, dtype=np.int64)  # the frames the pending close counts

    def open(self, path: Path, *, fps: float, width: int, height: int, codec: VideoCodec) -> None:
        self.path, self.sent = path, 0
        self._send(OPEN, json.dumps({"path": str(path), "fps": _fraction(fps), "width": width, "height": height,
                                     "codec": codec.encoder, "pix_fmt": "yuv420p", "options": codec.options}).encode())

    def frame(self, image: np.ndarray) -> None:
        self._send(FRAME, contiguous_pixels(image).data)
        self.sent += 1

    def close(self) -> EncodedVideo:
        """Finish the file; raises InvalidDatasetError when encoding failed."""
        return self.request_close().result()

    def request_close(self) -> PendingVideo:
        """Ask the encoder to finish the file and count the sampled frames, without waiting for it. The
        encoder stays busy (not idle) until the result is collected."""
        from flywheel.lerobot_stats import compute_stats

        self._sampled = np.asarray(compute_stats().sample_indices(self.sent) if self.sent else [], dtype=np.int64)
        self._send(CLOSE, self._sampled.tobytes())
        return PendingVideo(self)

    def collect(self) -> EncodedVideo:
        """The reply to `request_close`."""
        try:
            reply = self._reply()
        finally:
            path, self.path = self.path, None
        if reply["frames"] != self.sent:
            raise InvalidDatasetError(f"the video encoder for {self.label} wrote {reply['frames']} of the "
                                      f"{self.sent} frames sent to it")
        counts = np.frombuffer(reply.pop("counts_bytes"), dtype=np.int64).reshape(3, 256)
        return EncodedVideo(path, reply["frames"], len(self._sampled), counts)

    def discard(self) -> None:
        """Stop the file and delete it (best effort: this runs while something else already failed)."""
        if self.path is not None and self.alive:
            try:
                self._send(DISCARD, b"")
                self._reply()
            except InvalidDatasetError:
                self.path.unlink(missing_ok=True)
        self.path = None

    @property
    def alive(self) -> bool:
        return self.child.poll() is None

    def shutdown(self) -> None:
        if self.child.stdin and not self.child.stdin.closed:
            try:
                self.child.stdin.close()
            except OSError:
                pass
        try:
            self.child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.child.kill()

    def _send(self, opcode: bytes, payload) -> None:
        try:
            self.child.stdin.write(_HEADER.pack(opcode, memoryview(payload).nbytes))
            self.child.stdin.write(payload)
        except (BrokenPipeError, OSError) as error:
            raise InvalidDatasetError(f"the video encoder for {self.label} stopped (exit code "
                                      f"{self.child.poll()}): {error}") from None

    def _reply(self) -> dict[str, Any]:
        opcode, payload = _read_message(self.child.stdout)
        if opcode is None:
            raise InvalidDatasetError(f"the video encoder for {self.label} stopped (exit code {self.child.wait()})")
        length = int.from_bytes(payload[:4], "little")
        reply = json.loads(payload[4:4 + length])
        if opcode == REPLY_ERROR:
            raise InvalidDatasetError(f"encoding {self.label} failed: {reply['error']}")
        reply["counts_bytes"] = payload[4 + length:]
        return reply


class _ForkedChild:
    """An encoder forked from this process, which has PyAV and numpy imported already, behind the part of
    `subprocess.Popen`'s interface EncoderProcess uses.

    Only for a process that starts no threads of its own before it forks (a rig worker): a fork copies
    the forking thread alone, so a lock another thread held would stay held in the child.
    """

    def __init__(self, cpus: frozenset[int] | None) -> None:
        child_in, self_out = os.pipe()
        self_in, child_out = os.pipe()
        pid = os.fork()
        if pid == 0:
            _serve_forked(child_in, child_out, cpus)  # never returns
        os.close(child_in)
        os.close(child_out)
        self.pid, self.returncode = pid, None
        self.stdin, self.stdout = open(self_out, "wb", buffering=0), open(self_in, "rb", buffering=0)

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                self.returncode = -1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"video encoder {self.pid}", timeout)
            time.sleep(0.005)
        return self.returncode

    def kill(self) -> None:
        if self.poll() is None:
            os.kill(self.pid, signal.SIGKILL)


def _serve_forked(source: int, out: int, cpus: frozenset[int] | None) -> None:
    """The forked child: its pipes become stdin and stdout, every other descriptor it inherited is closed (a
    sibling encoder's pipe left open here would never see its end), stderr goes to /dev/null as a spawned
    encoder's does."""
    status = 1
    try:
        os.dup2(source, 0)
        os.dup2(out, 1)
        silent = os.open(os.devnull, os.O_WRONLY)
        os.dup2(silent, 2)
        os.closerange(3, os.sysconf("SC_OPEN_MAX"))
        if cpus:
            os.sched_setaffinity(0, cpus)
        main(open(0, "rb", closefd=False), open(1, "wb", buffering=0, closefd=False))
        status = 0
    finally:
        os._exit(status)  # none of the forking process's exit handlers may run here


_POOL: list[EncoderProcess] = []
_POOL_PID = -1
_PLACEMENT: frozenset[int] | None = None


def place_encoders(cpus: frozenset[int] | None) -> None:
    """Encoders this process starts from now on run on `cpus` (None: wherever the scheduler puts them)."""
    global _PLACEMENT
    _PLACEMENT = cpus


def idle_encoder(label: str) -> EncoderProcess:
    """An encoder of this process with no file open (started when none is idle; dead ones are dropped)."""
    for encoder in _live_pool():
        if encoder.path is None:
            encoder.label = label
            return encoder
    _POOL.append(EncoderProcess(label, cpus=_PLACEMENT))
    return _POOL[-1]


def start_encoders(labels: list[str], *, fork: bool = False) -> None:
    """Start idle encoders for `labels` now, so that their start-up overlaps the caller's own set-up instead of
    delaying its first frames. A spawned child takes ~0.25 s of CPU to import PyAV and numpy; with `fork`,
    they are forked from this process instead, which must have PyAV imported and no thread of its own yet
    (see `_ForkedChild`). Encoders started later, to replace one that died, are spawned."""
    idle = sum(encoder.path is None for encoder in _live_pool())
    for label in labels[idle:]:
        _POOL.append(EncoderProcess(label, cpus=_PLACEMENT, fork=fork))


def _live_pool() -> list[EncoderProcess]:
    """This process's encoders, dead ones dropped (a forked process starts its own children)."""
    global _POOL_PID
    if _POOL_PID != os.getpid():
        _POOL.clear()
        _POOL_PID = os.getpid()
    _POOL[:] = [encoder for encoder in _POOL if encoder.alive]
    return _POOL


@atexit.register
def _shutdown_pool() -> None:
    if _POOL_PID == os.getpid():
        for encoder in _POOL:
            encoder.shutdown()


def _fraction(fps: float) -> list[int]:
    rate = Fraction(fps).limit_denominator(1001)
    return [rate.numerator, rate.denominator]


def _widen_pipe(pipe) -> None:
    try:
        import fcntl

        fcntl.fcntl(pipe.fileno(), 1031, PIPE_BYTES)  # F_SETPIPE_SZ (Linux); the default 64 KiB still works
    except (ImportError, OSError):
        pass


def _read_exactly(stream: BinaryIO, size: int) -> bytes | bytearray | None:
    data = bytearray()
    while len(data) < size:
        chunk = stream.read(size - len(data))
        if not chunk:
            return None
        data += chunk
    return data


def _read_message(stream: BinaryIO) -> tuple[bytes | None, bytes]:
    header = _read_exactly(stream, _HEADER.size)
    if header is None:
        return None, b""
    opcode, length = _HEADER.unpack(header)
    payload = _read_exactly(stream, length) if length else b""
    return (opcode, payload) if payload is not None else (None, b"")


class _File:
    """Child side: the episode file being written."""

    def __init__(self, spec: dict[str, Any]) -> None:
        import av

        self.path = Path(spec["path"])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.shape = (spec["height"], spec["width"], 3)
        self.container = av.open(str(self.path), "w")
        rate = Fraction(*spec["fps"])
        self.stream = self.container.add_stream(spec["codec"], rate, options=spec["options"])
        self.stream.pix_fmt, self.stream.width, self.stream.height = spec["pix_fmt"], spec["width"], spec["height"]
        self.frame_base = 1 / rate  # kept: the muxer changes the stream's time base once it writes the header
        self.stream.time_base = self.frame_base
        self.frames = 0
        self.held: list[bytes | bytearray] | None = []  # the frames not counted yet; None once counting on arrival
        self.held_bytes = 0
        self.counts: list[np.ndarray] = []  # on arrival

    def add(self, payload: bytes | bytearray) -> None:
        import av

        image = self._image(payload)
        frame = av.VideoFrame.from_ndarray(image, format="rgb24")
        frame.pts, frame.time_base = self.frames, self.frame_base
        self.container.mux(self.stream.encode(frame))
        self.frames += 1
        if self.held is None:
            self.counts.append(value_counts(image))
            return
        self.held.append(payload)
        self.held_bytes += len(payload)
        if self.held_bytes > HELD_BYTES:
            self.counts = [value_counts(self._image(held)) for held in self.held]
            self.held = None

    def sampled_counts(self, indices: np.ndarray) -> np.ndarray:
        """(3, 256) value counts over frames `indices`."""
        total = np.zeros((3, 256), dtype=np.int64)
        for i in indices:
            total += self.counts[i] if self.held is None else value_counts(self._image(self.held[i]))
        return total

    def _image(self, payload: bytes | bytearray) -> np.ndarray:
        return np.frombuffer(payload, dtype=np.uint8).reshape(self.shape)

    def finish(self) -> None:
        self.container.mux(self.stream.encode())
        self.container.close()


def _reply(out: BinaryIO, opcode: bytes, body: dict[str, Any], tail: bytes = b"") -> None:
    encoded = json.dumps(body).encode()
    payload = len(encoded).to_bytes(4, "little") + encoded + tail
    out.write(_HEADER.pack(opcode, len(payload)) + payload)
    out.flush()


def _abandon(file: _File) -> None:
    try:
        file.container.close()
    except Exception:  # noqa: BLE001 - the file is given up either way
        pass


def main(source: BinaryIO | None = None, out: BinaryIO | None = None) -> None:
    """Child loop: serve OPEN / FRAME / CLOSE (its payload: the frames to count) / DISCARD until the parent
    closes the pipe."""
    if source is None:  # spawned: `python -m flywheel.video_encoder`
        source, out = sys.stdin.buffer, sys.stdout.buffer
        cpus = os.environ.get(CPUS_ENV)
        if cpus:
            os.sched_setaffinity(0, {int(cpu) for cpu in cpus.split(",")})
    current: _File | None = None
    failure: str | None = None  # the first error of the current file, reported at its close
    while True:
        opcode, payload = _read_message(source)
        if opcode is None:
            return
        if opcode == CLOSE:
            failure = failure or _attempt(current.finish if current is not None else None)
            counted: list[np.ndarray] = []
            if failure is None and current is not None:
                failure = _attempt(lambda: counted.append(current.sampled_counts(np.frombuffer(payload, np.int64))))
            if failure is not None:
                if current is not None:
                    _abandon(current)
                _reply(out, REPLY_ERROR, {"error": failure})
            else:
                counts = counted[0] if counted else np.zeros((3, 256), dtype=np.int64)
                _reply(out, REPLY_OK, {"frames": current.frames if current is not None else 0}, counts.tobytes())
            current, failure = None, None
        elif opcode == DISCARD:
            if current is not None:
                _abandon(current)
                current.path.unlink(missing_ok=True)
            current, failure = None, None
            _reply(out, REPLY_OK, {"frames": 0})
        elif opcode == OPEN:
            current, failure = None, None
            try:
                current = _File(json.loads(payload))
            except Exception as error:  # noqa: BLE001 - reported to the parent at the file's close
                failure = f"{type(error).__name__}: {error}"
        elif opcode == FRAME and current is not None and failure is None:
            failure = _attempt(current.add, payload)


def _attempt(action, *args) -> str | None:
    """None when `action(*args)` worked (or there was nothing to do), else the error in one line."""
    if action is None:
        return None
    try:
        action(*args)
    except Exception as error:  # noqa: BLE001 - reported to the parent at the file's close
        return f"{type(error).__name__}: {error}"
    return None


if __name__ == "__main__":
    main()
