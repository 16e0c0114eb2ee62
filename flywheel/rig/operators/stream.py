"""A network pose stream (UDP, JSON per datagram) so a VR app can drive the rig; recording and replay.

Message: {"pose": [x, y, z, qx, qy, qz, qw], "grip": 0..1, "buttons": {"clutch": bool, "done": bool}}.
The latest message received by each teleop tick is used. `stream:PORT:record=FILE` writes every message
with its session time as JSON lines; `stream:replay=FILE` plays such a file back on the simulated clock.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import NamedTuple

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.operators.base import OperatorInput, RigView


def parse_message(raw: bytes | str, *, where: str) -> dict:
    try:
        message = json.loads(raw)
        pose = np.asarray(message["pose"], dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError("pose needs 7 numbers: x, y, z, qx, qy, qz, qw")
        grip = float(message.get("grip", 0.0))
        buttons = dict(message.get("buttons", {}))
    except (ValueError, KeyError, TypeError) as error:
        raise UsageError(f"{where}: bad pose message ({error}); expected {{\"pose\": [7 numbers], \"grip\": 0..1, "
                         f"\"buttons\": {{\"clutch\": true}}}}") from None
    return {"pose": pose, "grip": min(max(grip, 0.0), 1.0), "buttons": buttons}


def pose_matrix_from(values: np.ndarray) -> np.ndarray:
    x, y, z, qx, qy, qz, qw = values
    norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) or 1.0
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    matrix = np.eye(4)
    matrix[:3, :3] = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
                      [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
                      [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
    matrix[:3, 3] = (x, y, z)
    return matrix


class _StreamBase:
    human = True
    intervenes = True  # a person behind the stream takes over from a policy by engaging the clutch
    latest: dict | None = None

    def start(self, view: RigView, *, seed: int, task: str) -> None:
        self.latest = None

    def _input(self) -> OperatorInput:
        if self.latest is None:
            return OperatorInput(pose=np.eye(4), clutch=False, grip=0.0)
        buttons = self.latest["buttons"]
        return OperatorInput(pose=pose_matrix_from(self.latest["pose"]), clutch=bool(buttons.get("clutch", False)),
                             grip=self.latest["grip"], done=bool(buttons.get("done", False)), buttons=buttons)


class UdpStreamOperator(_StreamBase):
    name = "stream"

    def __init__(self, port: int, *, record: Path | None = None, host: str = "0.0.0.0") -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.socket.bind((host, port))
        except OSError as error:
            raise UsageError(f"stream:{port}: cannot listen on UDP port {port} ({error.strerror})") from None
        self.socket.setblocking(False)
        self.port = self.socket.getsockname()[1]
        self.record = open(record, "a", encoding="utf-8") if record else None

    def command(self, view: RigView) -> OperatorInput:
        while True:
            try:
                raw, _ = self.socket.recvfrom(65536)
            except BlockingIOError:
                break
            self.latest = parse_message(raw, where=f"stream:{self.port}")
            if self.record:
                self.record.write(json.dumps({"t": round(view.t, 6), "message": json.loads(raw)}) + "\n")
        return self._input()

    def close(self) -> None:
        self.socket.close()
        if self.record:
            self.record.close()


class ReplayOperator(_StreamBase):
    name = "stream-replay"

    def __init__(self, path: Path) -> None:
        try:
            lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
        except OSError as error:
            raise UsageError(f"stream:replay={path}: cannot read it ({error.strerror})") from None
        self.messages = []
        for number, line in enumerate(lines, start=1):
            try:
                entry = json.loads(line)
                self.messages.append((float(entry["t"]), parse_message(json.dumps(entry["message"]),
                                                                        where=f"{path}:{number}")))
            except (ValueError, KeyError, TypeError):
                raise UsageError(f"{path}:{number}: not a recorded stream line ({{\"t\": seconds, \"message\": ...}})") \
                    from None

    def start(self, view: RigView, *, seed: int, task: str) -> None:
        super().start(view, seed=seed, task=task)
        self.position = 0

    def command(self, view: RigView) -> OperatorInput:
        while self.position < len(self.messages) and self.messages[self.position][0] <= view.t + 1e-9:
            self.latest = self.messages[self.position][1]
            self.position += 1
        return self._input()

    def close(self) -> None:
        return None


class StreamSpec(NamedTuple):
    """What `stream:...` names: a UDP port (and a file to record it to), or a recording to replay."""

    port: int | None
    record: Path | None
    replay: Path | None


def parse_stream_spec(argument: str | None) -> StreamSpec:
    """'PORT', 'PORT:record=FILE' or 'replay=FILE', checked without opening anything (before workers start)."""
    if not argument:
        raise UsageError("stream needs a port (stream:9870) or a recording (stream:replay=FILE)")
    if argument.startswith("replay="):
        replay = Path(argument.removeprefix("replay="))
        if not replay.is_file():
            raise UsageError(f"stream:{argument}: {replay} is not a file; give a stream recorded with "
                             "stream:PORT:record=FILE")
        return StreamSpec(None, None, replay)
    port, _, option = argument.partition(":")
    if not port.isdigit() or int(port) > 65535:  # 0: any free port (the tests use it)
        raise UsageError(f"stream:{argument}: the port must be a number from 0 to 65535")
    record = Path(option.removeprefix("record=")) if option.startswith("record=") else None
    if option and record is None:
        raise UsageError(f"stream:{argument}: unknown option {option!r}; use record=FILE")
    if record is not None and not record.absolute().parent.is_dir():
        raise UsageError(f"stream:{argument}: folder {record.absolute().parent} does not exist; create it first")
    return StreamSpec(int(port), record, None)


def stream_operator(argument: str | None):
    """The operator `stream:ARGUMENT` names: a live UDP stream (optionally recorded) or a replayed one."""
    spec = parse_stream_spec(argument)
    if spec.replay is not None:
        return ReplayOperator(spec.replay)
    return UdpStreamOperator(spec.port, record=spec.record)
