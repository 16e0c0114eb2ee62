"""Relative motion mapping with a clutch, and the minimum-jerk profile the scripted operator moves with."""

from __future__ import annotations

import numpy as np


class Clutch:
    """While engaged, T_robot,t = T_robot,0 · (T_VR,0⁻¹ · T_VR,t); released, the robot holds its target.

    T_VR,0 and T_robot,0 are captured at the moment the clutch engages, so an operator can re-clutch to
    bring the controller back to a comfortable place without moving the robot.
    """

    def __init__(self, robot_pose: np.ndarray) -> None:
        self.target = np.array(robot_pose, dtype=np.float64)
        self.engaged = False
        self._vr0 = self._robot0 = None

    def update(self, vr_pose: np.ndarray, engaged: bool) -> np.ndarray:
        if engaged and not self.engaged:
            self._vr0, self._robot0 = np.array(vr_pose, dtype=np.float64), self.target.copy()
        self.engaged = engaged
        if engaged:
            self.target = self._robot0 @ (np.linalg.inv(self._vr0) @ vr_pose)
        return self.target


def minimum_jerk(s: float) -> float:
    """Position fraction at normalised time s in [0, 1] (Flash & Hogan 1985)."""
    s = min(max(s, 0.0), 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def interpolate_pose(a: np.ndarray, b: np.ndarray, fraction: float) -> np.ndarray:
    """Straight-line position and shortest-path rotation (via the relative rotation's axis-angle)."""
    out = np.eye(4)
    out[:3, 3] = a[:3, 3] + (b[:3, 3] - a[:3, 3]) * fraction
    relative = a[:3, :3].T @ b[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0)))
    if angle < 1e-9:
        out[:3, :3] = b[:3, :3] if fraction >= 1 else a[:3, :3]
        return out
    axis = np.array([relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]])
    axis = axis / (2 * np.sin(angle)) if np.sin(angle) > 1e-9 else _axis_of_half_turn(relative)
    out[:3, :3] = a[:3, :3] @ _rodrigues(axis, angle * fraction)
    return out


def _axis_of_half_turn(rotation: np.ndarray) -> np.ndarray:
    axis = np.sqrt(np.clip((np.diag(rotation) + 1) / 2, 0, None))
    return axis / np.linalg.norm(axis)


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
