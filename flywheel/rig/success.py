"""Automatic success judgement at the end of an episode."""

from __future__ import annotations

import numpy as np

from flywheel.rig.scenes import BOX_CENTRE, BOX_SIZE, TABLE_Z

LIFT_M = 0.05


def in_box(position: np.ndarray) -> bool:
    (x, y), (w, d, h) = BOX_CENTRE, BOX_SIZE
    return abs(position[0] - x) < w / 2 and abs(position[1] - y) < d / 2 and position[2] < TABLE_Z + h + 0.02


def judge(world, script: str) -> tuple[bool, str]:
    """(success, reason): placed in the box and let go, or lifted and still held."""
    position, _ = world.object_pose(0)
    if script == "pick-place":
        if in_box(position) and not world.hand_touches(0):
            return True, "placed in the box"
        return False, "the object is not in the box" if not in_box(position) else "the object is still in the hand"
    lifted = position[2] - world.start_poses[0][0][2] >= LIFT_M
    held = {"thumb"} <= world.fingers_touching(0) and len(world.fingers_touching(0)) >= 2
    if lifted and held:
        return True, "lifted and held"
    return False, "not lifted" if not lifted else "not held by thumb and a finger"
