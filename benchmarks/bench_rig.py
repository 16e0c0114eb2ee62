"""Rig throughput: a recorded session against a bare loop of stepSimulation + the same getCameraImage calls.

Prints frames/s of (a) `collect` with one worker, twice: over the session's own wall time (control, IK,
tactile, recording and encoding: what the session summary reports) and over the whole call (registering
the version included); (b) two bare
loops on the session's scenes: "replay" steps the physics while replaying the session's recorded joint
targets and renders the three cameras at 30 Hz, so the cameras see what the session's cameras saw (the arm
moving through the views, the wrist camera following it); "static" renders the scene with the arm at rest,
which is cheaper to draw; (c) `collect` with two workers; and the ratios. Also both renderers' frames/s
and the renderer that ran.
Usage: python benchmarks/bench_rig.py [--episodes N] [--resolution PX]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from flywheel.rig.cameras import CameraSetup
from flywheel.rig.embodiment import XHAND
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import make_scene
from flywheel.rig.session import CollectRequest, collect
from flywheel.rig.world import PHYSICS_HZ, RigConfig, World
from flywheel.samples import quiet_native_stderr
from flywheel.store.store import Store


def bare_loop(resolution: int, renderer: str, seed: int, targets: np.ndarray | None, frames: int) -> tuple[float, str]:
    """stepSimulation at 450 Hz and the three cameras at 30 Hz on scene `seed`; joint targets replayed when given."""
    world = World(RigConfig(XHAND, cameras=CameraSetup(resolution=resolution, renderer=renderer)))
    world.reset(make_scene("random", load_object_set("seen"), seed))
    world.render()  # picks the renderer
    count = len(targets) if targets is not None else frames
    start = time.perf_counter()
    for frame in range(count):
        if targets is not None:
            world.set_arm_target(targets[frame, :6])
            world.set_hand_target(targets[frame, 6:])
        for _ in range(PHYSICS_HZ // 30):
            world.step()
        world.render()
    elapsed = time.perf_counter() - start
    name = world.renderer.name
    world.close()
    return count / elapsed, name


def session(episodes: int, workers: int, resolution: int, renderer: str
            ) -> tuple[float, float, str, list[np.ndarray]]:
    """frames/s of a recorded session (its own wall time; the whole call, registering included), its renderer,
    and each episode's recorded joint targets."""
    from flywheel.train.data import load_episodes

    with tempfile.TemporaryDirectory() as folder, Store.open(Path(folder) / "datasets") as store:
        started = time.perf_counter()
        report = collect(store, CollectRequest(mode="shared-autonomy", episodes=episodes, into="D_bench",
                                               workers=workers, resolution=resolution, renderer=renderer))
        whole = time.perf_counter() - started
        actions = load_episodes(store, report.commit.version, ["action"]).features["action"]
        return report.frames / report.wall_s, report.frames / whole, report.renderer, actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    args = parser.parse_args()
    quiet(_import_lerobot)  # imported before timing, as a session's parent does before forking workers
    one, one_whole, ran, actions = quiet(session, args.episodes, 1, args.resolution, args.renderer)
    print(f"collect, 1 worker ({args.episodes} episodes, {sum(map(len, actions))} frames, renderer {ran}): "
          f"{one:.1f} frames/s over the session, {one_whole:.1f} over the whole call (registering included)",
          flush=True)
    replay = _pooled_rate([quiet(bare_loop, args.resolution, ran, seed, targets, 0)[0] for seed, targets
                           in enumerate(actions)], actions)
    static = _pooled_rate([quiet(bare_loop, args.resolution, ran, seed, None, len(targets))[0] for seed, targets
                           in enumerate(actions)], actions)
    print(f"bare loop replaying the session's joint targets (stepSimulation + getCameraImage, renderer {ran}): "
          f"{replay:.1f} frames/s; collect = {one / replay:.2f}x of it over the session, {one_whole / replay:.2f}x "
          f"over the whole call (target >= 0.8x)", flush=True)
    print(f"bare loop with the arm at rest: {static:.1f} frames/s; collect = {one / static:.2f}x / "
          f"{one_whole / static:.2f}x of it", flush=True)
    two, two_whole, _, _ = quiet(session, args.episodes, 2, args.resolution, args.renderer)
    print(f"collect, 2 workers: {two:.1f} frames/s over the session = {two / one:.2f}x one worker; "
          f"{two_whole:.1f} over the whole call = {two_whole / one_whole:.2f}x (target >= 1.7x)", flush=True)
    # last: EGL's driver threads must not exist in this process when it forks session workers
    rates = {name: quiet(bare_loop, args.resolution, name, 0, None, 60)[0] for name in ("tiny", "egl")}
    print(f"bare loop, arm at rest, scene 0: tiny {rates['tiny']:.1f}, egl {rates['egl']:.1f} frames/s "
          f"(3 cameras at {args.resolution}px per frame)", flush=True)


def _pooled_rate(rates: list[float], actions: list[np.ndarray]) -> float:
    """Frames over total time of episodes run at `rates`."""
    frames = [len(a) for a in actions]
    return sum(frames) / sum(n / r for n, r in zip(frames, rates))


def _import_lerobot() -> None:
    import lerobot.datasets.video_utils  # noqa: F401


def quiet(function, *args):
    with quiet_native_stderr((1, 2)):
        return function(*args)

if __name__ == "__main__":
    main()
