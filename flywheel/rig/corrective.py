"""A corrective episode (DESIGN.md §1.7): a trained policy drives arm and hand; on failure the operator takes
over with the copilot through the shared-autonomy interface and recovers.

The policy acts at the recording rate on the observation a session records, as in `flywheel eval`. The
failure watch (`flywheel.rig.takeover`) hands over when the policy runs out of time, stalls, makes no
progress towards the object or drops it; an operator that is a person (keyboard, pose stream) may also
take over at any moment by engaging the clutch. The frames before the takeover are the failure context,
the frames after it the recovery: they are recorded as the episode's `failure_frames` and
`recovery_frames`, and `intervention` is 1 exactly on the recovery's frames.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.episode import (RECORD_HZ, SETTLE_S, TELEOP_HZ, EpisodeOutcome, EpisodeSetup, Interrupted, Takeover,
                                  WorldView, operate, recorded_frame)
from flywheel.rig.evaluate import SUCCESS_CHECK_FRAMES
from flywheel.rig.features import CONTROL_SOURCES
from flywheel.rig.policy_driver import drive
from flywheel.rig.scenes import Scene
from flywheel.rig.success import judge
from flywheel.rig.takeover import Failure, FailureWatch
from flywheel.rig.world import PHYSICS_HZ


def run_corrective_episode(setup: EpisodeSetup, scene: Scene, *, driver, watch: FailureWatch,
                           seed: int) -> EpisodeOutcome:
    """Run and record one corrective episode (the writer's episode is left open, as in `run_episode`)."""
    world, operator = setup.world, setup.operator
    if world.config.floating_hand:
        raise UsageError("corrective sessions drive the arm; the free-floating hand has no policy to correct")
    world.reset(scene)
    driver.reset(seed)
    watch.reset()
    intervenes = getattr(operator, "intervenes", False)
    if intervenes:  # a person watches from the start and may take over at any moment
        operator.start(WorldView(world, 0.0), seed=seed, task=setup.mode.script)
    policy_code = np.array([CONTROL_SOURCES.index("policy")], dtype=np.int64)
    start_z = float(world.object_pose(0)[0][2])
    frames, solved_at, failure = 0, None, None
    tick = 0
    # the watch hands over at the budget; a policy that solved the task just before it still settles
    for tick in range(int((watch.budget_s + SETTLE_S + 1.0) * PHYSICS_HZ)):
        t = tick / PHYSICS_HZ
        if intervenes and tick % (PHYSICS_HZ // TELEOP_HZ) == 0 and operator.command(WorldView(world, t)).clutch:
            failure = Failure("operator", f"the operator took over at {t:.1f} s")
        if tick % (PHYSICS_HZ // RECORD_HZ) == 0:
            if setup.should_stop():
                raise Interrupted
            tool = world.tcp_pose()
            if solved_at is None and failure is None:
                position = world.object_pose(0)[0]
                failure = watch.failure(t, tool=tool[:3, 3], target=position, lift_m=float(position[2]) - start_z,
                                        touching=world.hand_touches(0))
            if failure is not None:
                break
            frame = recorded_frame(world, tool, policy_code, policy_code, np.zeros(1, dtype=np.int64), grip=0.0,
                                   grid=setup.record_grid)
            if solved_at is None:
                drive(world, driver, frame)
            frame["action"] = np.concatenate([world.arm_target, world.hand_target]).astype(np.float32)
            setup.writer.add(frame, where=f"t={t:.2f}s")
            frames += 1
            if solved_at is None and frames % SUCCESS_CHECK_FRAMES == 0 and judge(world, setup.mode.script)[0]:
                solved_at = t  # the scene settles, recorded, with the policy's last targets held
        world.step()
        if solved_at is not None and t >= solved_at + SETTLE_S:
            break
    if failure is None:  # solved: the watch fires at the budget otherwise
        success, verdict = judge(world, setup.mode.script)
        return EpisodeOutcome(success, f"the policy alone: {verdict}", frames, (tick + 1) / PHYSICS_HZ, 0.0)
    recovered = operate(setup, seed=seed, arm_source="corrector", intervention=True, first_tick=tick, frames=frames,
                        operator_started=intervenes)
    return replace(recovered, reason=f"{failure.reason}; corrected: {recovered.reason}",
                   takeover=Takeover(frames, failure.reason, failure.rule))
