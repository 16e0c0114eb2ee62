"""Rig throughput: a recorded session against a bare loop of stepSimulation + the same getCameraImage calls.

Prints frames/s of (a) the bare loop on the same scene, (b) `collect` with one worker (recording, encoding,
registering included), (c) `collect` with two workers, and the ratios; also the renderer that ran and
both renderers' images/s. Usage: python benchmarks/bench_rig.py [--episodes N] [--resolution PX]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from flywheel.rig.cameras import CameraSetup
from flywheel.rig.embodiment import XHAND
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import make_scene
from flywheel.rig.session import CollectRequest, collect
from flywheel.rig.world import PHYSICS_HZ, RigConfig, World
from flywheel.samples import quiet_native_stderr
from flywheel.store.store import Store


def bare_loop(resolution: int, renderer: str, frames: int) -> tuple[float, str]:
    """stepSimulation at 450 Hz and the three cameras at 30 Hz, nothing else (no control, no recording)."""
    world = World(RigConfig(XHAND, cameras=CameraSetup(resolution=resolution, renderer=renderer)))
    world.reset(make_scene("random", load_object_set("seen"), 0))
    world.render()  # picks the renderer
    start = time.perf_counter()
    for _ in range(frames):
        for _ in range(PHYSICS_HZ // 30):
            world.step()
        world.render()
    elapsed = time.perf_counter() - start
    name = world.renderer.name
    world.close()
    return frames / elapsed, name


def session(episodes: int, workers: int, resolution: int, renderer: str) -> tuple[float, str]:
    with tempfile.TemporaryDirectory() as folder, Store.open(Path(folder) / "datasets") as store:
        report = collect(store, CollectRequest(mode="shared-autonomy", episodes=episodes, into="D_bench",
                                               workers=workers, resolution=resolution, renderer=renderer))
        return report.frames / report.wall_s, report.renderer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    args = parser.parse_args()
    quiet(_import_lerobot)  # imported before timing, as a session's parent does before forking workers
    rates = {name: quiet(bare_loop, args.resolution, name, 60)[0] for name in ("tiny", "egl")}
    print(f"bare-loop frames/s with tiny {rates['tiny']:.1f}, egl {rates['egl']:.1f} "
          f"(3 cameras at {args.resolution}px per frame)", flush=True)
    bare, chosen = quiet(bare_loop, args.resolution, args.renderer, 300)
    print(f"bare loop (stepSimulation + getCameraImage, renderer {chosen}): {bare:.1f} frames/s", flush=True)
    one, ran = quiet(session, args.episodes, 1, args.resolution, args.renderer)
    print(f"collect, 1 worker ({args.episodes} episodes, recorded + registered, renderer {ran}): {one:.1f} "
          f"frames/s = {one / bare:.2f}x the bare loop (target >= 0.8x)", flush=True)
    two, _ = quiet(session, args.episodes, 2, args.resolution, args.renderer)
    print(f"collect, 2 workers: {two:.1f} frames/s = {two / one:.2f}x one worker (target >= 1.7x)", flush=True)


def _import_lerobot() -> None:
    import lerobot.datasets.video_utils  # noqa: F401


def quiet(function, *args):
    with quiet_native_stderr((1, 2)):
        return function(*args)

if __name__ == "__main__":
    main()
