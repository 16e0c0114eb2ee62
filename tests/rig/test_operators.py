"""The network pose stream (live UDP, recording, replay) and the keyboard's key mapping."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from flywheel.errors import UsageError
from flywheel.rig.operators import make_operator, operator_kind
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
    for spec, message in (("stream:99999", "from 0 to 65535"),  # was an OverflowError from bind() in a worker
                          (f"stream:replay={tmp_path / 'none.jsonl'}", "none.jsonl is not a file"),
                          (f"stream:9870:record={tmp_path / 'no' / 'r.jsonl'}", "does not exist; create it first")):
        with pytest.raises(UsageError, match=message):
            operator_kind(spec)  # what collect checks before its workers start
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


def _tool_path(spec: str, seed: int) -> tuple[list[np.ndarray], list[bool]]:
    """The tool poses the scripted operator wants, and its clutch, over 3 s of a scene with a fixed object."""
    from types import SimpleNamespace

    scene = SimpleNamespace(target=SimpleNamespace(object=SimpleNamespace(height=0.05)))
    start = np.eye(4)
    start[:3, 3] = (0.3, 0.0, 1.0)
    objects = [(np.array([0.35, 0.1, 0.8]), np.array([0.0, 0.0, 0.0, 1.0]))]

    def view(t: float) -> RigView:
        return RigSnapshot(t=t, tcp=start, objects=objects, holding=False, box=(0.2, -0.2), scene=scene)

    operator = make_operator(spec)
    operator.start(view(0.0), seed=seed, task="pick-place")
    poses, clutches = [], []
    for tick in range(270):
        clutches.append(operator.command(view(tick / 90)).clutch)
        poses.append(operator.pose.copy())
    return poses, clutches


def test_steady_scripted_operator_has_no_latency_or_tremor():
    steady_a, clutch_a = _tool_path("scripted:steady", seed=0)
    steady_b, _ = _tool_path("scripted:steady", seed=1)
    assert make_operator("scripted:steady").name == "scripted:steady"
    assert clutch_a[0]  # engaged from the first tick: no reaction latency
    assert all(np.array_equal(a, b) for a, b in zip(steady_a, steady_b))  # the seed moves nothing but the VR frame
    assert not np.allclose(steady_a[0], steady_a[-1])  # and it does move
    human_a, human_clutch = _tool_path("scripted", seed=0)
    human_b, _ = _tool_path("scripted", seed=1)
    assert not human_clutch[0]
    assert not all(np.array_equal(a, b) for a, b in zip(human_a, human_b))
    with pytest.raises(UsageError, match="scripted:steady"):
        make_operator("scripted:jittery")


def test_a_scripted_corrector_aims_its_grasp_from_the_upright_start_pose_not_a_tilted_tool():
    from types import SimpleNamespace

    from flywheel.rig.teleop import rotation_z

    scene = SimpleNamespace(target=SimpleNamespace(object=SimpleNamespace(height=0.05)))
    home = np.eye(4)
    home[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool pointing down
    tilted = home.copy()
    tilted[:3, :3] = home[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]])
    objects = [(np.array([0.35, 0.1, 0.8]), np.array([0.0, 0.0, 0.0, 1.0]))]  # yaw 0
    aims = {}
    for label, given_home in (("taking over", home), ("no home given", None)):
        operator = make_operator("scripted:steady")
        operator.start(RigSnapshot(t=0.0, tcp=tilted, objects=objects, holding=False, box=(0.2, -0.2), scene=scene,
                                   home=given_home), seed=0, task="pick-place")
        aims[label] = operator.phase.target[:3, :3]
    assert operator.phase.name == "approach"
    assert np.allclose(aims["taking over"], rotation_z(0.0) @ home[:3, :3])  # top-down, whatever the tool's tilt
    assert np.allclose(aims["no home given"], tilted[:3, :3])  # without a home it keeps the tool's own attitude
