"""Velocity-level QP inverse kinematics for the arm with placo (on Pinocchio).

Each tick solves min_q̇ Σ w_i ‖J_i q̇ + e_i‖² subject to joint position and velocity limits, with a frame
task on the tool centre point and a small regularisation, then integrates q_{t+1} = q_t + q̇ Δt.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flywheel.rig.embodiment import ARM_JOINTS

TCP_FRAME = "tcp"


class ArmIK:
    def __init__(self, urdf: Path, *, dt: float, q: np.ndarray, regularisation: float = 1e-4) -> None:
        self.urdf, self.dt, self.regularisation = urdf, dt, regularisation
        self.reset(q)

    def reset(self, q: np.ndarray) -> None:
        """A fresh solver at `q`, so an episode starts from no solver history."""
        import placo

        urdf, dt, regularisation = self.urdf, self.dt, self.regularisation
        self.robot = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions)
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        self.solver.enable_joint_limits(True)
        self.solver.enable_velocity_limits(True)
        self.solver.dt = dt
        self.set_q(q)
        self.task = self.solver.add_frame_task(TCP_FRAME, self.tcp())
        self.task.configure(TCP_FRAME, "soft", 1.0, 1.0)
        self.solver.add_regularization_task(regularisation)

    def set_q(self, q: np.ndarray) -> None:
        for name, value in zip(ARM_JOINTS, q):
            self.robot.set_joint(name, float(value))
        self.robot.update_kinematics()

    def q(self) -> np.ndarray:
        return np.array([self.robot.get_joint(name) for name in ARM_JOINTS])

    def tcp(self) -> np.ndarray:
        """The tool centre point's pose in the world (4x4)."""
        return np.array(self.robot.get_T_world_frame(TCP_FRAME))

    def step(self, target: np.ndarray) -> np.ndarray:
        """One control tick towards the 4x4 `target`; the new joint positions."""
        self.task.T_world_frame = np.asarray(target, dtype=np.float32).astype(np.float64)  # see command_precision
        self.solver.solve(True)
        self.robot.update_kinematics()
        return self.q()


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(position error in m, rotation error in rad) between two 4x4 poses."""
    rotation = a[:3, :3].T @ b[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), angle
