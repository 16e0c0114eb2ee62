"""`flywheel collect`: record a session of episodes in the PyBullet rig into a dataset version."""

from __future__ import annotations

import sys
from contextlib import nullcontext

from flywheel.cli.context import Context
from flywheel.cli.formatting import SHORT_ID, version_json
from flywheel.cli.parsing import add_command
from flywheel.rig.modes import DEFAULT_TAKEOVER_S

MODES = ("force-control", "teleop", "handheld", "shared-autonomy", "corrective")


def register(subparsers, common) -> None:
    cmd = add_command(subparsers, "collect", help="run a collection session in the PyBullet rig",
                      example="flywheel collect --mode shared-autonomy --episodes 20 --into D_uni --workers 2",
                      common=common, json_output=True)
    cmd.add_argument("--mode", required=True, choices=MODES)
    cmd.add_argument("--episodes", type=int, required=True)
    cmd.add_argument("--into", required=True, metavar="NAME")
    cmd.add_argument("--objects", default="seen", metavar="seen|unseen|FILE")
    cmd.add_argument("--scene", default="random", choices=("random", "grid", "clutter", "corner"))
    cmd.add_argument("--seed", type=int, default=0, help="episode i uses scene seed SEED + i")
    cmd.add_argument("--workers", type=int, default=1, help="rig processes in parallel (scripted operator only)")
    cmd.add_argument("--operator", default="scripted", metavar="scripted|keyboard|stream:PORT",
                     help="also scripted:steady (no reaction latency, no tremor), stream:PORT:record=FILE and "
                          "stream:replay=FILE")
    cmd.add_argument("--copilot", metavar="force|force:GAIN|synergy|lstm:POLICY|vla:POLICY",
                     help="the hand's copilot (default: the mode's: synergy for teleop, force otherwise); "
                          "lstm:POLICY[@vN] runs a policy trained with `flywheel train lstm`, vla:POLICY[@vN] "
                          "one trained with `flywheel train hand-vla`")
    cmd.add_argument("--policy", metavar="POLICY[@vN]",
                     help="corrective mode: the trained uni/uni-ahfe policy that drives arm and hand until the "
                          "operator takes over")
    cmd.add_argument("--takeover-after", type=float, metavar="SECONDS",
                     help="corrective mode: the policy's time to finish alone before the corrector takes over "
                          "(it also takes over when the policy stalls, makes no progress towards the object or "
                          f"drops it; default {DEFAULT_TAKEOVER_S:g}, as long as an eval trial)")
    cmd.add_argument("--embodiment", default="xhand", choices=("xhand", "ryh2"))
    cmd.add_argument("--resolution", type=int, metavar="PX",
                     help="camera images are PX x PX (default: the policy's in corrective mode, else 128)")
    cmd.add_argument("--occlude", action="append", default=[], metavar="CAMERA",
                     help="record black frames for CAMERA (left, right, wrist); repeatable")
    cmd.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    cmd.add_argument("--video-codec", choices=("av1", "h264"),
                     help="how cameras are encoded (default: NAME's, else h264, the cheapest to record; "
                          "av1 is LeRobot's default)")
    cmd.add_argument("--max-seconds", type=float, default=25.0, help="an episode's time limit (simulated); in corrective mode the corrector's, from the "
                          "takeover")
    cmd.add_argument("--disturbance", type=float, default=0.0, metavar="METRES",
                     help="DART: while the arm reaches for the object, its executed target wanders off the "
                          "operator's by a horizontal offset of this standard deviation (e.g. 0.03); the recorded "
                          "action stays the operator's, so the data shows the way back to the path")
    cmd.add_argument("--no-grid", action="store_true", help="do not record the raw taxel grids")
    cmd.add_argument("--gui", action="store_true", help="show pybullet's GUI (needs a display)")
    cmd.add_argument("-m", "--message", default="")
    cmd.set_defaults(handler=run_collect)


def run_collect(ctx: Context) -> int:
    from flywheel.rig.session import CollectRequest, collect
    from flywheel.samples import quiet_native_stderr

    args = ctx.args
    request = CollectRequest(mode=args.mode, episodes=args.episodes, into=args.into, objects=args.objects,
                             scene=args.scene, seed=args.seed, workers=args.workers, operator=args.operator,
                             copilot=args.copilot, embodiment=args.embodiment, resolution=args.resolution,
                             occluded=tuple(args.occlude), renderer=args.renderer,
                             video_codec=args.video_codec, max_seconds=args.max_seconds,
                             record_grid=not args.no_grid, gui=args.gui, message=args.message,
                             policies=str(ctx.config.policies_root), policy=args.policy,
                             takeover_after=args.takeover_after, disturbance_m=args.disturbance,
                             user=ctx.config.user)

    def progress(episode, stream) -> None:
        if not ctx.json and not ctx.quiet:
            mark = "ok  " if episode.success else "FAIL"
            print(f"  episode {episode.index:4d} {mark} {episode.frames:4d} frames {episode.wall_s:6.1f} s  "
                  f"{episode.reason}", file=stream, flush=True)

    # progress lines go to the real stderr, also while native output to it is silenced
    with nullcontext(sys.stderr) if getattr(args, "debug", False) else quiet_native_stderr() as stream:
        report = collect(ctx.store, request, on_episode=lambda episode: progress(episode, stream))
    version = report.commit.version if report.commit else None
    data = {**report.summary(), "version": version_json(version, ctx.store.path(version)) if version else None,
            "per_episode": [vars(e) for e in report.episodes],
            "recovered": [str(r.version.key) for r in report.recovered]}

    def human() -> None:
        for recovered in report.recovered:
            print(f"registered the finished episodes of an interrupted session as {recovered.version.key} "
                  f"({recovered.version.id[:SHORT_ID]})")
        s = report.summary()
        print(f"collected {s['episodes']} episode(s), {s['successes']} successful, into {version.key} "
              f"({version.id[:SHORT_ID]})" + (" - interrupted, finished episodes kept" if report.interrupted else ""))
        print(f"  {s['demos_per_hour']:.0f} demos/h, operator active {s['operator_active_s']:.1f} s, "
              f"{s['frames_per_second']:.1f} frames/s, renderer {s['renderer']}")
        if s["corrective"] is not None:
            c = s["corrective"]
            rules = ", ".join(f"{count} {rule}" for rule, count in c["takeovers"].items())
            print(f"  the policy finished {c['policy_successes']} alone; the corrector took over {c['taken_over']} "
                  f"({rules or 'none'}) and finished {c['corrected_successes']} of them")
        if report.error:
            print(f"  stopped early: {report.error}")

    ctx.emit(data, human)
    return 1 if report.error else 0
