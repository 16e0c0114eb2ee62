"""VLA recipes: the plugin's π0-style policy, built and fed by LeRobot's own factory, processors and dataset."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flywheel.errors import UsageError
from flywheel.rig.features import OBJECT_POSE
from flywheel.train import HAND_ONLY
from flywheel.train.loop import run_steps
from flywheel.train.chunks import ChunkSamples, load_chunk_samples
from flywheel.train.data import check_features, split_episodes

VLA_RECIPES: dict[str, dict[str, Any]] = {
    # the arm policies predict their chunk relative to the arm's and the hand's joints (flywheel.policies.relative),
    # and where the dataset holds the rig's ground truth of the object, their cameras learn to locate it
    "uni": {"ahfe": False, "relative_arm": True, "relative_hand": True, "locate_object": True},
    "uni-ahfe": {"ahfe": True, "relative_arm": True, "relative_hand": True, "locate_object": True},
    # π_hand: the wrist camera, the hand state and tactile features; supervised on the hand's actions only
    "hand-vla": {"ahfe": False, "cameras": ["wrist"]},
}
# LeRobot's π0 with the same tactile tokens and AHFE (plugin type flywheel_pi0), fine-tuned from π0's weights
PI0_RECIPES: dict[str, dict[str, Any]] = {
    "pi0-uni": {"ahfe": False},
    "pi0-uni-ahfe": {"ahfe": True},
    "pi0-hand": {"ahfe": False, "cameras": ["wrist"]},
}
CPU_SIZE = {"chunk_size": 16, "n_action_steps": 8, "dim": 96, "heads": 4, "layers": 2, "image_size": 48}
DEFAULT_PI0_BASE = "lerobot/pi0_base"


@dataclass(frozen=True)
class VlaRun:
    policy: Any
    preprocess: Any
    postprocess: Any
    losses: list[dict[str, float]]
    validation: dict[str, float] | None  # each loss part on the held-out episodes


@dataclass(frozen=True)
class TactileEncoder:
    """A trained `cae` policy whose encoder turns raw taxel grids into latents inside a VLA."""

    weights: Path
    scale: float


def hand_action_indices(names: list[str]) -> list[int]:
    """The hand's values within an action: neither arm joints nor the free hand's pose targets."""
    from flywheel.rig.embodiment import ARM_JOINTS

    indices = [i for i, n in enumerate(names) if n not in ARM_JOINTS and not n.startswith("target_")]
    if not indices:
        raise UsageError(f"the action ({', '.join(names)}) has no hand values for a hand policy")
    return indices


def _value_names(features: dict, key: str) -> list[str]:
    """The names of a feature's values, which the recipes find the arm's and the hand's joints by."""
    from flywheel.algebra.compat import value_names

    names = value_names(features[key]) if key in features else None
    if names is None:
        raise UsageError(f"the dataset's {key!r} does not name each of its values (meta/info.json "
                         f"features.{key}.names); this recipe finds the arm's and hand's joints by name: give it "
                         "one name per value")
    return names


def arm_references(features: dict, *, hand: bool = False) -> list[int]:
    """Per action value, the state index of the same arm joint (with `hand`, also of the same hand joint), else -1.

    A grasp holds by commanding the fingers a little past where the object stops them: relative to the hand's
    joints that margin is the value predicted, rather than a small difference of two absolute predictions."""
    from flywheel.policies.relative import state_references
    from flywheel.rig.embodiment import ARM_JOINTS

    state = features.get("observation.state")
    if state is None:
        raise UsageError("the dataset has no observation.state; an arm policy predicts actions relative to it")
    names, state_names = _value_names(features, "action"), _value_names(features, "observation.state")
    references = state_references(names, state_names, relative=names if hand else ARM_JOINTS)
    if all(references[i] < 0 for i, n in enumerate(names) if n in ARM_JOINTS):
        raise UsageError(f"the action ({', '.join(names)}) has no arm joints of the state's; this recipe predicts "
                         f"the arm relative to the state and knows its joints by the names {', '.join(ARM_JOINTS)}")
    return references


def _relative_scale(samples, reference: list[int], stats: dict) -> list[float]:
    from flywheel.policies.relative import relative_scale
    from lerobot_policy_flywheel.processor_flywheel_vla import floored_stats

    state_std = np.asarray(floored_stats(stats)["observation.state"]["std"], dtype=np.float64).reshape(-1)
    frames = samples.frames.numpy()
    return relative_scale(samples.numeric["action"].numpy(), samples.numeric["observation.state"].numpy(),
                          reference=reference, state_std=state_std, chunk_starts=frames,
                          chunk_ends=samples.episode_end.numpy()[frames], chunk=samples.chunk)


def _config(config_class, name: str, settings, options: dict[str, Any]):
    """The recipe's config: the CPU size (flywheel_vla), the recipe's options, then the run's --lr and --set."""
    known = {f.name for f in dataclasses.fields(config_class) if f.init}
    unknown = sorted(key for key, _ in settings.policy_options if key not in known)
    if unknown:
        raise UsageError(f"--set {unknown[0]}: not a {_policy_type(name)} setting; known: {', '.join(sorted(known))}")
    size = CPU_SIZE if name in VLA_RECIPES else {}
    fields = {**size, **options, **dict(settings.policy_options)}
    if settings.learning_rate is not None:
        fields["optimizer_lr"] = settings.learning_rate
    try:
        return config_class(device=settings.device, push_to_hub=False, **fields)
    except (TypeError, ValueError) as invalid:
        raise UsageError(f"recipe {name!r} with {dict(settings.policy_options)}: {invalid}") from None


def check_settings(name: str, settings) -> None:
    """Refuse `settings`' --set and --lr for VLA recipe `name` as training would, without a dataset (what
    `flywheel iterate` checks before its corrective session, not after it)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    _config(PreTrainedConfig.get_choice_class(_policy_type(name)), name, settings, _static_options(name))


# config values `flywheel train --set` is used for, which a policy card's config records as they were
SETTABLE = ("chunk_size", "n_action_steps", "dim", "heads", "layers", "image_size", "num_steps", "ahfe_weight",
            "object_weight", "sample_average", "temporal_ensemble")


def options_from_config(name: str, config: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    """The --set values a VLA run was given, read back from its card's config: those of SETTABLE that differ
    from the recipe's own (for cards written before cards recorded the --set values themselves)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    if name not in VLA_RECIPES and name not in PI0_RECIPES:
        return ()
    register_third_party_plugins()
    fields = {f.name: f for f in dataclasses.fields(PreTrainedConfig.get_choice_class(_policy_type(name)))}
    own = {**{key: f.default for key, f in fields.items() if f.default is not dataclasses.MISSING},
           **(CPU_SIZE if name in VLA_RECIPES else {})}
    return tuple((key, config[key]) for key in SETTABLE
                 if key in config and key in own and config[key] != own[key])


def _policy_type(name: str) -> str:
    return "flywheel_pi0" if name in PI0_RECIPES else "flywheel_vla"


def train_vla(store, version, name: str, *, settings, progress: bool = False, checkpoints=None,
              tactile_encoder: TactileEncoder | None = None) -> VlaRun:
    """Train recipe `name` on a stored version from its base weights: a fresh initialisation, or π0's for π0 recipes.

    The policy, its processors and its normalisation statistics come from LeRobot's factory exactly as
    `lerobot-train` builds them; batches come from `ChunkSamples` (decoded-frame cache) rather than
    LeRobotDataset, which on CPU spends most of each step decoding video (benchmarks/bench_train_input.py).
    """
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    from flywheel.algebra.source import SourceVersion

    register_third_party_plugins()
    policy_type = _policy_type(name)
    if policy_type not in PreTrainedConfig.get_known_choices():
        raise UsageError("the LeRobot plugin lerobot_policy_flywheel is not installed; "
                         "pip install -e plugins/lerobot_policy_flywheel")
    seed, batch_size = settings.seed, settings.batch_size
    check_features(version, ["observation.state", "action"])  # before any recipe option reads their names
    meta = LeRobotDatasetMetadata("flywheel/train", root=store.path(version))
    options = _recipe_options(name, meta.features, pretrained=settings.pretrained, tactile_encoder=tactile_encoder)
    config = _config(PreTrainedConfig.get_choice_class(policy_type), name, settings, options)
    torch.manual_seed(seed)
    policy = _built_policy(config, meta, recipe=name, version=version, tactile_encoder=tactile_encoder)
    preprocess, postprocess = make_pre_post_processors(config, dataset_stats=meta.stats)
    training, held = split_episodes(meta.total_episodes, seed=seed)
    source = SourceVersion(store, version)
    first = getattr(config, "object_first_frames", None)
    train_set = load_chunk_samples(source, features=[*config.training_features, "action"], image_size=config.image_size,
                                   chunk=config.chunk_size, episodes=training, cache_root=store.cache,
                                   cache_id=version.id, cache_limit=store.frame_cache_limit,
                                   first_frames={config.object_feature: first} if first else None)
    if batch_size > len(train_set):  # drawn with replacement it repeats samples; at 100 000 the kernel killed it
        raise UsageError(f"--batch-size {batch_size}: more than the {len(train_set)} training samples of "
                         f"{version.key} (one per frame of its training episodes); use at most {len(train_set)}")
    _fit_to_samples(policy, config, train_set, stats=meta.stats, seed=seed)
    # the vision encoder of π0 is frozen: only what trains gets optimizer state
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=config.optimizer_lr,
                                  betas=getattr(config, "optimizer_betas", (0.9, 0.999)),
                                  weight_decay=config.optimizer_weight_decay)
    generator = torch.Generator().manual_seed(seed)

    def step():
        return policy.forward(preprocess(train_set.batch(torch.randint(len(train_set), (batch_size,),
                                                                       generator=generator))))

    losses = run_steps(model=policy, optimizer=optimizer, generator=generator, steps=settings.steps, step=step,
                       checkpoints=checkpoints, resume=settings.resume, progress=progress,
                       description=f"training {name}")
    validation = (_validation_loss(policy, preprocess, train_set.of_episodes(held), batch_size=batch_size, seed=seed)
                  if held else None)
    return VlaRun(policy, preprocess, postprocess, losses, validation)


def _built_policy(config, meta, *, recipe: str, version, tactile_encoder: TactileEncoder | None):
    """LeRobot's factory's policy for `config` on the version's features, with the pretrained tactile encoder."""
    from lerobot.policies.factory import make_policy

    try:
        policy = make_policy(config, ds_meta=meta)
    except ValueError as invalid:  # the config's own checks against the dataset's features
        raise UsageError(f"recipe {recipe!r} on {version.key}: {invalid}") from None
    if tactile_encoder is not None:
        from safetensors.torch import load_file

        from flywheel.policies.registry import loading

        with loading(tactile_encoder.weights.parent):
            policy.load_tactile_encoder(load_file(str(tactile_encoder.weights)))
    return policy


def _fit_to_samples(policy, config, train_set: ChunkSamples, *, stats, seed: int) -> None:
    """What the policy takes from its training samples before the first step: action scale, camera backgrounds."""
    if getattr(config, "action_reference", None) is not None:
        policy.set_relative_scale(_relative_scale(train_set, config.action_reference, stats))
    if getattr(config, "background_residual", False):
        backgrounds = train_set.median_images(count=BACKGROUND_FRAMES, seed=seed)
        policy.set_backgrounds(torch.stack([backgrounds[key] for key in config.used_image_keys]))


BACKGROUND_FRAMES = 1000  # frames whose per-pixel median is a camera's background: at any pixel, the arm and the
# object are in few of them
DATASET_RESOLVED = ("relative_hand", "relative_arm", "locate_object")  # recipe flags a dataset's features resolve


def _static_options(name: str) -> dict:
    """The recipe's config values that need no dataset."""
    recipe = VLA_RECIPES.get(name) or PI0_RECIPES[name]
    return {key: value for key, value in recipe.items() if key not in DATASET_RESOLVED}


def _recipe_options(name: str, features: dict, *, pretrained: str | None,
                    tactile_encoder: TactileEncoder | None) -> dict:
    """The recipe's config values, resolved against the dataset's features (action references, object, hand)."""
    recipe = VLA_RECIPES.get(name) or PI0_RECIPES[name]
    options = _static_options(name)
    if name in PI0_RECIPES:
        options["pretrained_path"] = pretrained or DEFAULT_PI0_BASE
    if recipe.get("relative_arm", False):
        options["action_reference"] = arm_references(features, hand=recipe.get("relative_hand", False))
    if recipe.get("locate_object", False) and OBJECT_POSE in features:
        options["object_feature"] = OBJECT_POSE
    if name in HAND_ONLY:
        options["action_indices"] = hand_action_indices(_value_names(features, "action"))
    if tactile_encoder is not None:
        options.update(tactile_encoder=True, tactile_scale=tactile_encoder.scale)
    return options


def _validation_loss(policy, preprocess, samples, *, batch_size: int, seed: int, batches: int = 8) -> dict[str, float]:
    """Mean of each logged loss part over held-out episodes (frames, noise and times drawn from a fixed seed)."""
    policy.eval()
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        logs = [policy.forward(preprocess(samples.batch(torch.randint(len(samples), (batch_size,), generator=generator))))[1]
                for _ in range(batches)]
    return {key: sum(log[key] for log in logs) / len(logs) for key in logs[0]}
