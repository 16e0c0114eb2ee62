"""A simulated human teleoperator: approach, pre-grasp, grasp, lift and place, moving like a person.

Each movement follows a minimum-jerk profile; every phase starts after a reaction latency; the hand
trembles (an Ornstein-Uhlenbeck drift of a couple of millimetres); targets are re-aimed at the object's
current pose when a phase starts. The operator works through the clutch like a VR user: it holds a
controller somewhere in its own frame and moves it so that the relative mapping puts the tool where it
wants it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flywheel.rig.operators.base import OperatorInput, RigView
from flywheel.rig.scenes import TABLE_Z
from flywheel.rig.teleop import interpolate_pose, minimum_jerk, rotation_z

TASKS = ("pick-place", "pick-lift")


@dataclass
class _Phase:
    name: str
    target: np.ndarray
    duration: float
    grip: float
    start: float
    wait_for_hold: bool = False


class ScriptedOperator:
    name = "scripted"
    human = True
    intervenes = False  # in corrective sessions it is started when the failure watch hands over

    def __init__(self, *, speed: float = 0.25, tremor_m: float = 0.0015, latency_s: tuple[float, float] = (0.15, 0.35),
                 noise: bool = True) -> None:
        self.speed, self.tremor_m, self.latency, self.noise = speed, tremor_m, latency_s, noise
        self.name = "scripted" if noise else "scripted:steady"

    def start(self, view: RigView, *, seed: int, task: str) -> None:
        if task not in TASKS:
            raise ValueError(f"scripted operator: unknown task {task!r}")
        self.rng = np.random.default_rng([seed, 7])
        self.task = task
        self.vr_origin = np.eye(4)
        self.vr_origin[:3, :3] = rotation_z(self.rng.uniform(-math.pi, math.pi))
        self.vr_origin[:3, 3] = self.rng.uniform([-0.2, -0.2, 1.0], [0.2, 0.2, 1.4])
        self.robot_origin = view.tcp.copy()
        # grasps are aimed top-down from the upright start pose, also when taking over from a tilted tool
        self.upright = (view.home if view.home is not None else view.tcp)[:3, :3].copy()
        self._to_controller = self.vr_origin @ np.linalg.inv(self.robot_origin)
        self.drift = np.zeros(3)
        self.pose = view.tcp.copy()
        self.phases = self._plan()
        self.index, self.phase, self.grip = -1, None, 0.0
        self.engage_at = view.t + self._latency()
        self._next(view)

    def _latency(self) -> float:
        return float(self.rng.uniform(*self.latency)) if self.noise else 0.0

    def _plan(self) -> list[str]:
        steps = ["approach", "descend", "grasp", "lift"]
        return steps + (["transport", "lower", "release", "retreat"] if self.task == "pick-place" else ["hold"])

    def _aim(self, view: RigView, name: str) -> tuple[np.ndarray, float, bool]:
        """(target pose, grip, wait until holding) for phase `name`, aimed from what the operator sees now."""
        position, orientation = view.objects[0]
        height = view.scene.target.object.height
        target = self.pose.copy()
        if name == "approach":
            target[:3, :3] = self._grasp_rotation(view, orientation)
            target[:3, 3] = (position[0], position[1], TABLE_Z + height + 0.10)
        elif name == "descend":
            target[:3, 3] = (position[0], position[1], max(position[2] - 0.004, TABLE_Z + 0.028))
        elif name == "grasp":
            return target, 1.0, True
        elif name == "lift":
            target[2, 3] += 0.12
        elif name == "hold":
            target[2, 3] += 0.01
        elif name == "transport":
            target[:3, 3] = (view.box[0], view.box[1] - 0.03, TABLE_Z + 0.20)
        elif name == "lower":
            target[2, 3] = TABLE_Z + 0.12
        elif name == "release":
            return target, 0.0, False
        elif name == "retreat":
            target[2, 3] += 0.08
            return target, 0.0, False
        return target, self.grip, False

    def _grasp_rotation(self, view: RigView, orientation: np.ndarray) -> np.ndarray:
        """Top-down, turned about the vertical by the object's yaw folded into +-45 degrees of the start."""
        x, y, z, w = orientation
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        turn = (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
        return rotation_z(turn) @ self.upright

    def _next(self, view: RigView) -> None:
        self.index += 1
        if self.index >= len(self.phases):
            self.phase = None
            return
        name = self.phases[self.index]
        target, grip, wait = self._aim(view, name)
        distance = float(np.linalg.norm(target[:3, 3] - self.pose[:3, 3]))
        duration = (distance / self.speed + 0.4) if not wait else 1.6
        if name in ("release", "hold"):
            duration = 0.8 if name == "release" else 1.5
        self.phase = _Phase(name, target, duration, grip, view.t + self._latency(), wait)
        self._from = self.pose.copy()

    def command(self, view: RigView) -> OperatorInput:
        phase = self.phase
        if phase is not None and view.t >= phase.start:
            if phase.grip != self.grip:
                self.grip = phase.grip
            fraction = minimum_jerk((view.t - phase.start) / phase.duration)
            self.pose = interpolate_pose(self._from, phase.target, fraction)
            finished = view.t >= phase.start + phase.duration
            if phase.wait_for_hold and view.holding and view.t >= phase.start + 0.5:
                finished = True
            if finished:
                self._next(view)
        return OperatorInput(pose=self._controller_pose(view), clutch=view.t >= self.engage_at, grip=self.grip,
                             done=self.phase is None)

    def _controller_pose(self, view: RigView) -> np.ndarray:
        """The controller pose whose relative motion maps onto the wanted tool pose (plus tremor)."""
        wanted = self.pose.copy()
        if self.noise:
            self.drift += -self.drift * (1 / 90) / 0.3 + self.rng.normal(0, self.tremor_m * 0.35, size=3)
            wanted[:3, 3] += self.drift
        return self._to_controller @ wanted

    def close(self) -> None:
        return None
