"""One rig worker: a pybullet client running its share of a session's episodes into one dataset part."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

from flywheel.disk_space import disk_full, is_out_of_space


def preload_worker_modules(*, learned: bool) -> None:
    """Import what a worker needs, so that workers forked afterwards share it instead of each importing it
    (building the rig took 0.96 s of a worker's start without, 0.08 s with: placo and Pinocchio, pybullet,
    PyAV, pandas' parquet engine). `learned`: a learned copilot or policy runs in each worker, so torch and
    LeRobot's dataset utilities too (the recording itself needs neither: `flywheel.lerobot_info`)."""
    import av  # noqa: F401 - also what the video encoders forked from a worker run on
    import pandas as pd
    import placo  # noqa: F401
    import pybullet  # noqa: F401

    import flywheel.algebra.append  # noqa: F401
    import flywheel.algebra.video  # noqa: F401
    import flywheel.recording  # noqa: F401
    import flywheel.rig.episode  # noqa: F401

    if learned:
        import lerobot.datasets.utils  # noqa: F401 - torch, torchvision, HF datasets
        import lerobot.datasets.video_utils  # noqa: F401
    pd.io.parquet.get_engine("auto")  # imports the parquet engine pandas writes with


def build_rig(request):
    """(world, mode, operator, copilot, ik, features) for a request."""
    import numpy as np

    from flywheel.rig.cameras import CameraSetup
    from flywheel.rig.copilots import make_copilot
    from flywheel.rig.embodiment import embodiment
    from flywheel.rig.features import session_features
    from flywheel.rig.ik import ArmIK
    from flywheel.rig.modes import mode
    from flywheel.rig.operators import make_operator
    from flywheel.rig.world import RigConfig, World

    chosen, hand = mode(request.mode), embodiment(request.embodiment)
    cameras = CameraSetup(request.resolution, tuple(request.cameras), frozenset(request.occluded), request.renderer)
    config = RigConfig(hand, floating_hand=chosen.floating_hand, cameras=cameras, gui=request.gui,
                       sim=Path(request.sim) if request.sim else None)
    world = World(config)
    ik = None if chosen.floating_hand else ArmIK(config.ik_urdf(), dt=1.0 / 90, q=np.zeros(6))
    features = session_features(hand, floating=chosen.floating_hand, cameras=cameras.names,
                                resolution=cameras.resolution, grid=request.record_grid)
    copilot = make_copilot(request.copilot or chosen.default_copilot)
    return world, chosen, make_operator(request.operator), copilot, ik, features


def episode_runner(request, chosen) -> Callable:
    """(setup, scene, seed) -> outcome: the operator's episode, or in corrective mode the policy's, corrected."""
    from flywheel.rig.episode import run_episode

    if not chosen.policy_drives:
        return lambda setup, scene, seed: run_episode(setup, scene, seed=seed)
    from flywheel.rig.corrective import run_corrective_episode
    from flywheel.rig.policy_driver import load_driver
    from flywheel.rig.takeover import FailureWatch

    driver = load_driver(Path(request.policies), request.policy, instruction=chosen.instruction)
    watch = FailureWatch(budget_s=request.takeover_after)
    return lambda setup, scene, seed: run_corrective_episode(setup, scene, driver=driver, watch=watch, seed=seed)


def run_part(request, indices: list[int], root: Path, *, should_stop: Callable[[], bool],
             report: Callable[[str, Any], None]) -> str | None:
    """Run episodes `indices`, each written and finalized as its own dataset under `root` as soon as it ends
    and marked complete in the session journal at `root`, then reported as ("episode", (EpisodeSummary,
    WrittenPart)), so a crash of the worker or of the session loses only the episode in progress.
    A failed episode is reported as ("error", message) and ends the worker. Returns the renderer that ran."""
    from flywheel.algebra.append import WrittenPart
    from flywheel.recording import EpisodeWriter
    from flywheel.rig.journal import mark_complete, part_root
    from flywheel.rig.episode import EpisodeSetup, Interrupted
    from flywheel.rig.objects import load_object_set
    from flywheel.rig.scenes import make_scene
    from flywheel.rig.session import DEFAULT_VIDEO_CODEC, EpisodeSummary

    from flywheel.video_encoder import start_encoders

    # while the rig is built; forked, since this process has no thread and no pybullet client yet
    start_encoders([f"observation.images.{camera}" for camera in request.cameras], fork=True)
    world, chosen, operator, copilot, ik, features = build_rig(request)
    objects = load_object_set(request.objects, sim=Path(request.sim) if request.sim else None)
    setup = EpisodeSetup(world, chosen, operator, copilot, ik, None, max_seconds=request.max_seconds,
                         record_grid=request.record_grid, should_stop=should_stop,
                         disturbance=_disturbance(request, world))
    run = episode_runner(request, chosen)
    try:
        for index in indices:
            if should_stop():
                break
            seed = request.seed + index
            scene = make_scene(request.scene, objects, seed)
            started = _now()
            writer = setup.writer = EpisodeWriter(part_root(root, index), 30, features=features,
                                                codec=request.video_codec or DEFAULT_VIDEO_CODEC)
            setup.crash_label = f"rig-episode-{index}"
            try:
                outcome = run(setup, scene, seed)
            except Interrupted:
                writer.discard()
                break
            except Exception as failure:  # noqa: BLE001 - the finished episodes are still registered
                writer.discard()
                report("error", str(disk_full(root, doing=f"recording episode {index}")) if is_out_of_space(failure)
                       else f"episode {index} (scene {request.scene}, seed {seed}) failed: {failure}")
                break
            writer.end_episode(_metadata(request, chosen, operator, copilot, scene, seed, index, outcome, world),
                               task=chosen.instruction, wait=False)  # the encoders finish while the tables are written
            writer.finalize()
            summary = EpisodeSummary(index, outcome.success, outcome.reason, outcome.frames, _now() - started,
                                     outcome.operator_active_s,
                                     takeover=outcome.takeover.rule if outcome.takeover else None)
            part = WrittenPart(writer.root, writer.metadata, f"session episode {index}")
            mark_complete(root, index, part, dataclasses.asdict(summary))
            report("episode", (summary, part))
    finally:
        renderer = world.renderer.name if world.renderer else None
        world.close()
        operator.close()
    return renderer


def _disturbance(request, world):
    """DART's disturbance of the executed arm target, where the session asks for one."""
    if not request.disturbance_m:
        return None
    from flywheel.rig.disturbance import Disturbance
    from flywheel.rig.episode import TELEOP_HZ

    return Disturbance(world.config.ik_urdf(), sigma_m=request.disturbance_m, dt=1.0 / TELEOP_HZ)


def _now() -> float:
    import time

    return time.perf_counter()


def _metadata(request, chosen, operator, copilot, scene, seed, index, outcome, world) -> dict[str, Any]:
    target = scene.target
    return {
        "source": "sim", "mode": chosen.name, "operator": operator.name, "copilot": copilot.name,
        "object": target.object.id, "object_set": request.objects, "objects_in_scene": len(scene.placements),
        "scene": scene.kind, "seed": seed, "cell": scene.cell, "inverted": target.inverted,
        "success": outcome.success, "outcome": outcome.reason, "embodiment": request.embodiment,
        "session_episode": index, "resolution": request.resolution, "occluded": sorted(request.occluded),
        "renderer": world.renderer.name, "operator_active_s": round(outcome.operator_active_s, 3),
        "failure_frames": None, "recovery_frames": None, **_corrective_metadata(request, chosen, outcome),
        **({"disturbance_m": request.disturbance_m} if request.disturbance_m else {}),
    }


def _corrective_metadata(request, chosen, outcome) -> dict[str, Any]:
    """A corrective session's episode: who finished it, why the corrector took over, its two parts' frames."""
    if not chosen.policy_drives:
        return {}
    takeover = outcome.takeover
    return {"mode": "corrective" if takeover else "policy", "policy": request.policy,
            "takeover": takeover.reason if takeover else None, "takeover_rule": takeover.rule if takeover else None,
            **outcome.frame_ranges()}
