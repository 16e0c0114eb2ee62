"""`flywheel eval POLICY`: closed-loop trials of a trained policy in the rig, with a report."""

from __future__ import annotations

import sys
from contextlib import nullcontext

from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command, checked_output
from flywheel.rig.benchmarks import EVAL_MODES


def register(subparsers, common) -> None:
    cmd = add_command(subparsers, "eval", help="run a trained policy in the rig over fixed-seed trials",
                      example="flywheel eval pi_uni@v2 --trials 30 --seed 10000 --report eval.json", common=common,
                      json_output=True)
    cmd.add_argument("policy", metavar="POLICY",
                     help="a policy version trained with uni, uni-ahfe, pi0-uni or pi0-uni-ahfe")
    cmd.add_argument("--benchmark", metavar="NAME|FILE",
                     help="a named benchmark (`flywheel benchmarks`) that fixes the settings below up to --renderer")
    cmd.add_argument("--trials", type=int, help="default 30")
    cmd.add_argument("--seed", type=int, help="trial i uses scene seed SEED + i (default 10000)")
    cmd.add_argument("--mode", choices=EVAL_MODES,
                     help="whose task and success judgement: pick-and-place (default) or grasp-and-hold")
    cmd.add_argument("--objects", metavar="seen|unseen|FILE", help="default seen")
    cmd.add_argument("--scene", choices=("random", "grid", "clutter", "corner"), help="default random")
    cmd.add_argument("--embodiment", choices=("xhand", "ryh2"), help="default xhand")
    cmd.add_argument("--occlude", action="append", metavar="CAMERA")
    cmd.add_argument("--max-seconds", type=float, help="a trial's time limit (simulated; default 20)")
    cmd.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    cmd.add_argument("--report", metavar="FILE", help="also write the JSON report to FILE")
    cmd.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where the policy runs (the rig: CPU)")
    cmd.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="options",
                     help="how the policy acts, over its config: n_action_steps, num_steps, sample_average or "
                          "temporal_ensemble (e.g. sample_average=8); repeatable")
    cmd.set_defaults(handler=run_eval)
    register_benchmarks(subparsers, common)


def run_eval(ctx: Context) -> int:
    from flywheel.episode_meta import parse_assignments
    from flywheel.rig.evaluate import EvalRequest, evaluate
    from flywheel.samples import quiet_native_stderr

    args = ctx.args
    report_path = checked_output("--report", args.report) if args.report else None  # before the trials, not after
    request = EvalRequest(policy=args.policy, policies=str(ctx.config.policies_root), renderer=args.renderer,
                          device=args.device, **_settings(args),
                          policy_options=parse_assignments(args.options, reserved=(), example="sample_average=8"))

    finished = []

    def progress(trial, stream) -> None:
        finished.append(trial)
        if not ctx.json and not ctx.quiet:
            print(f"  trial {trial.trial:3d} seed {trial.seed} {'ok  ' if trial.success else 'FAIL'} "
                  f"{trial.object:24s} {trial.reason}", file=stream, flush=True)

    try:
        # progress lines go to the real stderr, also while native output to it is silenced
        with nullcontext(sys.stderr) if getattr(args, "debug", False) else quiet_native_stderr() as stream:
            report = evaluate(request, on_trial=lambda trial: progress(trial, stream))
    except KeyboardInterrupt:  # what ran is said; a report of part of the trials would mislead a CI gate
        print(f"  stopped after {len(finished)} of {request.trials} trials, {sum(t.success for t in finished)} "
              f"succeeded; {'no report was written' if report_path else 'nothing is kept'}", file=sys.stderr)
        raise
    summary = report.summary()
    if report_path is not None:
        report.write(report_path)
    on = f"benchmark {request.benchmark}: " if request.benchmark else ""
    ctx.emit(summary, lambda: print(f"{report.policy}: {report.successes}/{len(report.trials)} trials succeeded "
                                    f"({on}{request.mode}, {request.objects} objects, seeds {request.seed}.."
                                    f"{request.seed + request.trials - 1}), {report.wall_s:.0f} s\n"
                                    f"  touched the object in {report.touched}, lifted it in {report.lifted}, "
                                    f"median closest approach {100 * report.median_closest_m:.1f} cm"))
    return 0


_FIXED = {"trials": "trials", "seed": "seed", "mode": "mode", "objects": "objects", "scene": "scene",
          "embodiment": "embodiment", "occlude": "occluded", "max_seconds": "max_seconds"}  # flag -> request field


def _settings(args) -> dict:
    from flywheel.rig.benchmarks import request_settings

    given = {_FIXED[flag]: getattr(args, flag) for flag in _FIXED if getattr(args, flag) is not None}
    if "occluded" in given:
        given["occluded"] = tuple(given["occluded"])
    return request_settings(args.benchmark, given)


def register_benchmarks(subparsers, common) -> None:
    cmd = add_command(subparsers, "benchmarks", help="the named evaluation benchmarks `flywheel eval --benchmark` runs",
                      example="flywheel benchmarks --json", common=common, json_output=True)
    cmd.set_defaults(handler=run_benchmarks)


def run_benchmarks(ctx: Context) -> int:
    from flywheel.cli.formatting import table
    from flywheel.rig.benchmarks import benchmarks

    found = benchmarks()
    rows = [(b.name, str(b.trials), f"{b.seed}..{b.seed + b.trials - 1}", b.mode, b.objects, b.scene,
             ",".join(b.occluded) or "-", b.description) for b in found]
    ctx.emit([{"name": b.name, "description": b.description, **b.settings()} for b in found],
             lambda: print(table(rows, ("NAME", "TRIALS", "SEEDS", "MODE", "OBJECTS", "SCENE", "OCCLUDED",
                                        "DESCRIPTION"))))
    return 0
