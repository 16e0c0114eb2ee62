"""The network pose stream (live UDP, recording, replay) and the keyboard's key mapping."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from flywheel.errors import UsageError
from flywheel.rig.operators import make_operator
from flywheel.rig.operators.base import RigSnapshot, RigView
from flywheel.rig.operators.keyboard import KeyState


def _view(t: float) -> RigView:
    return RigSnapshot(t=t, tcp=np.eye(4), objects=[], holding=False, box=(0, 0), scene=None)


MESSAGE = {"pose": [0.1, 0.2, 0.3, 0, 0, 0.7071068, 0.7071068], "grip": 0.8, "buttons": {"clutch": True}}


def test_udp_stream_drives_and_records(tmp_path):
    record = tmp_path / "session.jsonl"
    operator = make_operator(f"stream:0:record={record}")
    try:
        operator.start(_view(0.0), seed=0, task="pick-place")
        assert operator.command(_view(0.0)).clutch is False  # nothing received yet: released
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.sendto(json.dumps(MESSAGE).encode(), ("127.0.0.1", operator.port))
        sender.close()
        for _ in range(200):
            command = operator.command(_view(0.5))
            if command.clutch:
                break
        assert command.clutch and command.grip == pytest.approx(0.8)
        assert np.allclose(command.pose[:3, 3], (0.1, 0.2, 0.3))
        assert np.allclose(command.pose[:3, 0], (0, 1, 0), atol=1e-6)  # 90 degrees about z
    finally:
        operator.close()
    replay = make_operator(f"stream:replay={record}")
    replay.start(_view(0.0), seed=0, task="pick-place")
    assert replay.command(_view(0.49)).clutch is False
    assert replay.command(_view(0.5)).grip == pytest.approx(0.8)


def test_bad_stream_input_is_named(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"t": 0, "message": {"pose": [1, 2, 3]}}) + "\n")
    with pytest.raises(UsageError, match=r"bad.jsonl:1: bad pose message"):
        make_operator(f"stream:replay={bad}")
    with pytest.raises(UsageError, match="the port must be a number"):
        make_operator("stream:abc")
    with pytest.raises(UsageError, match="unknown operator"):
        make_operator("telepathy")


def test_keyboard_keys_move_clutch_grip_and_end():
    keys = KeyState()
    for key in "ww" + "r" + " " + "g":
        keys.press(key)
    command = keys.input()
    assert np.allclose(command.pose[:3, 3], (0.01, 0, 0.005)) and command.clutch and command.grip == 1.0
    keys.press("\n")
    assert keys.input().done
