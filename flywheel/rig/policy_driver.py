"""Trained end-to-end policies driving the rig's arm and hand: one backend per policy type, found by its card."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from flywheel.errors import UsageError
from flywheel.train import HAND_ONLY


class PolicyDriver(Protocol):
    """Maps a recorded-frame observation to the next action (arm joint targets, then hand actuated targets)."""

    label: str
    cameras: tuple[str, ...]  # the rig cameras it reads, e.g. ("left", "right", "wrist")
    resolution: int  # the image size its training data was recorded at
    instruction: str
    inputs: list[str]  # the recorded-frame features it reads

    def reset(self, seed: int) -> None:
        """A new trial; a policy that samples (flow matching) draws its noise from `seed`."""

    def act(self, frame: dict[str, Any]) -> np.ndarray: ...


class LeRobotPolicyDriver:
    """A LeRobot-format policy folder (config.json, model.safetensors, processor files) run in the rig."""

    def __init__(self, path: Path, *, label: str, instruction: str, options: dict[str, Any] | None = None,
                 device: str = "cpu") -> None:
        import torch
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors
        from lerobot.utils.import_utils import register_third_party_plugins

        from flywheel.policies.config_file import CONFIG, read_policy_config
        from flywheel.policies.registry import loading

        register_third_party_plugins()
        torch.set_num_threads(1)  # beside the simulation: more threads only contend (and spin) for the cores
        config = with_inference_settings(read_policy_config(Path(path) / CONFIG), options or {}, label=label)
        if device != "cpu" and not torch.cuda.is_available():
            raise UsageError(f"--device {device}: no CUDA device here; use --device cpu")
        config.device = device
        # LeRobot prints "Loading weights..." (breaks --json)
        with loading(path), contextlib.redirect_stdout(io.StringIO()):
            self.policy = get_policy_class(config.type).from_pretrained(path, config=config)
        self.policy.eval()
        # observations reach the policy's device in its preprocessor; actions come back to the CPU in the
        # postprocessor (the normaliser moves its statistics to wherever its input is)
        self.preprocess, self.postprocess = make_pre_post_processors(
            config, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": device}})
        self.label, self.instruction = label, instruction
        images = sorted(config.image_features)
        self.cameras = tuple(key.rsplit(".", 1)[-1] for key in images)
        self.resolution = int(config.image_features[images[0]].shape[-1]) if images else 64
        self.inputs = list(getattr(config, "consumed_features", config.input_features))
        self._torch = torch

    def reset(self, seed: int) -> None:
        self.policy.reset()
        self._torch.manual_seed(seed)

    def act(self, frame: dict[str, Any]) -> np.ndarray:
        torch = self._torch
        observation: dict[str, Any] = {"task": self.instruction}
        for key in self.inputs:
            value = torch.from_numpy(np.array(frame[key]))  # a copy: recorded or read-only arrays alike
            if key.startswith("observation.images."):
                value = value.permute(2, 0, 1).float() / 255.0  # HWC uint8 -> CHW [0, 1], as LeRobotDataset gives
            observation[key] = value.float()
        with torch.no_grad():
            action = self.postprocess(self.policy.select_action(self.preprocess(observation)))
        return action[0].numpy().astype(np.float64)


def check_inference_settings(version, options: dict[str, Any], *, flag: str = "--set") -> None:
    """Refuse `options` for a registered policy version as loading it to act would (config only, no weights)."""
    from lerobot.utils.import_utils import register_third_party_plugins

    from flywheel.policies.config_file import CONFIG, read_policy_config

    register_third_party_plugins()
    with_inference_settings(read_policy_config(version.path / CONFIG), options, label=version.label, flag=flag)


def with_inference_settings(config, options: dict[str, Any], *, label: str, flag: str = "--set"):
    """`config` with the settings that change how a trained policy acts (not what it learned) replaced."""
    unknown = sorted(set(options) - set(INFERENCE_SETTINGS))
    if unknown:
        raise UsageError(f"{flag} {unknown[0]}: not a setting of how {label} acts; choose from "
                         f"{', '.join(INFERENCE_SETTINGS)}")
    if not options:
        return config
    try:
        return dataclasses.replace(config, **options)
    except (TypeError, ValueError) as invalid:
        raise UsageError(f"{flag} {options} for {label}: {invalid}") from None


INFERENCE_SETTINGS = ("n_action_steps", "num_steps", "sample_average", "temporal_ensemble")
# (PolicyVersion, instruction, inference settings, device) -> driver
DriverFactory = Callable[[Any, str, dict[str, Any], str], PolicyDriver]
def _lerobot_driver(version, instruction: str, options: dict[str, Any], device: str) -> PolicyDriver:
    return LeRobotPolicyDriver(version.path, label=version.label, instruction=instruction, options=options,
                               device=device)


DRIVERS: dict[str, DriverFactory] = {"flywheel_vla": _lerobot_driver, "flywheel_pi0": _lerobot_driver}


def register_driver(policy_type: str, factory: DriverFactory) -> None:
    DRIVERS[policy_type] = factory


def drive(world, driver: PolicyDriver, frame: dict[str, Any]) -> np.ndarray:
    """One policy step: the action for the recorded `frame`, sent to the arm's and the hand's targets."""
    action = driver.act(frame)
    arm_width, hand_width = len(world.arm_indices), len(world.config.embodiment.actuated)
    if len(action) != arm_width + hand_width:
        raise UsageError(f"policy {driver.label} outputs {len(action)} action values; this rig's arm and "
                         f"{world.config.embodiment.name} hand take {arm_width + hand_width}")
    world.set_arm_target(action[:arm_width])
    world.set_hand_target(action[arm_width:])
    return action


class DriverSpec(NamedTuple):
    """What a registered policy reads, from its files alone (no weights loaded)."""

    label: str
    cameras: tuple[str, ...]
    resolution: int


# what a policy that cannot drive the arm is for, as the refusal to drive it says
_OTHER_USES = {
    "lstm": "an lstm policy is a hand copilot: flywheel collect --copilot lstm:{label}",
    "hand-vla": "a hand-vla policy is a hand copilot: flywheel collect --copilot vla:{label}",
    "pi0-hand": "a pi0-hand policy is a hand copilot: flywheel collect --copilot vla:{label}",
    "cae": "a cae policy encodes touch for the hand recipes: flywheel train hand-vla --tactile-encoder {label}",
}


def drivable(policies_root: Path, reference: str) -> tuple[Any, str]:
    """(version, policy type) of the registered policy `reference` names, refused unless it can drive the arm
    and hand."""
    from flywheel.policies.registry import PolicyRegistry

    version = PolicyRegistry(policies_root).resolve(reference)
    policy_type = version.card.get("config", {}).get("policy_type")
    recipe = str(version.card.get("recipe"))
    if policy_type not in DRIVERS or recipe in HAND_ONLY:
        use = _OTHER_USES.get(recipe, "").format(label=version.label)
        raise UsageError(f"policy {version.label} ({recipe} recipe) cannot drive the arm and hand; use a policy "
                         f"trained with uni, uni-ahfe, pi0-uni or pi0-uni-ahfe{f' ({use})' if use else ''}")
    if policy_type == "flywheel_pi0":
        from flywheel.policies.pi0_support import running_unavailable

        if (missing := running_unavailable(version.label, recipe)) is not None:
            raise missing  # before a session or an evaluation starts, not as LeRobot's error in a worker
    return version, policy_type


def driver_spec(policies_root: Path, reference: str) -> DriverSpec:
    """The cameras and image size a drivable policy reads, from its LeRobot config.json."""
    from flywheel.policies.config_file import CONFIG, read_config_fields

    version, _ = drivable(policies_root, reference)
    features = read_config_fields(version.path / CONFIG).get("input_features", {})
    images = sorted(key for key in features if key.startswith("observation.images."))
    return DriverSpec(version.label, tuple(key.rsplit(".", 1)[-1] for key in images),
                      int(features[images[0]]["shape"][-1]) if images else 64)


def load_driver(policies_root: Path, reference: str, *, instruction: str,
                options: dict[str, Any] | None = None, device: str = "cpu") -> PolicyDriver:
    """The driver for a registered policy version, chosen by the policy type its card records."""
    version, policy_type = drivable(policies_root, reference)
    return DRIVERS[policy_type](version, instruction, options or {}, device)
