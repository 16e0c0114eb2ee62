"""DART (Laskey et al. 2017): the executed arm target wanders off the operator's while the recorded action
stays the operator's, so the demonstrations visit states off the operator's path and show the way back.

A policy trained on clean demonstrations fits them to about a centimetre open loop and drifts to about six in
closed loop (README, closed-loop table): it never saw a state off the path, nor an action that leaves one.
Here the tool's executed target is the operator's plus a horizontal Ornstein-Uhlenbeck offset during the
reach, faded out as the operator's target comes down to the table and gone once the hand first closes, so
the grasps still land where the operator aimed them (at full strength down to the grasp, 3 cm placed 2 of
12 pilot episodes, undisturbed 5 of the same 12; faded, 7). The arm actually moves along the disturbed
path (it is what `observation.state` and the cameras record), while `action` holds the joint targets the
operator's own path asks for.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.embodiment import ARM_JOINTS
from flywheel.rig.ik import ArmIK
from flywheel.rig.scenes import TABLE_Z

MAX_DISTURBANCE_M = 0.1
TIME_CONSTANT_S = 0.5  # how long an offset lasts: about an operator's correction time
# the Ornstein-Uhlenbeck offset itself steps every tick; low-passed, it is a drift the arm can follow
SMOOTHING_S = 0.2
# near the rig's folded elbow the tool hardly moves with shoulder_lift against wrist_1, and a disturbed
# solver drifted a radian away from the operator's joints there; a light posture task keeps it near them
POSTURE_WEIGHT = 1e-2
SETTLE_S = 0.15  # once the hand closes, what is left of the offset fades this fast
# the offset is whole while the operator's target is FULL_M above the table, and none below FADED_M
FULL_M, FADED_M = 0.10, 0.05


def check_disturbance(metres: float, *, floating_hand: bool) -> None:
    """A usable `--disturbance`: 0 (off) up to MAX_DISTURBANCE_M, and only where an arm follows the IK."""
    if not (math.isfinite(metres) and 0 <= metres <= MAX_DISTURBANCE_M):
        raise UsageError(f"--disturbance {metres:g}: give the offset's standard deviation in metres, from 0 (off) "
                         f"to {MAX_DISTURBANCE_M:g}, e.g. 0.03")
    if metres and floating_hand:
        raise UsageError("--disturbance perturbs the arm's executed target; the free-floating hand (handheld mode) "
                         "has no arm: drop --disturbance")


class Disturbance:
    """Its own IK follows the disturbed target, so the operator's IK (whose joints are recorded) stays on the
    operator's path."""

    def __init__(self, urdf: Path, *, sigma_m: float, dt: float) -> None:
        self.sigma_m, self.dt = sigma_m, dt
        self.ik = ArmIK(urdf, dt=dt, q=np.zeros(6))
        self.drift, self.offset, self.reaching = np.zeros(3), np.zeros(3), True

    def reset(self, q: np.ndarray, *, seed: int) -> None:
        self.ik.reset(q)
        self.posture = self.ik.solver.add_joints_task()
        self.posture.configure("posture", "soft", POSTURE_WEIGHT)
        self.rng = np.random.default_rng([seed, 11])
        self.drift, self.offset = np.zeros(3), np.zeros(3)
        self.reaching = True

    def executed(self, target: np.ndarray, operator_q: np.ndarray, *, hand_closed: bool) -> np.ndarray:
        """The joint targets the arm is sent this tick, for the operator's tool `target` (which the operator's
        IK reaches with `operator_q`)."""
        self.posture.set_joints(dict(zip(ARM_JOINTS, map(float, operator_q))))
        offset = self.advance(hand_closed=hand_closed)
        moved = np.array(target, dtype=np.float64)
        moved[:3, 3] += offset * fade(moved[2, 3] - TABLE_Z)
        return self.ik.step(moved)

    def advance(self, *, hand_closed: bool) -> np.ndarray:
        """The offset one tick on: wandering during the reach, decaying once the hand has first closed."""
        self.reaching = self.reaching and not hand_closed
        if self.reaching:  # the low-passed offset's stationary standard deviation is sigma_m per horizontal axis
            rate = self.dt / TIME_CONSTANT_S
            sigma = self.sigma_m * math.sqrt((TIME_CONSTANT_S + SMOOTHING_S) / TIME_CONSTANT_S)
            self.drift[:2] += -self.drift[:2] * rate + sigma * math.sqrt(2 * rate) * self.rng.normal(size=2)
            self.offset += (self.drift - self.offset) * (self.dt / SMOOTHING_S)
        else:
            self.offset *= math.exp(-self.dt / SETTLE_S)
        return self.offset


def fade(height_m: float) -> float:
    """How much of the offset applies with the operator's target `height_m` above the table."""
    return min(max((height_m - FADED_M) / (FULL_M - FADED_M), 0.0), 1.0)
