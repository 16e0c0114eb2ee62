"""Configuration of the π0-style VLA for CPU: small encoders, a flow-matching action expert, optional AHFE."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig

TACTILE_FORCE = "observation.tactile.force"
TACTILE_LATENT = "observation.tactile.latent"


@PreTrainedConfig.register_subclass("flywheel_vla")
@dataclass
class FlywheelVLAConfig(PreTrainedConfig):
    """Camera images -> small CNN, instruction -> byte embedding, state -> projection, tactile features ->
    their own MLPs; all are context for an action expert that denoises a chunk of `chunk_size` actions by
    flow matching (Euler sampling in `num_steps`). With `ahfe`, the expert's representation goes through
    the Arm-Hand Feature Enhancement heads (arm = the first `arm_dims` action values, hand = the next
    `hand_dims`)."""

    chunk_size: int = 8
    n_action_steps: int = 8
    dim: int = 128
    heads: int = 4
    layers: int = 2
    image_size: int = 64
    num_steps: int = 10
    max_action_dim: int = 32
    ahfe: bool = False
    ahfe_weight: float = 0.5
    arm_dims: int = 6
    hand_dims: int = 12
    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 1e-4
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps {self.n_action_steps} exceeds chunk_size {self.chunk_size}")
        if self.dim % 2 or self.dim % self.heads:
            raise ValueError(f"dim {self.dim} must be even and divisible by heads {self.heads}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if self.action_feature is None:
            raise ValueError("flywheel_vla needs an 'action' output feature")
        width = self.action_feature.shape[0]
        if width > self.max_action_dim:
            raise ValueError(f"action has {width} values, more than max_action_dim {self.max_action_dim}")
        if self.ahfe and self.arm_dims + self.hand_dims > width:
            raise ValueError(f"AHFE limbs ({self.arm_dims} arm + {self.hand_dims} hand) exceed the action's {width}")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
