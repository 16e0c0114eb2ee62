"""Generated robots: the URDFs under sim/ are what the code generates, follow the DH table, and IK tracks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flywheel.rig.embodiment import ARM_HOME, ARM_JOINTS, RYH2, UR3E, XHAND
from flywheel.rig.objects import sim_folder
from flywheel.rig.urdf import generated_files


def test_committed_urdfs_are_the_generated_ones():
    for name, text in generated_files().items():
        assert (sim_folder() / "urdf" / name).read_text() == text, f"sim/urdf/{name} is stale: run python -m flywheel.rig.urdf"


def _dh_forward(q: np.ndarray) -> np.ndarray:
    """Standard DH forward kinematics to the flange, straight from the table (independent of the URDF)."""
    pose = np.eye(4)
    for row, angle in zip(UR3E, q):
        ct, st, ca, sa = math.cos(angle), math.sin(angle), math.cos(row.alpha), math.sin(row.alpha)
        pose = pose @ np.array([[ct, -st * ca, st * sa, row.a * ct], [st, ct * ca, -ct * sa, row.a * st],
                                [0, sa, ca, row.d], [0, 0, 0, 1]])
    return pose


@pytest.mark.parametrize("seed", range(5))
def test_pybullet_arm_matches_the_dh_table(seed):
    import pybullet as p

    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, size=6)
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(sim_folder() / "urdf" / "ur3e_xhand.urdf"), useFixedBase=True, physicsClientId=client)
        joints = {p.getJointInfo(robot, i, physicsClientId=client)[1].decode(): i
                  for i in range(p.getNumJoints(robot, physicsClientId=client))}
        links = {p.getJointInfo(robot, i, physicsClientId=client)[12].decode(): i for i in joints.values()}
        for name, value in zip(ARM_JOINTS, q):
            p.resetJointState(robot, joints[name], value, physicsClientId=client)
        position, orientation = p.getLinkState(robot, links["flange"], computeForwardKinematics=True,
                                               physicsClientId=client)[4:6]
        limits = {name: p.getJointInfo(robot, joints[name], physicsClientId=client)[8:12] for name in ARM_JOINTS}
        hand = [n for n in joints if p.getJointInfo(robot, joints[n], physicsClientId=client)[2] == p.JOINT_REVOLUTE
                and n not in ARM_JOINTS]
    finally:
        p.disconnect(client)
    expected = _dh_forward(q)
    assert np.allclose(position, expected[:3, 3], atol=1e-5)
    rotation = np.asarray(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    assert np.allclose(rotation, expected[:3, :3], atol=1e-5)
    assert limits["elbow"][:2] == pytest.approx((-math.pi, math.pi))
    assert limits["wrist_1"][3] == pytest.approx(2 * math.pi) and limits["shoulder_pan"][3] == pytest.approx(math.pi)
    assert sorted(hand) == sorted(XHAND.hand_joints)


def test_hands_have_the_specified_joints():
    assert len(XHAND.hand) == 12 and len(XHAND.actuated) == 12
    thumb = {j.name: (j.lower, j.upper) for j in XHAND.hand if j.finger == "thumb"}
    assert thumb == {"thumb_rota1": (-0.70, 1.57), "thumb_rota2": (0.0, 1.57), "thumb_bend": (0.0, 1.83)}
    assert len(RYH2.hand) == 11 and len(RYH2.actuated) == 6
    assert sum(j.mimic is not None for j in RYH2.hand) == 5


def test_ik_tracks_reachable_targets_within_a_millimetre():
    from flywheel.rig.ik import ArmIK, pose_error

    ik = ArmIK(sim_folder() / "urdf" / "ur3e.urdf", dt=1 / 90, q=ARM_HOME)
    start = ik.tcp()
    rng = np.random.default_rng(3)
    for _ in range(6):
        target = start.copy()
        target[:3, 3] = (rng.uniform(-0.40, -0.15), rng.uniform(-0.2, 0.2), rng.uniform(-0.09, 0.05))
        for _ in range(400):
            ik.step(target)
        position, angle = pose_error(ik.tcp(), target)
        assert position < 1e-3 and angle < 1e-2, (target[:3, 3], position, angle)


def test_ik_respects_velocity_limits():
    from flywheel.rig.ik import ArmIK

    ik = ArmIK(sim_folder() / "urdf" / "ur3e.urdf", dt=1 / 90, q=ARM_HOME)
    far = ik.tcp()
    far[:3, 3] += (-0.2, 0.25, -0.1)
    before = ik.q()
    after = ik.step(far)
    limits = np.array([row.velocity for row in UR3E])
    assert np.all(np.abs(after - before) <= limits / 90 + 1e-6)
