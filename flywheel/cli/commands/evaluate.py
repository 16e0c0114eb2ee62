"""`flywheel eval POLICY`: closed-loop trials of a trained policy in the rig, with a report."""

from __future__ import annotations

import sys
from contextlib import nullcontext
from pathlib import Path

from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command


def register(subparsers, common) -> None:
    cmd = add_command(subparsers, "eval", help="run a trained policy in the rig over fixed-seed trials",
                      example="flywheel eval pi_uni@v2 --trials 30 --seed 10000 --report eval.json", common=common,
                      json_output=True)
    cmd.add_argument("policy", metavar="POLICY",
                     help="a policy version trained with uni, uni-ahfe, pi0-uni or pi0-uni-ahfe")
    cmd.add_argument("--trials", type=int, default=30)
    cmd.add_argument("--seed", type=int, default=10_000, help="trial i uses scene seed SEED + i")
    cmd.add_argument("--mode", default="shared-autonomy", choices=("shared-autonomy", "teleop", "force-control"),
                     help="whose task and success judgement: pick-and-place (default) or grasp-and-hold")
    cmd.add_argument("--objects", default="seen", metavar="seen|unseen|FILE")
    cmd.add_argument("--scene", default="random", choices=("random", "grid", "clutter", "corner"))
    cmd.add_argument("--embodiment", default="xhand", choices=("xhand", "ryh2"))
    cmd.add_argument("--occlude", action="append", default=[], metavar="CAMERA")
    cmd.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    cmd.add_argument("--max-seconds", type=float, default=20.0, help="a trial's time limit (simulated)")
    cmd.add_argument("--report", metavar="FILE", help="also write the JSON report to FILE")
    cmd.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where the policy runs (the rig: CPU)")
    cmd.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="options",
                     help="how the policy acts, over its config: n_action_steps, num_steps, sample_average or "
                          "temporal_ensemble (e.g. sample_average=8); repeatable")
    cmd.set_defaults(handler=run_eval)


def run_eval(ctx: Context) -> int:
    from flywheel.episode_meta import parse_assignment
    from flywheel.rig.evaluate import EvalRequest, evaluate
    from flywheel.samples import quiet_native_stderr

    args = ctx.args
    request = EvalRequest(policy=args.policy, policies=str(ctx.config.policies_root), trials=args.trials,
                          seed=args.seed, mode=args.mode, objects=args.objects, scene=args.scene,
                          embodiment=args.embodiment, renderer=args.renderer, occluded=tuple(args.occlude),
                          max_seconds=args.max_seconds, device=args.device,
                          policy_options=tuple(parse_assignment(option, reserved=(), example="sample_average=8")
                                               for option in args.options))

    def progress(trial, stream) -> None:
        if not ctx.json and not ctx.quiet:
            print(f"  trial {trial.trial:3d} seed {trial.seed} {'ok  ' if trial.success else 'FAIL'} "
                  f"{trial.object:24s} {trial.reason}", file=stream, flush=True)

    # progress lines go to the real stderr, also while native output to it is silenced
    with nullcontext(sys.stderr) if getattr(args, "debug", False) else quiet_native_stderr() as stream:
        report = evaluate(request, on_trial=lambda trial: progress(trial, stream))
    summary = report.summary()
    if args.report:
        report.write(Path(args.report))
    ctx.emit(summary, lambda: print(f"{report.policy}: {report.successes}/{len(report.trials)} trials succeeded "
                                    f"({args.mode}, {args.objects} objects, seeds {args.seed}.."
                                    f"{args.seed + args.trials - 1}), {report.wall_s:.0f} s\n"
                                    f"  touched the object in {report.touched}, lifted it in {report.lifted}, "
                                    f"median closest approach {100 * report.median_closest_m:.1f} cm"))
    return 0
