"""`flywheel iterate POLICY`: one turn of the flywheel, π^(k) → π^(k+1) (DESIGN.md §1.7), resumable.

    collect   a corrective session: π^(k) acts, the corrector takes over where it fails (D^(k))
    merge     π^(k)'s exact training data ∪ D^(k) (with --keep, the session's episodes it keeps), recorded as a
              version (so every turn accumulates)
    train     π^(k)'s recipe and settings on that union, from a fresh start, into π^(k+1)
    evaluate  π^(k) (unless an earlier turn already did, on the same benchmark) and π^(k+1)
    report    the two compared trial by trial, with the CI gates of `flywheel report`

The turn's plan and each finished stage are written to `<policies>/.iterations/<name>/from-v<k>.json`
after every stage. Running the same command again after an interruption finishes the turn: finished
stages are skipped, a stage whose result reached the store before the crash is adopted rather than
redone, and an interrupted training run continues from its newest checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from flywheel.atomic_files import replace_text
from flywheel.errors import ConflictError, NotFoundError, UsageError
from flywheel.locks import held_exclusively
from flywheel.policies.registry import PolicyRegistry, PolicyVersion
from flywheel.store.staging import crashpoint
from flywheel.store.store import Store

STAGES = ("collect", "merge", "train", "evaluate", "report")
STATE_FOLDER = ".iterations"
LOCK = "lock"  # in a policy's turn folder: one turn of a policy at a time, a second is refused
DEFAULT_BENCHMARK, DEFAULT_EPISODES = "pick-place-seen", 30
ARM_RECIPES = ("uni", "uni-ahfe", "pi0-uni", "pi0-uni-ahfe")  # the policies a corrective session runs
FIRST_COLLECT_SEED = 50_000  # far from the shipped benchmarks' seeds (9000, 10000, 30000 and up)
Log = Callable[[str], None]


@dataclass(frozen=True)
class IterationPlan:
    """Everything that decides what a turn produces; a recorded turn is resumed only with the same plan."""

    policy: str
    recipe: str
    training_data: str
    training_data_id: str
    corrections: str
    union: str
    episodes: int
    collect_seed: int
    takeover_after: float
    benchmark: str
    steps: int
    batch_size: int
    seed: int
    learning_rate: float | None
    options: tuple[tuple[str, Any], ...] = ()
    tactile_encoder: str | None = None
    pretrained: str | None = None
    device: str = "cpu"
    eval_options: tuple[tuple[str, Any], ...] = ()
    keep: str | None = None  # an episode expression: the session's episodes that join the union (None: all)

    @property
    def name(self) -> str:
        return self.policy.partition("@")[0]

    @property
    def kept(self) -> str:
        """The dataset the session's kept episodes are recorded as (with `keep`)."""
        return f"{self.corrections}_kept"

    def to_json(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "options": [list(o) for o in self.options],
                "eval_options": [list(o) for o in self.eval_options]}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> IterationPlan:
        return cls(**{**data, "options": tuple(tuple(o) for o in data["options"]),
                      "eval_options": tuple(tuple(o) for o in data["eval_options"])})


@dataclass(frozen=True)
class IterationRequest:
    """What the command line asks for; None takes π^(k)'s card (training) or the defaults."""

    policy: str
    benchmark: str | None = None  # default pick-place-seen
    episodes: int | None = None  # default 30
    collect_seed: int | None = None
    takeover_after: float | None = None
    corrections: str | None = None  # default D_<policy name>_corr
    union: str | None = None  # default D_<policy name>
    steps: int | None = None
    batch_size: int | None = None
    seed: int | None = None
    learning_rate: float | None = None
    options: tuple[tuple[str, Any], ...] | None = None
    eval_options: tuple[tuple[str, Any], ...] | None = None
    keep: str | None = None  # e.g. "success == true": only those session episodes join the union
    keep_all: bool = False  # every session episode joins the union, whatever `keep` the turn before had
    device: str | None = None  # default: where π^(k) was trained
    workers: int = 1
    checkpoint_every: int = 100  # training steps between the checkpoints an interrupted turn resumes from
    renderer: str = "auto"
    restart: bool = False
    user: str = ""


@dataclass
class IterationState:
    """A turn on disk: its plan, and per finished stage what it produced."""

    path: Path
    plan: IterationPlan
    done: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return all(stage in self.done for stage in STAGES)

    def record(self, stage: str, result: Any) -> None:
        self.done[stage] = result
        self.save()

    def save(self) -> None:
        replace_text(self.path, json.dumps({"plan": self.plan.to_json(), "done": self.done}, indent=2) + "\n")

    @classmethod
    def read(cls, path: Path) -> IterationState:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            return cls(path, IterationPlan.from_json(data["plan"]), dict(data["done"]))
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ConflictError(f"{path}: not a readable iteration record ({error}); remove it to start the turn "
                                "over (the versions it made stay in the store)") from None


@dataclass(frozen=True)
class IterationResult:
    plan: IterationPlan
    state_path: Path
    done: dict[str, Any]
    resumed: tuple[str, ...]  # stages already finished before this call

    def to_json(self) -> dict[str, Any]:
        return {"plan": self.plan.to_json(), "state": str(self.state_path), **self.done,
                "already_done": list(self.resumed)}


def unfinished_turns(policies_root: Path, name: str = "*", *,
                     unreadable: list[tuple[Path, str]] | None = None) -> list[IterationState]:
    """The turn records (of policy `name`, or of every policy) that still have stages to run; records that
    cannot be read (and so cannot be resumed) are left out, or listed with why in `unreadable`."""
    turns = []
    for record in sorted((Path(policies_root) / STATE_FOLDER).glob(f"{name}/from-v*.json")):
        try:
            turn = IterationState.read(record)
        except ConflictError as error:
            if unreadable is not None:
                unreadable.append((record, str(error)))
            continue
        if not turn.finished:
            turns.append(turn)
    return turns


def iteration_folder(registry: PolicyRegistry, name: str) -> Path:
    return registry.root / STATE_FOLDER / name


def plan_iteration(store: Store, registry: PolicyRegistry, request: IterationRequest) -> IterationPlan:
    """The turn from `request.policy`: its card's recipe, training data and settings, with the request's over them."""
    from flywheel.rig.benchmarks import load_benchmark

    current = registry.resolve(request.policy)
    card = current.card
    datasets = card.get("datasets") or []
    if len(datasets) != 1 or "recipe" not in card:
        raise UsageError(f"{current.label}: its card names no single training version; iterate a policy trained "
                         "with `flywheel train`")
    data = datasets[0]
    try:
        held = store.resolve(data["ref"])
    except NotFoundError:
        held = None
    if held is None or held.id != data["id"]:
        raise NotFoundError(f"{current.label} was trained on {data['ref']} ({data['id'][:12]}), which this store does "
                            f"not hold; `flywheel datasets pull {data['ref']} --from DIR` brings it")
    if card["recipe"] not in ARM_RECIPES:
        raise UsageError(f"{current.label} is a {card['recipe']!r} policy; a turn runs an arm-hand policy "
                         f"({', '.join(ARM_RECIPES)}) in corrective sessions (copilots are collected with --copilot)")
    if card["recipe"].startswith("pi0"):
        from flywheel.policies.pi0_support import running_unavailable

        if (missing := running_unavailable(current.label, card["recipe"])) is not None:
            raise missing  # its corrective session runs it, and π^(k+1) is π0 fine-tuned: refused before either
    _check_numbers(request)
    request = _with_previous_turn(request, registry, current)
    if request.keep is not None:
        from flywheel.algebra.expr import parse

        try:
            parse(request.keep)  # its fields are checked against the session's, once it is recorded
        except UsageError as error:
            raise keep_error(error) from None
    benchmark = benchmark_reference(request.benchmark or DEFAULT_BENCHMARK)
    load_benchmark(benchmark)  # refused now, not after collecting and training
    episodes = DEFAULT_EPISODES if request.episodes is None else request.episodes
    if episodes < 1:
        raise UsageError(f"--episodes {episodes}: a corrective session needs at least one episode")
    options = request.options if request.options is not None else _card_options(card)
    takeover_after = request.takeover_after if request.takeover_after is not None else _default_takeover()
    _check_settings(current, card, options=options, request=request, takeover_after=takeover_after)
    return IterationPlan(
        policy=current.label, recipe=card["recipe"], training_data=data["ref"], training_data_id=data["id"],
        corrections=request.corrections or f"D_{current.name}_corr", union=request.union or f"D_{current.name}",
        episodes=episodes,
        collect_seed=request.collect_seed if request.collect_seed is not None else FIRST_COLLECT_SEED
        + 1000 * (current.seq - 1),
        takeover_after=takeover_after, benchmark=benchmark,
        steps=int(card["steps"]) if request.steps is None else request.steps,
        batch_size=int(card["batch_size"]) if request.batch_size is None else request.batch_size,
        seed=request.seed if request.seed is not None else int(card["seed"]),
        learning_rate=card.get("learning_rate") if request.learning_rate is None else request.learning_rate,
        options=tuple(options),
        tactile_encoder=card.get("tactile_encoder"), pretrained=_pretrained(card),
        device=request.device or card.get("device", "cpu"),
        eval_options=tuple(request.eval_options or ()), keep=request.keep)


def _check_settings(current: PolicyVersion, card: dict[str, Any], *, options, request: IterationRequest,
                    takeover_after: float) -> None:
    """The corrective session's, the training's and the evaluations' settings, refused before the turn starts."""
    from flywheel.rig.policy_driver import check_inference_settings
    from flywheel.rig.takeover import check_budget
    from flywheel.train.run import TrainSettings
    from flywheel.train.vla import VLA_RECIPES, check_settings

    check_budget(takeover_after)
    if card["recipe"] in VLA_RECIPES:
        check_settings(card["recipe"], TrainSettings(policy_options=tuple(options), learning_rate=request.learning_rate))
        check_inference_settings(current, dict(request.eval_options or ()), flag="--eval-set")


def iterate(store: Store, registry: PolicyRegistry, request: IterationRequest, *, log: Log = lambda _: None,
            progress: bool = False) -> IterationResult:
    """Run (or finish) one turn from `request.policy`; every stage's result is recorded as it completes."""
    from flywheel.iteration_stages import RUNNERS

    folder = iteration_folder(registry, registry.resolve(request.policy).name)
    folder.mkdir(parents=True, exist_ok=True)
    with held_exclusively(folder / LOCK, busy=f"another `flywheel iterate` is turning {folder.name} (it holds "
                          f"{folder / LOCK}); wait for it to finish"):
        state = _state(store, registry, request, folder)
        resumed = tuple(stage for stage in STAGES if stage in state.done)
        for stage in STAGES:
            if stage not in state.done:
                log(f"{stage}: {describe_stage(stage, state.plan)}")
                result = RUNNERS[stage](store, registry, state, request, progress)
                crashpoint(f"iterate-{stage}-done")  # the crash tests' kill -9: done, but not yet recorded
                state.record(stage, result)
        return IterationResult(state.plan, state.path, dict(state.done), resumed)


def preview(store: Store, registry: PolicyRegistry, request: IterationRequest) -> IterationResult:
    """What `iterate` would run (`--dry-run`): the plan, and the stages a recorded turn has done; writes nothing."""
    folder = iteration_folder(registry, registry.resolve(request.policy).name)
    state = _state(store, registry, request, folder, write=False)
    return IterationResult(state.plan, state.path, dict(state.done), tuple(s for s in STAGES if s in state.done))


def gates(result: IterationResult, *, fail_below: float | None, fail_on_regression: bool) -> None:
    """`flywheel report`'s CI gates on the turn's comparison (GateFailed names the one not passed)."""
    from flywheel.report import check_gates, compare_reports

    reports = result.done["report"]["reports"]
    check_gates(compare_reports([Path(p) for p in reports]), fail_below=fail_below,
                fail_on_regression=fail_on_regression)


def _state(store: Store, registry: PolicyRegistry, request: IterationRequest, folder: Path, *,
           write: bool = True) -> IterationState:
    """The turn to run: this policy's unfinished recorded one (finished first), else a new one from the request.
    Without `write`, what it would be: nothing dropped, nothing recorded."""
    pinned = registry.resolve(request.policy).label if any(mark in request.policy for mark in "@~") else None
    unfinished = [s for s in map(IterationState.read, sorted(folder.glob("from-v*.json"))) if not s.finished]
    for recorded in unfinished:
        if request.restart:
            if write:
                recorded.path.unlink()
        elif pinned is not None and pinned != recorded.plan.policy:
            raise ConflictError(f"the turn from {recorded.plan.policy} is unfinished ({recorded.path}); finish it with "
                                f"`flywheel iterate {recorded.plan.policy}`, or add --restart to drop it")
        else:
            _check_same(_explicit(request), recorded)
            return recorded
    plan = plan_iteration(store, registry, request)
    path = folder / f"from-v{plan.policy.rpartition('@v')[2]}.json"
    if path.exists() and not request.restart:
        state = IterationState.read(path)
        _check_same(_explicit(request), state)
        return state
    state = IterationState(path, plan)
    if write:
        state.save()  # from now on an interruption leaves a turn to finish
    return state


# request fields that are plan fields of the same name; None (not given) agrees with any recorded value
_PLANNED = ("benchmark", "episodes", "collect_seed", "takeover_after", "corrections", "union", "steps", "batch_size",
            "seed", "learning_rate", "options", "eval_options", "device", "keep")


def _check_numbers(request: IterationRequest) -> None:
    """Refuse training numbers no run could use, and --keep beside --no-keep."""
    for flag, value in (("--steps", request.steps), ("--batch-size", request.batch_size),
                        ("--checkpoint-every", request.checkpoint_every)):
        if value is not None and value < 1:
            raise UsageError(f"{flag} {value}: must be at least 1")
    if request.learning_rate is not None and not request.learning_rate > 0:
        raise UsageError(f"--lr {request.learning_rate}: the learning rate must be positive")
    if request.keep_all and request.keep is not None:
        raise UsageError(f"--keep {request.keep!r} and --no-keep: give one of them")


def benchmark_reference(text: str) -> str:
    """A benchmark as a plan records it: a name, or a spec file's absolute path (a turn may resume elsewhere)."""
    return str(Path(text).resolve()) if text.endswith(".toml") else text


def _explicit(request: IterationRequest) -> dict[str, Any]:
    given = {key: getattr(request, key) for key in _PLANNED if getattr(request, key) is not None}
    if request.keep_all:
        given["keep"] = None
    if "benchmark" in given:
        given["benchmark"] = benchmark_reference(given["benchmark"])
    return {key: [list(o) for o in value] if key.endswith("options") else value for key, value in given.items()}


def _check_same(asked: dict[str, Any], recorded: IterationState) -> None:
    planned = recorded.plan.to_json()
    for key, value in asked.items():
        if planned[key] != value:
            then = ("it is done; add --restart to run it again with these" if recorded.finished else
                    "run it with its settings (or none) to finish it, or add --restart to start it over")
            raise ConflictError(f"the turn from {recorded.plan.policy} recorded in {recorded.path} has {key} = "
                                f"{planned[key]!r}, not {value!r}; {then} (the versions it made stay in the store)")


def keep_error(error: UsageError) -> UsageError:
    """An episode expression's error, named as the flag that gave it (its example too)."""
    text = str(error)
    if not text.startswith("--where"):
        return error
    return UsageError(("--keep" + text[len("--where"):]).replace('; e.g. --where "', '; e.g. --keep "'))


def describe_stage(stage: str, plan: IterationPlan) -> str:
    return {"collect": f"{plan.episodes} corrective episode{'s' if plan.episodes != 1 else ''} with {plan.policy} into {plan.corrections} "
                       f"(seeds {plan.collect_seed}..{plan.collect_seed + plan.episodes - 1})",
            "merge": f"{plan.training_data} ∪ the session"
                     + (f" where {plan.keep} (as {plan.kept})" if plan.keep else "") + f" into {plan.union}",
            "train": f"{plan.recipe}, {plan.steps} steps, batch {plan.batch_size}, seed {plan.seed}, from a fresh start",
            "evaluate": f"benchmark {plan.benchmark}",
            "report": "the two iterations, trial by trial"}[stage]


# what a turn takes from the turn that made its policy, where the request leaves it open: so `flywheel iterate
# NAME`, run again and again, keeps the session, the dataset names and the benchmark of the first turn
INHERITED = ("benchmark", "episodes", "takeover_after", "corrections", "union", "eval_options", "keep")


def _with_previous_turn(request: IterationRequest, registry: PolicyRegistry, current: PolicyVersion) -> IterationRequest:
    folder = iteration_folder(registry, current.name)
    for path in sorted(folder.glob("from-v*.json")) if folder.is_dir() else ():
        earlier = IterationState.read(path)
        if earlier.done.get("train", {}).get("policy") == current.label:
            recorded = dataclasses.asdict(earlier.plan)
            taken = [key for key in INHERITED if getattr(request, key) is None
                     and not (key == "keep" and request.keep_all)]
            return dataclasses.replace(request, **{key: recorded[key] for key in taken})
    return request


def _card_options(card: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    """The --set values π^(k) was trained with: recorded on its card, or read back from its config (older cards)."""
    if "options" in card:
        return tuple(tuple(option) for option in card["options"])
    from flywheel.train.vla import options_from_config

    return options_from_config(card["recipe"], card.get("config") or {})


def _pretrained(card: dict[str, Any]) -> str | None:
    """The π0 weights a π0 recipe's run started from (the others start fresh and record none)."""
    path = (card.get("config") or {}).get("pretrained_path")
    return str(path) if path is not None and str(card["recipe"]).startswith("pi0") else None


def _default_takeover() -> float:
    from flywheel.rig.modes import DEFAULT_TAKEOVER_S

    return DEFAULT_TAKEOVER_S
