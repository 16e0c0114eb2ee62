"""DART's disturbance: the arm is sent a wandering target, the dataset records the operator's."""

from __future__ import annotations

import numpy as np
import pytest

from flywheel.errors import UsageError
from flywheel.rig.disturbance import FADED_M, FULL_M, Disturbance, check_disturbance, fade
from flywheel.rig.embodiment import ARM_HOME
from flywheel.rig.ik import ArmIK
from flywheel.rig.scenes import TABLE_Z
from flywheel.rig.world import sim_folder

URDF = sim_folder() / "urdf" / "ur3e.urdf"
DT = 1 / 90


@pytest.mark.parametrize("metres", [-0.01, float("nan"), float("inf"), 0.5])
def test_an_unusable_disturbance_is_refused_naming_the_value(metres):
    with pytest.raises(UsageError, match=r"--disturbance .*: give the offset's standard deviation in metres"):
        check_disturbance(metres, floating_hand=False)


def test_the_free_floating_hand_takes_no_disturbance():
    check_disturbance(0.0, floating_hand=True)
    with pytest.raises(UsageError, match=r"handheld mode\) has no arm: drop --disturbance"):
        check_disturbance(0.03, floating_hand=True)


def test_the_offset_wanders_horizontally_with_the_asked_spread_then_decays_once_the_hand_closes():
    disturbance = Disturbance(URDF, sigma_m=0.03, dt=DT)
    disturbance.reset(ARM_HOME, seed=0)
    offsets = np.array([disturbance.advance(hand_closed=False).copy() for _ in range(90 * 600)])
    assert np.all(offsets[:, 2] == 0)
    spread = offsets[900:, :2].std(axis=0)  # after the first 10 s, stationary
    assert np.all(np.abs(spread - 0.03) < 0.006), spread
    steps = np.linalg.norm(np.diff(offsets[:, :2], axis=0), axis=1)
    # smooth: the raw Ornstein-Uhlenbeck steps ~8 mm a tick per axis; low-passed, 99 % move under 4 mm (36 cm/s)
    assert np.percentile(steps, 99) < 0.004 and np.median(steps) < 0.002
    for _ in range(45):  # half a second after the close
        last = disturbance.advance(hand_closed=True)
    assert np.linalg.norm(last) < 0.05 * np.linalg.norm(offsets[-1]) + 1e-9
    assert np.linalg.norm(disturbance.advance(hand_closed=False)) <= np.linalg.norm(last)  # it stays off after


def test_the_offset_fades_as_the_target_comes_down_to_the_table():
    assert fade(FULL_M + 0.05) == 1.0 and fade(FULL_M) == 1.0
    assert fade(FADED_M) == 0.0 and fade(0.0) == 0.0
    assert 0.0 < fade((FULL_M + FADED_M) / 2) < 1.0


def _reach(disturbance: Disturbance, target: np.ndarray, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """(the operator's joints, the joints sent) after `ticks` ticks towards `target`."""
    operator = ArmIK(URDF, dt=DT, q=ARM_HOME)
    sent = operator_q = ARM_HOME
    for _ in range(ticks):
        operator_q = operator.step(target)
        sent = disturbance.executed(target, operator_q, hand_closed=False)
    return operator_q, sent


def test_high_above_the_table_the_arm_is_sent_off_the_operators_path_and_low_down_onto_it():
    home = ArmIK(URDF, dt=DT, q=ARM_HOME).tcp()
    for height, moved in ((FULL_M + 0.04, True), (FADED_M - 0.01, False)):
        target = home.copy()
        target[2, 3] = TABLE_Z + height
        disturbance = Disturbance(URDF, sigma_m=0.03, dt=DT)
        disturbance.reset(ARM_HOME, seed=3)
        operator_q, sent = _reach(disturbance, target, 180)
        sent_tool = ArmIK(URDF, dt=DT, q=sent).tcp()
        gap = sent_tool[:3, 3] - target[:3, 3]
        if moved:
            assert 0.003 < np.linalg.norm(gap[:2]) < 0.15 and abs(gap[2]) < 0.005, gap
            assert np.abs(sent - operator_q).max() < 0.5  # the posture task keeps the same arm configuration
        else:
            assert np.linalg.norm(gap) < 0.002 and np.allclose(sent, operator_q, atol=0.01), gap
