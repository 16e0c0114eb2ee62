"""`flywheel train RECIPE --data REF... --into NAME` and `flywheel policies list|show|path|tag|...`."""

from __future__ import annotations


from flywheel.cli.context import Context
from flywheel.cli.formatting import table
from flywheel.cli.parsing import add_command, add_group
from flywheel.cli.transfer import PREPOSITIONS, add_transfer_arguments, other_end, print_copied, summary_verb


def register(subparsers, common) -> None:
    train = add_command(subparsers, "train", help="train a policy recipe on dataset versions, from a fresh start",
                        example="flywheel train lstm --data D_lstm --into lstm_copilot --steps 500", common=common,
                        json_output=True)
    train.add_argument("recipe", metavar="RECIPE",
                       help="lstm, cae, uni, uni-ahfe, hand-vla; pi0-uni, pi0-uni-ahfe, pi0-hand (LeRobot's π0: "
                            "need lerobot[pi] and a GPU)")
    train.add_argument("--data", nargs="+", required=True, metavar="REF",
                       help="several are merged into one version; a name pattern such as 'D_day*' (quoted) stands "
                            "for every matching name")
    train.add_argument("--into", required=True, metavar="POLICY_NAME")
    train.add_argument("--steps", type=int, default=200)
    train.add_argument("--batch-size", type=int, default=16)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    train.add_argument("--resume", action="store_true",
                       help="continue the interrupted run with the same recipe, data, seed and batch size")
    train.add_argument("--tactile-encoder", metavar="CAE_POLICY",
                       help="hand-vla, pi0-hand: encode the raw taxel grids with this trained cae policy's (frozen) "
                            "encoder")
    train.add_argument("--pretrained", metavar="PATH_OR_REPO",
                       help="π0 recipes: the π0 weights fine-tuning starts from (default lerobot/pi0_base)")
    train.add_argument("--lr", type=float, metavar="RATE", help="learning rate (default: the recipe's)")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="options",
                       help="VLA recipes: a flywheel_vla config value over the recipe's, e.g. image_size=64 "
                            "(VALUE as JSON, else text); repeatable")
    train.add_argument("--checkpoint-every", type=int, default=100, metavar="STEPS",
                       help="steps between the checkpoints --resume continues from")
    train.set_defaults(handler=run_train)

    _, verbs = add_group(subparsers, "policies", help="trained policies and their cards",
                         example="flywheel policies show lstm_copilot --json", common=common)
    for name, help_text, handler in (("list", "every policy version", run_list),
                                     ("show", "one policy's card: recipe, settings, data, losses (--json: all of it, config included)",
                                      run_show),
                                     ("path", "the folder of a policy version", run_path)):
        parser = add_command(verbs, name, help=help_text, example=f"flywheel policies {name}"
                             + ("" if name == "list" else " lstm_copilot@v2"), common=common,
                             json_output=name != "path")
        if name != "list":
            parser.add_argument("reference", metavar="REF")
        else:
            parser.add_argument("names", nargs="*", metavar="NAME",
                                help="only these policies; a pattern such as 'pi_*' (quoted) for every matching name")
        parser.set_defaults(handler=handler)
    tag = add_command(verbs, "tag", help="point a tag at a policy version (`NAME@TAG` then names it; tags move, "
                      "versions never change)", example="flywheel policies tag pi_uni@v3 deployed", common=common,
                      json_output=True)
    tag.add_argument("reference", metavar="REF")
    tag.add_argument("tag", metavar="TAG")
    tag.set_defaults(handler=run_tag)
    untag = add_command(verbs, "untag", help="remove a policy's tag", example="flywheel policies untag pi_uni deployed",
                        common=common, json_output=True)
    untag.add_argument("name", metavar="NAME")
    untag.add_argument("tag", metavar="TAG")
    untag.set_defaults(handler=run_untag)
    lineage = add_command(verbs, "lineage", help="the datasets a policy was trained on and where they came from "
                          "(or, with --down, what it collected)", example="flywheel policies lineage pi_uni --down",
                          common=common, json_output=True)
    lineage.add_argument("reference", metavar="REF")
    lineage.add_argument("--down", action="store_true", help="descendants: the versions it collected, and on")
    lineage.set_defaults(handler=run_lineage)
    remove = add_command(verbs, "rm", help="remove a policy version (its number is never reused); refused while it is "
                         "tagged, and, unless --force, while a dataset was collected with it, a collection session "
                         "acts with it or an unfinished iterate turn uses it",
                         example="flywheel policies rm pi_uni@v1", common=common, json_output=True)
    remove.add_argument("reference", metavar="REF")
    remove.add_argument("--force", action="store_true", help="remove it even though lineage, a session or a turn names it")
    remove.set_defaults(handler=run_remove)
    verify = add_command(verbs, "verify", help="re-hash policy versions against the files their cards record "
                         "(non-zero exit on any change)", example="flywheel policies verify pi_uni",
                         common=common, json_output=True)
    verify.add_argument("references", metavar="REF", nargs="*",
                        help="versions to check, or name patterns such as 'pi_*' (default: all)")
    verify.set_defaults(handler=run_verify)
    for direction, preposition in PREPOSITIONS.items():
        move = add_command(verbs, direction, help=f"copy policy versions {preposition} another policies folder, unchanged",
                           example=f"flywheel policies {direction} pi_uni@v2 --{preposition} /mnt/team/policies",
                           common=common, json_output=True)
        add_transfer_arguments(move, direction, other="policies folder", setting="remote.policies",
                               refs_help="policy versions to copy, or name patterns such as 'pi_*'")
        move.add_argument("--tags", action="store_true",
                          help="set the versions' tags there too (a tag there on another version is refused)")
        move.add_argument("--dry-run", action="store_true", help="say what would be copied; write nothing")
        move.set_defaults(handler=run_transfer)


def _registry(ctx: Context):
    from flywheel.policies.registry import PolicyRegistry

    return PolicyRegistry(ctx.config.policies_root)


def run_train(ctx: Context) -> int:
    from flywheel.episode_meta import parse_assignments
    from flywheel.errors import UsageError
    from flywheel.train.run import TrainSettings, train

    args = ctx.args
    if min(args.steps, args.batch_size, args.checkpoint_every) < 1:
        raise UsageError("--steps, --batch-size and --checkpoint-every must be at least 1")
    if args.lr is not None and not args.lr > 0:
        raise UsageError(f"--lr {args.lr}: the learning rate must be positive")
    version = train(ctx.store, _registry(ctx), args.recipe, args.data, into=args.into, user=ctx.config.user,
                    settings=TrainSettings(steps=args.steps, batch_size=args.batch_size, seed=args.seed,
                                           device=args.device, resume=args.resume,
                                           checkpoint_every=args.checkpoint_every,
                                           tactile_encoder=args.tactile_encoder, learning_rate=args.lr,
                                           pretrained=args.pretrained,
                                           policy_options=parse_assignments(args.options, reserved=(),
                                                                            example="image_size=64")),
                    progress=ctx.config.progress)
    losses = version.card["losses"]
    validation = "none held out" if losses["validation"] is None else f"{losses['validation']:.4g}"
    left_out = _left_out_of_union(ctx, version.card, into=args.into)

    def human() -> None:
        print(f"trained {version.label} ({args.recipe}, {args.steps} steps): loss "
              f"{losses['train_first']:.4g} -> {losses['train_last']:.4g}, validation {validation}")
        for source, features in left_out.items():
            print(f"  the training union left out of {source}: {', '.join(features)} (not in every --data version)")

    ctx.emit({**version.card, "path": str(version.path), "left_out_features": left_out}, human)
    return 0


def _left_out_of_union(ctx: Context, card: dict, *, into: str) -> dict[str, list[str]]:
    """The features the union of several --data versions left out of each (those not in all of them)."""
    (data,) = card["datasets"]
    version = ctx.store.resolve(data["ref"])
    if version.name != f"{into}.data" or version.lineage.operation != "merge":  # one --data: the user's own
        return {}
    return dict(version.lineage.params.get("dropped_features") or {})


def run_list(ctx: Context) -> int:
    from flywheel.cli.formatting import human_bytes
    from flywheel.errors import UsageError

    registry = _registry(ctx)
    names = registry.expand(ctx.args.names)
    held = registry.versions()
    for name in names:
        if any(character in name for character in "@~"):
            raise UsageError(f"{name!r}: policies list takes names; `flywheel policies show {name}` shows one version")
        if name not in {version.name for version in held}:
            registry.resolve(name)  # raises the error for a name with no version here, not an empty list
    versions = [(version, version.bytes) for version in held if not names or version.name in names]
    rows = [(v.label, v.card["recipe"], str(v.card["steps"]), ", ".join(d["ref"] for d in v.card["datasets"]),
             human_bytes(size), ",".join(v.tags) or "-", v.card["created"]) for v, size in versions]
    ctx.emit([{**v.card, "path": str(v.path), "bytes": size, "tags": list(v.tags)} for v, size in versions],
             lambda: print(table(rows, ("POLICY", "RECIPE", "STEPS", "DATA", "SIZE", "TAGS", "CREATED")) if rows
                           else "no policies yet"))
    return 0


def run_show(ctx: Context) -> int:
    from flywheel.cli.policy_card import card_lines

    version = _registry(ctx).resolve(ctx.args.reference)
    ctx.emit({**version.card, "path": str(version.path), "tags": list(version.tags)},
             lambda: print("\n".join(card_lines(version))))
    return 0


def run_tag(ctx: Context) -> int:
    from flywheel.policies.tags import tag_policy

    version, previous = tag_policy(_registry(ctx), ctx.args.reference, ctx.args.tag)
    moved = f" (moved from {previous.label})" if previous else ""
    ctx.emit({"tag": ctx.args.tag, "version": version.label, "moved_from": previous.label if previous else None},
             lambda: print(f"tagged {version.label} as {ctx.args.tag}{moved}"))
    return 0


def run_untag(ctx: Context) -> int:
    from flywheel.policies.tags import untag_policy

    seq = untag_policy(_registry(ctx), ctx.args.name, ctx.args.tag)
    label = f"{ctx.args.name}@v{seq}"
    ctx.emit({"tag": ctx.args.tag, "version": label}, lambda: print(f"removed tag {ctx.args.tag} from {label}"))
    return 0


def run_path(ctx: Context) -> int:
    print(_registry(ctx).resolve(ctx.args.reference).path)
    return 0


def run_remove(ctx: Context) -> int:
    from flywheel.policies.remove import remove_policy

    version = remove_policy(ctx.store, _registry(ctx), ctx.args.reference, force=ctx.args.force)
    ctx.emit({"removed": version.label, "path": str(version.path)},
             lambda: print(f"removed {version.label}; the number v{version.seq} stays retired"))
    return 0


def run_verify(ctx: Context) -> int:
    from flywheel.errors import IntegrityError

    registry = _registry(ctx)
    versions = [registry.resolve(r) for r in registry.expand(ctx.args.references)] if ctx.args.references \
        else registry.versions()
    checked = [(version, registry.problems(version)) for version in versions]
    problems = [{"name": v.name, "version": v.label, "kind": kind, "path": path}
                for v, found in checked for kind, path in found or ()]
    unrecorded = [v.label for v, found in checked if found is None]
    file_damage = bool(problems)
    # a tags file belongs to a name, not to one of its versions
    problems += [{"name": name, "version": None, "kind": kind, "path": what}
                 for name in sorted({v.name for v in versions}) for kind, what in registry.tag_problems(name)]

    def human() -> None:
        for problem in problems:
            print(f"{problem['kind']:10s} {problem['version'] or problem['name']}  {problem['path']}")
        for label in unrecorded:
            print(f"{label}: its card records no files (registered before cards did); nothing to check it against")
        print(f"verified {len(checked) - len(unrecorded)} policy version(s): "
              + ("ok" if not problems else f"{len(problems)} problem(s)"))
        if file_damage:
            print("`flywheel policies pull REF --from DIR` restores a damaged version from a folder that holds it "
                  "intact (`policies push` filled)")

    ctx.emit({"ok": not problems, "versions": [v.label for v in versions], "problems": problems,
              "unrecorded": unrecorded}, human)
    if problems:
        raise IntegrityError(f"policies verify found {len(problems)} problem(s) in {registry.root}")
    return 0


def run_lineage(ctx: Context) -> int:
    from flywheel.cli.commands.maintenance import run_lineage as show_lineage

    return show_lineage(ctx, policy=True)


def run_transfer(ctx: Context) -> int:
    from flywheel.cli.formatting import human_bytes
    from flywheel.policies.transfer import open_policies, transfer_policies

    pushing = ctx.args.direction == "push"
    root = other_end(ctx.args, ctx.config.remote_policies, local=ctx.config.policies_root, other="policies folder",
                     setting="remote.policies")
    dry = ctx.args.dry_run
    here, there = _registry(ctx), open_policies(root, create=pushing, dry_run=dry)
    source, target = (here, there) if pushing else (there, here)
    report = transfer_policies(source, target, ctx.args.references, renumber=ctx.args.renumber, dry_run=dry,
                               tags=ctx.args.tags)
    data = {"direction": ctx.args.direction, "dry_run": dry, "folder": str(there.root), "copied": report.copied,
            "present": report.present, "renumbered": report.renumbered, "restored": report.restored,
            "bytes_copied": report.bytes_copied,
            "tagged": [f"{label.partition('@')[0]}@{tag} -> {label}" for label, tag in report.tagged]}

    def human() -> None:
        print_copied(report.copied, report.renumbered, dry_run=dry)
        for label in report.restored:
            print(f"{'would restore' if dry else 'restored'} {label} over its damaged or incomplete copy in "
                  f"{target.root}")
        for label, tag in report.tagged:
            print(f"{'would tag' if dry else 'tagged'} {label} as {tag}")
        verb = summary_verb(ctx.args.direction, dry_run=dry)
        done = "to copy" if dry else "copied"
        print(f"{verb} {there.root}: {len(report.copied)} version(s) {done} ({human_bytes(report.bytes_copied)}), "
              f"{len(report.present)} already there" + (" (nothing written)" if dry else ""))

    ctx.emit(data, human)
    return 0
