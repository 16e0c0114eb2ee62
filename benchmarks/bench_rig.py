"""Rig throughput: a recorded session against a bare loop of stepSimulation + the same getCameraImage calls.

Prints frames/s of (a) `collect` with one worker, twice: over the session's own wall time (control, IK,
tactile, recording and encoding: what the session summary reports) and over the whole call (registering
the version included); (b) two bare
loops on the session's scenes: "replay" steps the physics at 450 Hz while replaying, at the physics tick
each was given, the motor commands the session's operator, IK and copilot gave (logged once, untimed, by
running the same episodes in this process), and renders the three cameras at 30 Hz. The physics is then
the session's own, bit for bit (the object ends where the session left it: checked), so the loop steps
the same contacts and the cameras draw what the session's drew. "static" renders the scene with the arm
at rest, which is cheaper to draw; (c) `collect` with two workers; and the ratios. (a), the replaying
loop and (c) run in rounds, and the best of each is compared as well. Also both renderers' frames/s and the renderer
that ran. Sessions record with the rig's default codec unless --video-codec says otherwise.
`--renderer auto` times the renderers once per machine and remembers the choice
(`flywheel.rig.renderer_cache`); the benchmark makes that choice first, in a process of its own, and prints
what it cost, so that every timed session finds it made, as every session after a machine's first does.
Usage: python benchmarks/bench_rig.py [--episodes N] [--resolution PX] [--rounds R] [--video-codec av1|h264]
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from flywheel.rig.cameras import CameraSetup
from flywheel.rig.embodiment import XHAND
from flywheel.rig.objects import load_object_set
from flywheel.rig.scenes import make_scene
from flywheel.rig.session import CollectRequest, collect
from flywheel.rig.world import PHYSICS_HZ, RigConfig, World
from flywheel.samples import quiet_native_stderr
from flywheel.store.store import Store
from flywheel.video_codecs import VIDEO_CODECS


class Commands(NamedTuple):
    """The motor commands of one session episode, by physics tick, and where the object ended."""

    by_tick: dict[int, list[tuple[str, np.ndarray]]]
    ticks: int
    object_end: np.ndarray


def session_commands(request: CollectRequest, index: int) -> Commands:
    """Run episode `index` of `request` in this process, unrecorded, logging each motor command at its tick."""
    from flywheel.rig.episode import EpisodeSetup, run_episode
    from flywheel.rig.worker import build_rig

    world, mode, operator, copilot, ik, _ = build_rig(replace(request, renderer="tiny"))  # no EGL here: workers fork
    by_tick: dict[int, list[tuple[str, np.ndarray]]] = {}
    ticks = [0]
    for kind in ("set_arm_target", "set_hand_target"):
        command = getattr(world, kind)
        setattr(world, kind, lambda q, kind=kind, command=command: (
            by_tick.setdefault(ticks[0], []).append((kind, np.array(q, dtype=np.float64))), command(q)))
    step = world.step
    world.step = lambda: (step(), ticks.__setitem__(0, ticks[0] + 1))
    setup = EpisodeSetup(world, mode, operator, copilot, ik, _Unrecorded(), max_seconds=request.max_seconds)
    run_episode(setup, make_scene(request.scene, load_object_set(request.objects), request.seed + index),
                seed=request.seed + index)
    end = world.object_pose(0)[0]
    world.close()
    operator.close()
    return Commands(by_tick, ticks[0], end)


class _Unrecorded:
    def add(self, frame, *, where: str) -> None:
        pass


def bare_loop(resolution: int, renderer: str, seed: int, commands: Commands | None, frames: int) -> tuple[float, str]:
    """stepSimulation at 450 Hz and the three cameras at 30 Hz on scene `seed`; a session's motor commands
    replayed at their ticks when given (else the arm rests), `frames` frames otherwise."""
    world = World(RigConfig(XHAND, cameras=CameraSetup(resolution=resolution, renderer=renderer)))
    world.reset(make_scene("random", load_object_set("seen"), seed))
    world.render()  # picks the renderer
    ticks = commands.ticks if commands is not None else frames * (PHYSICS_HZ // 30)
    start = time.perf_counter()
    for tick in range(ticks):
        for kind, q in commands.by_tick.get(tick, ()) if commands is not None else ():
            getattr(world, kind)(q)
        if tick % (PHYSICS_HZ // 30) == 0:  # where the session records a frame
            world.render()
        world.step()
    elapsed = time.perf_counter() - start
    if commands is not None and not np.array_equal(world.object_pose(0)[0], commands.object_end):
        raise RuntimeError(f"scene {seed}: the replay left the object elsewhere than the session did")
    name = world.renderer.name
    world.close()
    return -(-ticks // (PHYSICS_HZ // 30)) / elapsed, name


def session_request(episodes: int, workers: int, resolution: int, renderer: str, codec: str | None) -> CollectRequest:
    return CollectRequest(mode="shared-autonomy", episodes=episodes, into="D_bench", workers=workers,
                          resolution=resolution, renderer=renderer, video_codec=codec)


def session(request: CollectRequest) -> tuple[float, float, str, list[int]]:
    """frames/s of a recorded session (its own wall time; the whole call, registering included), its renderer,
    and each episode's frame count."""
    with tempfile.TemporaryDirectory() as folder, Store.open(Path(folder) / "datasets") as store:
        started = time.perf_counter()
        report = collect(store, request)
        whole = time.perf_counter() - started
        return report.frames / report.wall_s, report.frames / whole, report.renderer, [e.frames for e in report.episodes]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    parser.add_argument("--rounds", type=int, default=3, help="each round times all three; the best of each is "
                        "compared, since this machine's timings wander by 20 %% and more between runs")
    parser.add_argument("--video-codec", choices=VIDEO_CODECS, help="default: the rig's (h264)")
    args = parser.parse_args()
    if args.renderer == "auto":
        with multiprocessing.get_context("spawn").Pool(1) as pool:  # EGL must not touch this process
            chosen, seconds = pool.apply(_choose_renderer, (args.resolution,))
        print(f"renderer choice for these cameras on this machine: {chosen}, {seconds:.2f} s "
              f"(near 0 when an earlier session made it)", flush=True)
    quiet(_import_lerobot)  # imported before timing, as a session's parent does before forking workers
    one_worker = session_request(args.episodes, 1, args.resolution, args.renderer, args.video_codec)
    started = time.perf_counter()
    commands = [quiet(session_commands, one_worker, index) for index in range(args.episodes)]
    print(f"the sessions' motor commands, logged from the same episodes run unrecorded here: "
          f"{sum(len(c.by_tick) for c in commands)} ticks with commands, {time.perf_counter() - started:.1f} s",
          flush=True)
    rounds = []
    for round_ in range(1, args.rounds + 1):
        one, one_whole, ran, lengths = quiet(session, one_worker)
        replay = _pooled_rate([quiet(bare_loop, args.resolution, ran, seed, replayed, 0)[0] for seed, replayed
                               in enumerate(commands)], lengths)
        two, two_whole, _, _ = quiet(session, replace(one_worker, workers=2))
        rounds.append((replay, one, one_whole, two, two_whole))
        print(f"round {round_} ({args.episodes} episodes, {sum(lengths)} frames, renderer {ran}, video "
              f"{args.video_codec or 'default'}): bare loop replaying the session's motor commands {replay:.1f} "
              f"frames/s; collect, 1 worker {one:.1f} over the session ({one / replay:.2f}x), {one_whole:.1f} over "
              f"the whole call ({one_whole / replay:.2f}x); 2 workers {two:.1f} ({two / one:.2f}x one worker), "
              f"{two_whole:.1f} whole call ({two_whole / one_whole:.2f}x)", flush=True)
    replay, one, one_whole, two, two_whole = (max(column) for column in zip(*rounds))
    print(f"best of {len(rounds)} rounds: collect, 1 worker = {one / replay:.2f}x the bare loop over the session, "
          f"{one_whole / replay:.2f}x over the whole call (target >= 0.8x); 2 workers = {two / one:.2f}x one worker "
          f"over the session, {two_whole / one_whole:.2f}x over the whole call (target >= 1.7x)", flush=True)
    static = _pooled_rate([quiet(bare_loop, args.resolution, ran, seed, None, frames)[0] for seed, frames
                           in enumerate(lengths)], lengths)
    print(f"bare loop with the arm at rest: {static:.1f} frames/s; collect, 1 worker (best) = {one / static:.2f}x "
          f"of it", flush=True)
    # last: EGL's driver threads must not exist in this process when it forks session workers
    rates = {name: quiet(bare_loop, args.resolution, name, 0, None, 60)[0] for name in ("tiny", "egl")}
    print(f"bare loop, arm at rest, scene 0: tiny {rates['tiny']:.1f}, egl {rates['egl']:.1f} frames/s "
          f"(3 cameras at {args.resolution}px per frame)", flush=True)


def _pooled_rate(rates: list[float], frames: list[int]) -> float:
    """Frames over total time of episodes of `frames` frames run at `rates`."""
    return sum(frames) / sum(n / r for n, r in zip(frames, rates))


def _choose_renderer(resolution: int) -> tuple[str, float]:
    """Auto's choice for the sessions' cameras and the seconds it took (made and remembered here)."""
    from flywheel.rig.world import choose_renderer

    config = RigConfig(XHAND, cameras=CameraSetup(resolution=resolution, renderer="auto"))
    started = time.perf_counter()
    chosen = quiet(choose_renderer, config, make_scene("random", load_object_set("seen"), 0))
    return chosen, time.perf_counter() - started


def _import_lerobot() -> None:
    import lerobot.datasets.video_utils  # noqa: F401


def quiet(function, *args):
    with quiet_native_stderr((1, 2)):
        return function(*args)

if __name__ == "__main__":
    main()
