"""The stages of one `flywheel iterate` turn; each returns what its record keeps (plain JSON).

A stage whose result reached the store or the registry before a crash (but not the turn's record) is
adopted: a corrective session with the plan's policy, seeds and episode count; a policy version trained
with the plan's recipe and settings on the union. Merging again is idempotent by itself (the store
registers identical content once), and so is a report file that is already complete.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from flywheel.atomic_files import replace_text
from flywheel.errors import ConflictError, UsageError
from flywheel.iteration import IterationPlan, IterationRequest, IterationState, keep_error
from flywheel.policies.registry import PolicyRegistry, PolicyVersion
from flywheel.store.records import Version
from flywheel.store.store import Store

GRID = "observation.tactile.grid"


def collect_stage(store: Store, registry: PolicyRegistry, state: IterationState, request: IterationRequest,
                  progress: bool) -> dict[str, Any]:
    """D^(k): π^(k) acts in the rig, the scripted corrector takes over where it fails."""
    from flywheel.rig.journal import recover_sessions
    from flywheel.rig.session import CollectRequest, collect, stored_video_codecs
    from flywheel.samples import quiet_native_stderr

    plan = state.plan
    recover_sessions(store)  # a session this turn started and lost is registered before it is looked for
    found = _recorded_session(store, plan)
    if found is not None:
        return {"version": str(found.key), "id": found.id, "adopted": True}
    data = store.resolve(plan.training_data)
    codecs = stored_video_codecs(store, data)
    session = CollectRequest(
        mode="corrective", episodes=plan.episodes, into=plan.corrections, seed=plan.collect_seed,
        workers=request.workers, renderer=request.renderer, policies=str(registry.root), policy=plan.policy,
        takeover_after=plan.takeover_after, record_grid=GRID in data.summary.features,
        video_codec=next(iter(codecs)) if len(codecs) == 1 else None, user=request.user,
        message=f"flywheel iterate: the corrective session of {plan.policy}")
    with quiet_native_stderr():
        report = collect(store, session)
    version = report.commit.version
    corrective = report.summary()["corrective"] or {}
    return {"version": str(version.key), "id": version.id, "episodes": len(report.episodes),
            "policy_successes": corrective.get("policy_successes"), "taken_over": corrective.get("taken_over"),
            "corrected_successes": corrective.get("corrected_successes")}


def merge_stage(store: Store, registry: PolicyRegistry, state: IterationState, request: IterationRequest,
                progress: bool) -> dict[str, Any]:
    """π^(k)'s training data ∪ D^(k), recorded (episodes both hold are kept once)."""
    from flywheel.algebra.merge import merge_versions

    plan = state.plan
    session = state.done["collect"]["version"]
    kept = _kept(store, plan, session, user=request.user) if plan.keep else None
    # on the features both hold, as `flywheel train` unions its --data (a session may record more, or less)
    result = merge_versions(store, [plan.training_data, str(kept.key) if kept else session], into=plan.union,
                            user=request.user, shared_features=True,
                            message=f"flywheel iterate: the training data after {plan.policy}")
    version = result.commit.version
    return {"version": str(version.key), "id": version.id, "episodes": version.summary.episodes,
            "duplicates_skipped": len(result.skipped), "dropped_features": result.dropped,
            **({"kept": str(kept.key), "kept_episodes": kept.summary.episodes} if kept else {})}


def _kept(store: Store, plan: IterationPlan, session: str, *, user: str) -> Version:
    """The session's episodes `plan.keep` holds for, recorded as a version of `plan.kept`."""
    from flywheel.algebra.filter import filter_version

    try:
        return filter_version(store, session, where=plan.keep, into=plan.kept, user=user,
                              message=f"flywheel iterate: the corrections of {plan.policy} that join the union").version
    except UsageError as error:
        raise UsageError(f"{keep_error(error)}; the session stays as {session}: give another --keep with --restart, "
                         "and the turn goes on from it") from None


def train_stage(store: Store, registry: PolicyRegistry, state: IterationState, request: IterationRequest,
                progress: bool) -> dict[str, Any]:
    """π^(k+1): the plan's recipe and settings on the union, from a fresh start (or its interrupted run)."""
    from flywheel.train.run import TrainSettings, run_checkpoints, train

    plan = state.plan
    union = _exact(store, state.done["merge"])
    found = _trained(registry, plan, union)
    if found is not None:
        return {"policy": found.label, "adopted": True}
    settings = TrainSettings(steps=plan.steps, batch_size=plan.batch_size, seed=plan.seed,
                             learning_rate=plan.learning_rate, policy_options=plan.options,
                             tactile_encoder=plan.tactile_encoder, pretrained=plan.pretrained, device=plan.device,
                             checkpoint_every=request.checkpoint_every)
    interrupted = run_checkpoints(registry, plan.recipe, union, into=plan.name, settings=settings).latest() is not None
    settings = TrainSettings(**{**settings.__dict__, "resume": interrupted})
    trained = train(store, registry, plan.recipe, [str(union.key)], into=plan.name, settings=settings,
                    user=request.user, progress=progress)
    losses = trained.card.get("losses", {})
    return {"policy": trained.label, "resumed_run": interrupted, "validation_loss": losses.get("validation"),
            "train_loss_last": losses.get("train_last")}


def evaluate_stage(store: Store, registry: PolicyRegistry, state: IterationState, request: IterationRequest,
                   progress: bool) -> dict[str, Any]:
    """Both policies on the plan's benchmark; π^(k)'s report is reused where an earlier turn wrote it."""
    plan = state.plan
    reports = {}
    for label in (plan.policy, state.done["train"]["policy"]):
        path = _report_path(state, label)
        if not _complete_report(path):
            _evaluation(registry, plan, label, request, progress=progress).write(path)
        reports[label] = str(path)
    return {"reports": reports}


def report_stage(store: Store, registry: PolicyRegistry, state: IterationState, request: IterationRequest,
                 progress: bool) -> dict[str, Any]:
    """Every iteration of the loop so far on this benchmark, compared trial by trial (the last two decide the
    gates); Markdown and SVG beside the record."""
    from flywheel.report import compare_reports
    from flywheel.report_render import render

    paths = [*_earlier_reports(state), *(Path(p) for p in state.done["evaluate"]["reports"].values())]
    comparison = compare_reports(paths)
    stem = state.path.parent / f"report-{state.done['train']['policy'].replace('@', '-')}"
    written = {}
    for kind, suffix in (("markdown", ".md"), ("svg", ".svg")):
        target = stem.with_suffix(suffix)
        replace_text(target, render(kind, comparison))
        written[kind] = str(target)
    before, after = comparison.iterations[-2:]
    change = comparison.changes[-1]
    return {"reports": [str(p) for p in paths], **written,
            "successes": [before.successes, after.successes], "trials": len(after.outcomes),
            "gained": list(change.gained), "lost": list(change.lost), "p_value": change.p_value,
            "history": [[it.policy, it.successes] for it in comparison.iterations]}


def _earlier_reports(state: IterationState) -> list[Path]:
    """The reports of the iterations before π^(k) on the same settings, oldest first, along the turns that made them."""
    turns = {}
    for path in state.path.parent.glob("from-v*.json"):
        earlier = IterationState.read(path)
        if "evaluate" in earlier.done:
            turns[earlier.done["train"]["policy"]] = earlier
    found, label = [], state.plan.policy
    while label in turns and len(found) < len(turns):
        previous = turns[label].plan.policy
        report = _report_path(state, previous)
        if str(report) not in turns[label].done["evaluate"]["reports"].values() or not _complete_report(report):
            break
        found.insert(0, report)
        label = previous
    return found


RUNNERS = {"collect": collect_stage, "merge": merge_stage, "train": train_stage, "evaluate": evaluate_stage,
           "report": report_stage}


def _recorded_session(store: Store, plan: IterationPlan) -> Version | None:
    """A complete corrective session of this plan already in the store (made before a crash of the turn)."""
    wanted = {"mode": "corrective", "policy": plan.policy, "seed": plan.collect_seed, "episodes": plan.episodes,
              "takeover_after": plan.takeover_after}
    for version in reversed(store.catalog.versions(plan.corrections)):
        params = version.lineage.params
        if version.lineage.operation == "collect" and all(params.get(k) == v for k, v in wanted.items()):
            return version
    return None


def _trained(registry: PolicyRegistry, plan: IterationPlan, union: Version) -> PolicyVersion | None:
    """A policy version trained with this plan on `union` (registered before a crash of the turn)."""
    for version in reversed(registry.versions(plan.name)):
        card = version.card
        if ([d.get("id") for d in card.get("datasets", [])] == [union.id] and card.get("recipe") == plan.recipe
                and (card.get("steps"), card.get("batch_size"), card.get("seed")) == (plan.steps, plan.batch_size, plan.seed)
                and [tuple(o) for o in card.get("options", [])] == list(plan.options)):
            return version
    return None


def _exact(store: Store, recorded: dict[str, Any]) -> Version:
    version = store.resolve(recorded["version"])
    if version.id != recorded["id"]:
        raise ConflictError(f"{recorded['version']} is no longer the version this turn made ({recorded['id'][:12]}); "
                            "it was removed and its number reused — start the turn over with --restart")
    return version


def _report_path(state: IterationState, label: str) -> Path:
    return state.path.parent / f"eval-{label.replace('@', '-')}-{_eval_key(state.plan)}.json"


def _eval_key(plan: IterationPlan) -> str:
    """Names a report by what decides its trials: the benchmark's settings and how the policy acts."""
    from flywheel.rig.benchmarks import request_settings

    settings = {**request_settings(plan.benchmark, {}), "options": [list(o) for o in plan.eval_options]}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]


def _evaluation(registry: PolicyRegistry, plan: IterationPlan, label: str, request: IterationRequest, *,
                progress: bool):
    from flywheel.rig.benchmarks import request_settings
    from flywheel.rig.evaluate import EvalRequest, evaluate
    from flywheel.samples import quiet_native_stderr

    evaluation = EvalRequest(policy=label, policies=str(registry.root), renderer=request.renderer, device=plan.device,
                             policy_options=plan.eval_options, **request_settings(plan.benchmark, {}))
    with quiet_native_stderr() as stream:
        def trial_line(trial) -> None:
            if progress:
                print(f"  {label} trial {trial.trial:3d} seed {trial.seed} {'ok  ' if trial.success else 'FAIL'} "
                      f"{trial.reason}", file=stream, flush=True)

        return evaluate(evaluation, on_trial=trial_line)


def _complete_report(path: Path) -> bool:
    try:
        return bool(json.loads(path.read_text(encoding="utf-8")).get("results"))
    except (OSError, ValueError):
        return False

