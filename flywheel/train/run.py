"""Training a recipe on store versions into the policy registry, from a fresh initialisation every time."""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import torch

from flywheel import __version__
from flywheel.errors import UsageError
from flywheel.policies.registry import WEIGHTS, PolicyRegistry, PolicyVersion
from flywheel.store.patterns import expand_patterns
from flywheel.store.refs import validate_name
from flywheel.store.store import Store
from flywheel.train.data import Episodes, check_features, load_episodes, split_episodes
from flywheel.train.loop import RunCheckpoints, run_steps
from flywheel.train.recipes import recipe as find_recipe


@dataclass(frozen=True)
class TrainSettings:
    steps: int = 200
    batch_size: int = 16
    seed: int = 0
    device: str = "cpu"
    learning_rate: float | None = None  # None: the recipe's own (1e-3 for lstm and cae, the VLA config's)
    resume: bool = False  # continue the interrupted run with these settings from its newest checkpoint
    checkpoint_every: int = 100
    tactile_encoder: str | None = None  # hand-vla, pi0-hand: a trained cae policy whose encoder makes tactile latents
    pretrained: str | None = None  # π0 recipes: the π0 weights fine-tuning starts from (None: lerobot/pi0_base)
    policy_options: tuple[tuple[str, Any], ...] = ()  # VLA recipes: config fields set over the recipe's own


DEFAULT_LEARNING_RATE = 1e-3  # lstm and cae; the VLA recipes take their config's unless --lr is given


def train(store: Store, registry: PolicyRegistry, recipe_name: str, references: Sequence[str], *, into: str,
          settings: TrainSettings = TrainSettings(), user: str = "", progress: bool = False) -> PolicyVersion:
    """Train `recipe_name` on the union of `references` (recorded in the store) and register the result."""
    from flywheel.policies.pi0_support import training_unavailable
    from flywheel.train.vla import HAND_ONLY, PI0_RECIPES, VLA_RECIPES

    validate_name(into, what="policy name")
    recipe = None if recipe_name in VLA_RECIPES or recipe_name in PI0_RECIPES else find_recipe(recipe_name)
    if recipe_name in PI0_RECIPES and (missing := training_unavailable(recipe_name)) is not None:
        raise missing
    if settings.tactile_encoder and recipe_name not in HAND_ONLY:
        raise UsageError(f"--tactile-encoder is for the hand recipes ({', '.join(HAND_ONLY)}), not {recipe_name!r}")
    if settings.pretrained and recipe_name not in PI0_RECIPES:
        raise UsageError(f"--pretrained is for the π0 recipes ({', '.join(PI0_RECIPES)}); {recipe_name!r} "
                         "always starts from a fresh initialisation")
    if settings.policy_options and recipe is not None:
        raise UsageError(f"--set configures the VLA recipes ({', '.join([*VLA_RECIPES, *PI0_RECIPES])}), "
                         f"not {recipe_name!r}")
    if settings.device != "cpu" and not torch.cuda.is_available():
        raise UsageError(f"--device {settings.device}: no CUDA device here; use --device cpu")
    references = expand_patterns(store, references, leave_out=f"{into}.data")
    if recipe is not None and len(references) > 1:  # before the union is recorded, which is then for nothing
        for reference in references:
            check_features(store.resolve(reference), recipe.features)
    version = _training_version(store, references, into=into, user=user)
    checkpoints = run_checkpoints(registry, recipe_name, version, into=into, settings=settings)
    with checkpoints.held(), _memory_named(settings):
        if recipe is None:
            policy = _train_vla(store, registry, recipe_name, version, into=into, settings=settings, user=user,
                                progress=progress, checkpoints=checkpoints)
        else:
            policy = _train_recipe(store, registry, recipe, version, into=into, settings=settings, user=user,
                                   progress=progress, checkpoints=checkpoints)
        checkpoints.clear()
    return policy


@contextmanager
def _memory_named(settings: TrainSettings) -> Iterator[None]:
    """Running out of memory as one line that names the batch size (torch says it in a traceback)."""
    try:
        yield
    except (torch.OutOfMemoryError, RuntimeError) as error:
        text = str(error)
        if not isinstance(error, torch.OutOfMemoryError) and "can't allocate memory" not in text:
            raise
        asked = re.search(r"allocate (\d+) bytes", text) or re.search(r"allocate ([\d.]+ [KMGT]iB)", text)
        amount = f" (it asked for {_amount(asked.group(1))})" if asked else ""
        raise UsageError(f"--batch-size {settings.batch_size}: out of memory on {settings.device}{amount}; "
                         "lower --batch-size") from None


def _amount(text: str) -> str:
    return f"{int(text) / 2**30:.1f} GiB" if text.isdigit() else text


def run_checkpoints(registry: PolicyRegistry, recipe_name: str, version, *, into: str,
                    settings: TrainSettings) -> RunCheckpoints:
    """Where a run of these settings on `version` keeps its checkpoints (`latest()` is None when none was cut short)."""
    identity = {
        "recipe": recipe_name, "data": version.id, "batch_size": settings.batch_size, "seed": settings.seed,
        "learning_rate": settings.learning_rate, "device": settings.device, "tactile": settings.tactile_encoder,
        **({"pretrained": settings.pretrained} if settings.pretrained else {}),
        "options": [list(option) for option in settings.policy_options]}
    return RunCheckpoints.for_run(registry.root, into=into, identity=identity, every=settings.checkpoint_every,
                                  steps=settings.steps)


def _train_recipe(store, registry, recipe, version, *, into, settings: TrainSettings, user, progress,
                  checkpoints: RunCheckpoints) -> PolicyVersion:
    optional = tuple(f for f in recipe.optional_features if f in version.summary.features)
    episodes = load_episodes(store, version, recipe.features + optional)
    train_set, validation = _split(episodes, seed=settings.seed)
    model = recipe.build(train_set, seed=settings.seed).to(settings.device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=settings.learning_rate or DEFAULT_LEARNING_RATE)
    generator = torch.Generator().manual_seed(settings.seed)

    def step():
        batch = tuple(t.to(settings.device) for t in recipe.batch(train_set, settings.batch_size, generator))
        parts = recipe.loss(model, batch)
        return parts["loss"], {k: float(v.detach()) for k, v in parts.items()}

    logs = run_steps(model=model, optimizer=optimizer, generator=generator, steps=settings.steps, step=step,
                     checkpoints=checkpoints, resume=settings.resume, progress=progress,
                     description=f"training {recipe.name}")
    validation_loss = None if validation is None else _evaluate(recipe, model, validation, settings, generator)
    return _register(registry, model, into=into, card=_card(recipe.name, recipe.config(), settings,
                                                            _losses(logs, validation_loss), version, user))


def _losses(logs: list[dict[str, float]], validation: float | dict[str, float] | None) -> dict:
    """The card's loss summary: first and last of every logged part, every tenth total, validation (the total;
    with each part as validation_<part> where the model logs parts)."""
    parts = {key: [log[key] for log in logs] for key in logs[0]}
    held = validation if isinstance(validation, dict) else {} if validation is None else {"loss": validation}
    return {"train_first": parts["loss"][0], "train_last": parts["loss"][-1], "validation": held.get("loss"),
            **{f"{key}_last": values[-1] for key, values in parts.items() if key != "loss"},
            **{f"validation_{key}": value for key, value in held.items() if key != "loss"},
            "train_every_10": parts["loss"][::10]}


def _card(recipe: str, config: dict, settings: TrainSettings, losses: dict, version, user: str, *,
          learning_rate: float | None = None) -> dict:
    return {"recipe": recipe, "config": config, "steps": settings.steps, "batch_size": settings.batch_size,
            "seed": settings.seed, "device": settings.device,
            "learning_rate": (settings.learning_rate or DEFAULT_LEARNING_RATE) if learning_rate is None else learning_rate,
            "losses": losses, "datasets": [{"ref": str(version.key), "id": version.id}],
            "options": [list(option) for option in settings.policy_options], "tactile_encoder": settings.tactile_encoder,
            "flywheel_version": __version__, "user": user, "resumed": settings.resume,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"), "init": "fresh"}


def _train_vla(store, registry, name, version, *, into, settings: TrainSettings, user, progress,
               checkpoints: RunCheckpoints) -> PolicyVersion:
    from flywheel.train.vla import TactileEncoder, train_vla

    encoder, encoder_card = None, None
    if settings.tactile_encoder:
        cae = registry.resolve(settings.tactile_encoder)
        if cae.card.get("recipe") != "cae":
            raise UsageError(f"--tactile-encoder {cae.label} is a {cae.card.get('recipe')!r} policy; give a cae one")
        encoder = TactileEncoder(cae.path / WEIGHTS, float(cae.card["config"]["scale"]))
        encoder_card = {"ref": cae.label, "datasets": cae.card["datasets"]}
    run = train_vla(store, version, name, settings=settings, progress=progress, checkpoints=checkpoints,
                    tactile_encoder=encoder)
    config = run.policy.config
    staged = registry.staging()
    try:
        run.policy.save_pretrained(staged)  # LeRobot format: config.json + model.safetensors
        run.preprocess.save_pretrained(staged)
        run.postprocess.save_pretrained(staged)
        recorded = {key: getattr(config, key) for key in CARD_SETTINGS if hasattr(config, key)}
        if recorded.get("pretrained_path") is not None:
            recorded["pretrained_path"] = str(recorded["pretrained_path"])
        card = _card(name, {"policy_type": config.type, **recorded, "tactile_encoder_policy": encoder_card}, settings,
                     _losses(run.losses, run.validation), version, user, learning_rate=run.policy.config.optimizer_lr)
        if recorded.get("pretrained_path") is not None:
            card["init"] = f"pretrained: {recorded['pretrained_path']}"
        return registry.register(into, staged, card)
    except BaseException:
        registry.discard(staged)
        raise


# the VLA config values a policy card records (each where the policy type has it)
CARD_SETTINGS = ("chunk_size", "n_action_steps", "dim", "heads", "layers", "image_size", "num_steps", "ahfe",
                 "ahfe_weight", "cameras", "action_indices", "tactile_encoder", "action_reference", "relative_scale",
                 "object_feature", "object_weight", "object_token_truth_noise", "object_first_frames",
                 "background_residual", "sample_average", "temporal_ensemble",
                 "pretrained_path", "paligemma_variant", "action_expert_variant", "freeze_vision_encoder",
                 "num_inference_steps")


def _training_version(store: Store, references: Sequence[str], *, into: str, user: str):
    if not references:
        raise UsageError("train needs --data REF (one or more)")
    if len(references) == 1:
        return store.resolve(references[0])
    from flywheel.algebra.merge import merge_versions

    # a recipe reads only some features: inputs that differ in others (one without the tactile grid) are
    # unioned on those they share, and the union's lineage names what was left out of which
    union = merge_versions(store, references, into=f"{into}.data", user=user, shared_features=True,
                           message=f"training data of policy {into}")
    return union.commit.version


def _split(episodes: Episodes, *, seed: int) -> tuple[Episodes, Episodes | None]:
    training, held = split_episodes(len(episodes), seed=seed)
    if not held:
        return episodes, None
    pick = lambda idx: Episodes({k: [v[i] for i in idx] for k, v in episodes.features.items()})  # noqa: E731
    return pick(training), pick(held)


def _evaluate(recipe, model, episodes: Episodes, settings: TrainSettings, generator) -> float:
    model.eval()
    with torch.no_grad():
        batch = tuple(t.to(settings.device) for t in recipe.batch(episodes, settings.batch_size, generator))
        return float(recipe.loss(model, batch)["loss"])


def _register(registry: PolicyRegistry, model: torch.nn.Module, *, into: str, card: dict) -> PolicyVersion:
    from safetensors.torch import save_file

    staged = registry.staging()
    try:
        save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(staged / WEIGHTS))
        return registry.register(into, staged, card)
    except BaseException:
        registry.discard(staged)
        raise
