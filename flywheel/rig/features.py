"""The features a rig session records (DESIGN.md §3), per embodiment and for the free hand."""

from __future__ import annotations

from typing import Any

from flywheel.rig.embodiment import ARM_JOINTS, FINGERS, Embodiment
from flywheel.rig.tactile import GRID

# who commanded a limb in a frame (features control.arm / control.hand)
CONTROL_SOURCES = ("idle", "operator", "copilot", "policy", "corrector", "script")
POSE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw"]
# the simulator's ground truth of the object to pick, in the world frame. No robot outside the rig has it, so
# no policy reads it at inference (LeRobot's read observation.state, environment_state and images); the VLA
# recipes train their image encoder to predict it (flywheel_vla's object_feature)
OBJECT_POSE = "observation.sim.object_pose"


def _vector(names: list[str]) -> dict[str, Any]:
    return {"dtype": "float32", "shape": (len(names),), "names": names}


def session_features(hand: Embodiment, *, floating: bool, cameras: tuple[str, ...], resolution: int,
                     grid: bool = True) -> dict[str, dict[str, Any]]:
    hand_names = list(hand.hand_joints)
    actuated = [j.name for j in hand.actuated]
    features: dict[str, dict[str, Any]] = {}
    if floating:
        features["observation.state"] = _vector(hand_names)
        features["observation.hand_pose"] = _vector(POSE_NAMES)
        features["action"] = _vector([f"target_{n}" for n in POSE_NAMES] + actuated)
    else:
        features["observation.state"] = _vector(list(ARM_JOINTS) + hand_names)
        features["action"] = _vector(list(ARM_JOINTS) + actuated)
    features["observation.effort"] = _vector(hand_names)
    # the operator's grip command: the hand's target in full teleop, the grasp trigger for a copilot
    features["observation.grip"] = _vector(["grip"])
    features["observation.tactile.force"] = {"dtype": "float32", "shape": (len(FINGERS), 3),
                                             "names": ["finger", "axis"]}
    if grid:
        features["observation.tactile.grid"] = {"dtype": "float32", "shape": (len(FINGERS), *GRID, 3),
                                                "names": ["finger", "across", "along", "axis"]}
    for camera in cameras:
        features[f"observation.images.{camera}"] = {"dtype": "video", "shape": (resolution, resolution, 3),
                                                    "names": ["height", "width", "channels"]}
    features[OBJECT_POSE] = _vector(POSE_NAMES)
    for name in ("intervention", "control.arm", "control.hand"):
        features[name] = {"dtype": "int64", "shape": (1,), "names": None}
    return features
