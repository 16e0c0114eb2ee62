"""One episode in the rig: operator at 90 Hz through the clutch and QP IK, copilot at 50 Hz, recording at 30 Hz."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.copilots import Copilot, HandView
from flywheel.rig.features import CONTROL_SOURCES, OBJECT_POSE
from flywheel.rig.ik import ArmIK
from flywheel.rig.modes import Mode
from flywheel.rig.operators.base import Operator
from flywheel.rig.scenes import BOX_CENTRE, Scene
from flywheel.rig.success import judge
from flywheel.rig.teleop import Clutch
from flywheel.rig.world import PHYSICS_HZ, World, command_precision, matrix_quaternion
from flywheel.store.staging import crashpoint

TELEOP_HZ, RECORD_HZ = 90, 30
SETTLE_S = 0.3  # recorded after the operator says done, so the outcome is visible in the data


class Interrupted(Exception):
    """The session was asked to stop; the episode in progress is dropped."""


@dataclass(frozen=True)
class Takeover:
    """Where a corrector took over from a policy (corrective sessions)."""

    frame: int  # the first frame the corrector commanded
    reason: str
    rule: str  # which rule of the failure watch fired (flywheel.rig.takeover.Failure)


@dataclass
class EpisodeOutcome:
    success: bool
    reason: str
    frames: int
    sim_seconds: float
    operator_active_s: float
    takeover: Takeover | None = None

    def frame_ranges(self) -> dict[str, list[int] | None]:
        """The failure context (the policy's frames) and the recovery (the corrector's) as [START, END) ranges;
        None where there was no takeover or the part is empty."""
        if self.takeover is None:
            return {"failure_frames": None, "recovery_frames": None}
        at = self.takeover.frame
        return {"failure_frames": [0, at] if at else None,
                "recovery_frames": [at, self.frames] if self.frames > at else None}


@dataclass
class EpisodeSetup:
    world: World
    mode: Mode
    operator: Operator
    copilot: Copilot
    ik: ArmIK | None
    writer: Any  # flywheel.recording.EpisodeWriter
    max_seconds: float = 25.0
    record_grid: bool = True
    crash_label: str = ""  # names this episode to the crash tests' kill -9 hook
    disturbance: Any = None  # flywheel.rig.disturbance.Disturbance: DART's offset on the executed arm target
    should_stop: Callable[[], bool] = lambda: False


def check_time_limit(seconds: float) -> None:
    """A usable `--max-seconds`: finite and positive (simulated seconds)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise UsageError(f"--max-seconds {seconds:g}: give a positive time limit in simulated seconds, e.g. 25")


def _code(name: str) -> np.ndarray:
    return np.array([CONTROL_SOURCES.index(name)], dtype=np.int64)


def run_episode(setup: EpisodeSetup, scene: Scene, *, seed: int) -> EpisodeOutcome:
    """Run and record one episode (the writer's episode is left open: the caller ends or discards it)."""
    setup.world.reset(scene)
    mode = setup.mode
    arm_source = "operator" if mode.operator_is_human else "script"
    return operate(setup, seed=seed, arm_source=arm_source, intervention=mode.operator_is_human)


def operate(setup: EpisodeSetup, *, seed: int, arm_source: str, intervention: bool, first_tick: int = 0,
            frames: int = 0, operator_started: bool = False) -> EpisodeOutcome:
    """The operator drives the arm (through the clutch and the IK) and the copilot the hand, from `first_tick`
    of an episode that has recorded `frames` frames so far, until the operator says done (and the scene
    settles) or `setup.max_seconds` have passed since `first_tick`."""
    world, operator, copilot = setup.world, setup.operator, setup.copilot
    copilot.reset(world.config.embodiment)
    if setup.ik is not None:
        setup.ik.reset(world.arm_q())
    disturbance = setup.disturbance  # None with the free-floating hand: validate_request refuses one there
    if disturbance is not None:
        disturbance.reset(world.arm_q(), seed=seed)
    clutch = Clutch(world.tcp_pose())
    if not operator_started:
        operator.start(WorldView(world, first_tick / PHYSICS_HZ), seed=seed, task=setup.mode.script)
    arm_code = _code(arm_source)
    hand_code = _code("copilot" if copilot.autonomous else arm_source)
    flag = np.array([int(intervention or not copilot.autonomous)], dtype=np.int64)
    grip, done_at, active, last_frame, arm_action = 0.0, None, 0.0, None, None
    copilot_every = round(PHYSICS_HZ / copilot.rate_hz)  # 50 Hz for the rule; a learned copilot at its data's rate
    tick = first_tick
    for tick in range(first_tick, first_tick + int(setup.max_seconds * PHYSICS_HZ)):
        t = tick / PHYSICS_HZ
        if tick % (PHYSICS_HZ // TELEOP_HZ) == 0:
            command = operator.command(WorldView(world, t))
            grip = command.grip
            active += (1.0 / TELEOP_HZ) if command.clutch else 0.0
            target = clutch.update(command.pose, command.clutch)
            if world.config.floating_hand:
                world.set_hand_pose(target)
            elif disturbance is None:
                world.set_arm_target(setup.ik.step(target))
            else:  # recorded: the operator's joint targets; executed: the disturbed ones
                arm_action = setup.ik.step(target)
                world.set_arm_target(disturbance.executed(target, arm_action, hand_closed=grip > 0))
            if command.done and done_at is None:
                done_at = t
        if tick % copilot_every == 0:
            positions, torques = world.hand_state()
            view = HandView(t, world.actuated_q(), positions, torques, world.tactile(grid=False).force, grip,
                            last_frame, setup.mode.instruction)
            world.set_hand_target(copilot.act(view))
        if tick % (PHYSICS_HZ // RECORD_HZ) == 0:
            if setup.should_stop():
                raise Interrupted
            if frames == 10:
                crashpoint(setup.crash_label)
            frame = last_frame = recorded_frame(world, clutch.target, arm_code, hand_code, flag, grip=grip,
                                                grid=setup.record_grid, arm_action=arm_action)
            setup.writer.add(frame, where=f"t={t:.2f}s")
            frames += 1
        world.step()
        if done_at is not None and t >= done_at + SETTLE_S:
            break
    success, reason = judge(world, setup.mode.script)
    if done_at is None:
        reason = f"timed out after {setup.max_seconds:g} s; {reason}"
    return EpisodeOutcome(success, reason, frames, (tick + 1) / PHYSICS_HZ, active)


class WorldView:
    """The RigView of `world` at time `t`, each part read from the world when first asked for: at 90 Hz, the
    tool pose, object poses and contacts cost 0.24 ms per recorded frame, and the scripted operator
    looks at them only when it starts or plans a phase."""

    def __init__(self, world: World, t: float) -> None:
        self.t, self.box, self.scene, self.extras, self._world = t, BOX_CENTRE, world.scene, {}, world

    @cached_property
    def tcp(self) -> np.ndarray:
        return self._world.tcp_pose()

    @cached_property
    def home(self) -> np.ndarray:
        return self._world.home_tool

    @cached_property
    def objects(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [self._world.object_pose(i) for i in range(len(self._world.objects))]

    @cached_property
    def holding(self) -> bool:
        fingers = self._world.fingers_touching(0)
        return "thumb" in fingers and len(fingers) >= 2


def recorded_frame(world: World, tool_target: np.ndarray, arm_code, hand_code, intervention, *, grip: float,
           grid: bool, arm_action: np.ndarray | None = None) -> dict[str, Any]:
    """One frame as recorded; `arm_action`: the arm's recorded action where it is not what the arm was sent
    (a disturbed session), else `world.arm_target`."""
    positions, torques = world.hand_state()
    tactile = world.tactile(grid=grid)
    frame: dict[str, Any] = {}
    if world.config.floating_hand:
        pose = world.tcp_pose()
        frame["observation.state"] = positions.astype(np.float32)
        frame["observation.hand_pose"] = np.concatenate([pose[:3, 3], matrix_quaternion(pose)]).astype(np.float32)
        target = np.concatenate([tool_target[:3, 3], matrix_quaternion(tool_target)])
        frame["action"] = np.concatenate([target, world.hand_target]).astype(np.float32)
    else:
        frame["observation.state"] = np.concatenate([world.arm_q(), positions]).astype(np.float32)
        arm = world.arm_target if arm_action is None else command_precision(arm_action)
        frame["action"] = np.concatenate([arm, world.hand_target]).astype(np.float32)
    frame["observation.effort"] = torques.astype(np.float32)
    frame["observation.grip"] = np.array([grip], dtype=np.float32)
    frame["observation.tactile.force"] = tactile.force
    if grid:
        frame["observation.tactile.grid"] = tactile.grid
    position, orientation = world.object_pose(0)
    frame[OBJECT_POSE] = np.concatenate([position, orientation]).astype(np.float32)
    for name, image in world.render().items():
        frame[f"observation.images.{name}"] = image
    frame["intervention"], frame["control.arm"], frame["control.hand"] = intervention, arm_code, hand_code
    return frame

