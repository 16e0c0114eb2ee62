"""The robot embodiments: the UR3e arm's DH table and the two hands' joints (XHand1-like, RY-H2-like)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FINGERS = ("thumb", "index", "middle", "ring", "little")


@dataclass(frozen=True)
class ArmLink:
    """One row of the standard DH table plus the link's dynamics."""

    joint: str
    d: float
    a: float
    alpha: float
    mass: float
    limit: float
    velocity: float
    effort: float


# UR3e, from Universal Robots' published DH parameters and masses
UR3E = (
    ArmLink("shoulder_pan", 0.15185, 0.0, math.pi / 2, 1.98, 2 * math.pi, math.pi, 56.0),
    ArmLink("shoulder_lift", 0.0, -0.24355, 0.0, 3.4445, 2 * math.pi, math.pi, 56.0),
    ArmLink("elbow", 0.0, -0.2132, 0.0, 1.437, math.pi, math.pi, 28.0),
    ArmLink("wrist_1", 0.13105, 0.0, math.pi / 2, 0.871, 2 * math.pi, 2 * math.pi, 12.0),
    ArmLink("wrist_2", 0.08535, 0.0, -math.pi / 2, 0.805, 2 * math.pi, 2 * math.pi, 12.0),
    ArmLink("wrist_3", 0.0921, 0.0, 0.0, 0.261, 2 * math.pi, 2 * math.pi, 12.0),
)
ARM_JOINTS = tuple(link.joint for link in UR3E)
# elbow up, tool pointing down over the workspace
ARM_HOME = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])


@dataclass(frozen=True)
class HandJoint:
    """A hand joint; `mimic` = (driving joint, ratio) for passively coupled joints."""

    name: str
    finger: str
    lower: float
    upper: float
    closed: float  # the grasp synergy's target
    effort: float
    mimic: tuple[str, float] | None = None


@dataclass(frozen=True)
class Embodiment:
    name: str
    description: str
    hand: tuple[HandJoint, ...]
    grip_force_n: float

    @property
    def hand_joints(self) -> tuple[str, ...]:
        return tuple(joint.name for joint in self.hand)

    @property
    def actuated(self) -> tuple[HandJoint, ...]:
        return tuple(joint for joint in self.hand if joint.mimic is None)

    @property
    def fingertips(self) -> tuple[str, ...]:
        return tuple(f"{finger}_tip" for finger in FINGERS)

    def open_pose(self) -> np.ndarray:
        return np.array([min(max(0.0, j.lower), j.upper) for j in self.actuated])

    def closed_pose(self) -> np.ndarray:
        return np.array([j.closed for j in self.actuated])

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([j.lower for j in self.actuated]), np.array([j.upper for j in self.actuated])

    def finger_of_actuated(self) -> np.ndarray:
        """Index into FINGERS of each actuated joint (for the per-finger force rule)."""
        return np.array([FINGERS.index(j.finger) for j in self.actuated])


_FLEX = 1.92
XHAND = Embodiment(
    name="xhand",
    description="12-DoF five-finger hand laid out like the XHand1",
    hand=(
        HandJoint("thumb_rota1", "thumb", -0.70, 1.57, 0.0, 1.0),
        HandJoint("thumb_rota2", "thumb", 0.0, 1.57, 0.9, 1.2),
        HandJoint("thumb_bend", "thumb", 0.0, 1.83, 0.35, 0.8),
        HandJoint("index_abduction", "index", -0.17, 0.17, 0.0, 0.5),
        HandJoint("index_joint1", "index", 0.0, _FLEX, 0.9, 1.2),
        HandJoint("index_joint2", "index", 0.0, _FLEX, 0.35, 0.8),
        HandJoint("middle_joint1", "middle", 0.0, _FLEX, 0.9, 1.2),
        HandJoint("middle_joint2", "middle", 0.0, _FLEX, 0.35, 0.8),
        HandJoint("ring_joint1", "ring", 0.0, _FLEX, 0.9, 1.2),
        HandJoint("ring_joint2", "ring", 0.0, _FLEX, 0.35, 0.8),
        HandJoint("little_joint1", "little", 0.0, _FLEX, 0.9, 1.2),
        HandJoint("little_joint2", "little", 0.0, _FLEX, 0.35, 0.8),
    ),
    grip_force_n=15.0,
)

RYH2 = Embodiment(
    name="ryh2",
    description="11-joint hand like the RY-H2: 6 actuated, 5 passively coupled distal joints, fast open/close",
    hand=(
        HandJoint("thumb_rota1", "thumb", -0.70, 1.57, 0.0, 1.5),
        HandJoint("thumb_rota2", "thumb", 0.0, 1.57, 0.9, 1.8),
        HandJoint("thumb_bend", "thumb", 0.0, 1.83, 0.35, 1.2, mimic=("thumb_rota2", 0.4)),
        HandJoint("index_joint1", "index", 0.0, _FLEX, 0.9, 1.8),
        HandJoint("index_joint2", "index", 0.0, _FLEX, 0.35, 1.2, mimic=("index_joint1", 0.4)),
        HandJoint("middle_joint1", "middle", 0.0, _FLEX, 0.9, 1.8),
        HandJoint("middle_joint2", "middle", 0.0, _FLEX, 0.35, 1.2, mimic=("middle_joint1", 0.4)),
        HandJoint("ring_joint1", "ring", 0.0, _FLEX, 0.9, 1.8),
        HandJoint("ring_joint2", "ring", 0.0, _FLEX, 0.35, 1.2, mimic=("ring_joint1", 0.4)),
        HandJoint("little_joint1", "little", 0.0, _FLEX, 0.9, 1.8),
        HandJoint("little_joint2", "little", 0.0, _FLEX, 0.35, 1.2, mimic=("little_joint1", 0.4)),
    ),
    grip_force_n=15.0,
)

EMBODIMENTS = {e.name: e for e in (XHAND, RYH2)}


def embodiment(name: str) -> Embodiment:
    from flywheel.errors import UsageError

    try:
        return EMBODIMENTS[name]
    except KeyError:
        raise UsageError(f"unknown embodiment {name!r}; choose one of {', '.join(EMBODIMENTS)}") from None
