"""Configuration of LeRobot's π0 with Flywheel's tactile tokens and Arm-Hand Feature Enhancement."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config

from lerobot_policy_flywheel.configuration_flywheel_vla import FlywheelOptions

DEFAULT_BASE = "lerobot/pi0_base"


@PreTrainedConfig.register_subclass("flywheel_pi0")
@dataclass
class FlywheelPI0Config(FlywheelOptions, PI0Config):
    """LeRobot 0.4.4's PI0Config (PaliGemma 2B + the 300M Gemma action expert, flow matching), plus:
    the tactile features as suffix tokens of the action expert, each through its own MLP (`tactile_encoder`:
    latents from the raw taxel grid by a frozen CAE encoder); with `ahfe`, the expert's action tokens go
    through the Arm-Hand Feature Enhancement heads instead of π0's output projection (arm = the first
    `arm_dims` action values, hand = the next `hand_dims`); `cameras` and `action_indices` restrict the
    images read and the action values supervised, as for flywheel_vla. Fine-tuning starts from
    `pretrained_path` (π0 weights) with the vision encoder frozen."""

    freeze_vision_encoder: bool = True

    def validate_features(self) -> None:
        super().validate_features()
        self.check_flywheel_options()
        # π0 reads every image feature of its config: keep only the chosen cameras'
        chosen = set(self.used_image_keys)
        self.input_features = {key: feature for key, feature in self.input_features.items()
                               if key not in self.image_features or key in chosen}

    @property
    def image_size(self) -> int:
        """The side images are cached at for training: π0's own resolution."""
        return self.image_resolution[0]

    @property
    def training_features(self) -> list[str]:
        return self.consumed_features
