"""`flywheel iterate POLICY`: one turn of the flywheel (collect corrections, merge, retrain, evaluate, report)."""

from __future__ import annotations

from pathlib import Path

from flywheel.cli.context import Context
from flywheel.cli.parsing import add_command


def register(subparsers, common) -> None:
    cmd = add_command(subparsers, "iterate", help="one turn of the flywheel: corrective session, union, retraining "
                      "from a fresh start, evaluation of both iterations, report (resumable)",
                      example="flywheel iterate pi_uni --benchmark pick-place-seen --episodes 30 --fail-on-regression",
                      common=common, json_output=True)
    cmd.add_argument("policy", metavar="POLICY", help="π^(k): a policy version (default: the name's latest, or the "
                     "name's unfinished turn)")
    cmd.add_argument("--benchmark", metavar="NAME|FILE", help="what both iterations are evaluated on "
                     "(default pick-place-seen)")
    cmd.add_argument("--episodes", type=int, help="corrective episodes to collect (default 30)")
    cmd.add_argument("--collect-seed", type=int, metavar="SEED",
                     help="first scene seed of the session (default 50000 + 1000 (k - 1), so turns see new scenes)")
    cmd.add_argument("--takeover-after", type=float, metavar="SECONDS", help="the policy's time alone (default 20)")
    cmd.add_argument("--corrections", metavar="NAME", help="dataset the session records into (default D_<policy>_corr)")
    cmd.add_argument("--into", metavar="NAME", dest="union", help="dataset the union is recorded as (default D_<policy>)")
    kept = cmd.add_mutually_exclusive_group()
    kept.add_argument("--keep", metavar="EXPR",
                      help="only the session's episodes EXPR holds for join the union, e.g. \"success == true\" "
                           "(as `flywheel filter --where`; recorded as <corrections>_kept; default: the turn "
                           "before's, else all)")
    kept.add_argument("--no-keep", action="store_true", dest="keep_all",
                      help="every session episode joins the union, where the turn before had --keep")
    cmd.add_argument("--steps", type=int, help="training steps (default: π^(k)'s)")
    cmd.add_argument("--batch-size", type=int, help="default: π^(k)'s")
    cmd.add_argument("--seed", type=int, help="training seed (default: π^(k)'s)")
    cmd.add_argument("--lr", type=float, metavar="RATE", help="learning rate (default: π^(k)'s)")
    cmd.add_argument("--set", action="append", metavar="KEY=VALUE", dest="options",
                     help="VLA config values for training (default: π^(k)'s --set values); repeatable")
    cmd.add_argument("--eval-set", action="append", metavar="KEY=VALUE", dest="eval_options",
                     help="how both policies act in evaluation, e.g. sample_average=8; repeatable")
    cmd.add_argument("--device", choices=("cpu", "cuda"), help="where training and the policies run (default: π^(k)'s)")
    cmd.add_argument("--workers", type=int, default=1, help="rig processes for the session")
    cmd.add_argument("--checkpoint-every", type=int, default=100, metavar="STEPS",
                     help="training steps between the checkpoints an interrupted turn resumes from")
    cmd.add_argument("--renderer", default="auto", choices=("auto", "egl", "tiny"))
    cmd.add_argument("--restart", action="store_true", help="drop the unfinished turn's record and plan it anew")
    cmd.add_argument("--dry-run", action="store_true",
                     help="print the plan (every default resolved) and what a recorded turn has done; run nothing")
    cmd.add_argument("--fail-below", type=float, metavar="RATE", help="exit 8 when π^(k+1)'s success rate is below RATE")
    cmd.add_argument("--fail-on-regression", action="store_true",
                     help="exit 8 when π^(k+1) lost significantly more trials than it gained (McNemar p < 0.05)")
    cmd.set_defaults(handler=run_iterate)


def run_iterate(ctx: Context) -> int:
    from flywheel.episode_meta import parse_assignments
    from flywheel.iteration import IterationRequest, gates, iterate, preview
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.report import checked_threshold

    args = ctx.args
    checked_threshold(args.fail_below)

    def assignments(given: list[str] | None, example: str):
        return None if given is None else parse_assignments(given, reserved=(), example=example)

    request = IterationRequest(
        policy=args.policy, benchmark=args.benchmark, episodes=args.episodes, collect_seed=args.collect_seed,
        takeover_after=args.takeover_after, corrections=args.corrections, union=args.union, steps=args.steps,
        batch_size=args.batch_size, seed=args.seed, learning_rate=args.lr,
        options=assignments(args.options, "image_size=64"), eval_options=assignments(args.eval_options, "sample_average=8"),
        keep=args.keep, keep_all=args.keep_all, device=args.device, workers=args.workers, checkpoint_every=args.checkpoint_every, renderer=args.renderer, restart=args.restart, user=ctx.config.user)
    registry = PolicyRegistry(ctx.config.policies_root)
    if args.dry_run:
        planned = preview(ctx.store, registry, request)
        ctx.emit({**planned.to_json(), "dry_run": True}, lambda: _print_plan(planned))
        return 0
    result = iterate(ctx.store, registry, request, log=ctx.say, progress=ctx.config.progress and not ctx.json)
    ctx.emit(result.to_json(), lambda: _print_turn(result))
    gates(result, fail_below=args.fail_below, fail_on_regression=args.fail_on_regression)
    return 0


def _print_plan(planned) -> None:
    from flywheel.iteration import STAGES, describe_stage

    plan = planned.plan
    print(f"the turn from {plan.policy} ({planned.state_path}{', recorded' if planned.resumed else ''}):")
    for stage in STAGES:
        state = "done" if stage in planned.done else "to run"
        print(f"  {stage:<9} {state:<7} {describe_stage(stage, plan)}")
    options = " ".join(f"{key}={value}" for key, value in plan.options) or "none"
    print(f"  training --set: {options}; learning rate {plan.learning_rate}; device {plan.device}")


def _print_turn(result) -> None:
    done, plan = result.done, result.plan
    session = done["collect"]
    taken = "" if session.get("adopted") else (f": the policy alone succeeded in {session['policy_successes']}, "
                                                f"{session['taken_over']} taken over")
    earlier = (" (recorded earlier: nothing ran)" if len(result.resumed) == len(done) else
               f" (finished an interrupted turn: {', '.join(result.resumed)} done before)" if result.resumed else "")
    print(f"{plan.policy} -> {done['train']['policy']}{earlier}")
    print(f"  corrections  {session['version']}{taken}")
    if "kept" in done["merge"]:
        print(f"  kept         {done['merge']['kept']} ({done['merge']['kept_episodes']} episodes where {plan.keep})")
    print(f"  trained on   {done['merge']['version']} ({done['merge']['episodes']} episodes)")
    report = done["report"]
    before, after = report["successes"]
    print(f"  {Path(plan.benchmark).stem}: {before}/{report['trials']} -> {after}/{report['trials']}, "
          f"+{len(report['gained'])} / -{len(report['lost'])} trials (McNemar p = {report['p_value']:.2f})")
    if len(report.get("history", [])) > 2:
        print("  the loop     " + " -> ".join(f"{policy} {successes}/{report['trials']}"
                                            for policy, successes in report["history"]))
    print(f"  report       {report['markdown']}, {report['svg']}")
    print(f"  record       {result.state_path}")
