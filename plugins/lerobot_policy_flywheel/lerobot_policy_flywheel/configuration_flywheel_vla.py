"""Configuration of the π0-style VLA for CPU: small encoders, a flow-matching action expert, optional AHFE."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig

from flywheel.policies.ensemble import checked_coefficient

TACTILE_FORCE = "observation.tactile.force"
TACTILE_LATENT = "observation.tactile.latent"
TACTILE_GRID = "observation.tactile.grid"
MIN_IMAGE_SIZE = 8  # px; two stride-2 convolutions leave a 2 x 2 map for the spatial softmax


@dataclass
class FlywheelOptions:
    """The options both Flywheel policy types add to their LeRobot config, and what they read of a dataset's
    inputs: the chosen `cameras`' images (all for None), the state and the tactile features (the raw taxel
    grid with `tactile_encoder`). A dataclass mixin of both configs."""

    ahfe: bool = False
    ahfe_weight: float = 0.5
    arm_dims: int = 6
    hand_dims: int = 12
    cameras: list[str] | None = None
    action_indices: list[int] | None = None
    tactile_encoder: bool = False
    tactile_scale: float = 15.0  # newtons mapped to 1 before the CAE, as the cae recipe trained it

    def check_flywheel_options(self) -> None:
        """These options against the dataset's features (ValueError names the first difference)."""
        width = self.action_feature.shape[0]
        if width > self.max_action_dim:
            raise ValueError(f"action has {width} values, more than max_action_dim {self.max_action_dim}")
        if self.ahfe and self.arm_dims + self.hand_dims > width:
            raise ValueError(f"AHFE limbs ({self.arm_dims} arm + {self.hand_dims} hand) exceed the action's {width}")
        missing = [c for c in self.cameras or [] if f"observation.images.{c}" not in self.image_features]
        if missing:
            raise ValueError(f"camera {missing[0]!r} is not among the dataset's images {sorted(self.image_features)}")
        if any(not 0 <= i < width for i in self.action_indices or []):
            raise ValueError(f"action_indices {self.action_indices} fall outside the action's {width} values")
        if self.tactile_encoder and TACTILE_GRID not in self.input_features:
            raise ValueError(f"tactile_encoder needs the raw taxel grid {TACTILE_GRID!r} in the dataset")

    @property
    def used_image_keys(self) -> list[str]:
        return sorted(k for k in self.image_features if self.cameras is None or k.rsplit(".", 1)[-1] in self.cameras)

    @property
    def consumed_features(self) -> list[str]:
        """The input features the model reads; a dataset's others (effort, raw taxels...) are ignored."""
        read = {"observation.state", TACTILE_FORCE, TACTILE_LATENT, *self.used_image_keys,
                *((TACTILE_GRID,) if self.tactile_encoder else ())}
        return [key for key in self.input_features if key in read]


def _check_whole(name: str, value: object, *, least: int, why: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ValueError(f"{name} {value!r} must be a whole number, at least {least}{why}")


@PreTrainedConfig.register_subclass("flywheel_vla")
@dataclass
class FlywheelVLAConfig(FlywheelOptions, PreTrainedConfig):
    """Camera images -> small CNN, instruction -> byte embedding, state -> projection, tactile features ->
    their own MLPs; all are context for an action expert that denoises a chunk of `chunk_size` actions by
    flow matching (Euler sampling in `num_steps`). With `ahfe`, the expert's representation goes through
    the Arm-Hand Feature Enhancement heads (arm = the first `arm_dims` action values, hand = the next
    `hand_dims`). `cameras` restricts the images read (e.g. ["wrist"] for the hand policy), `action_indices`
    the action values supervised (e.g. the hand's), and `tactile_encoder` encodes the raw taxel grid with a
    frozen CAE encoder into per-fingertip latents (DESIGN.md §1.3-1.4). `action_reference` makes the expert
    predict chunks relative to the state (per action value: the state index it is relative to, or -1),
    each divided by its `relative_scale` (flywheel.policies.relative). `object_feature` names a per-frame
    ground truth of the object's pose (the rig's observation.sim.object_pose): an auxiliary head estimates
    the position from the camera tokens, supervised by it (weighted by `object_weight`), and the estimate
    joins the expert's context; the ground truth is never read to act, so the policy runs where none
    exists. With `object_token_truth_noise` (standardised units, e.g. 0.2), training gives that token the
    ground truth plus Gaussian noise of this size instead of the estimate (teacher forcing: the expert
    learns to act on a position as exact as the noise allows; validation and acting read the estimate).
    `object_first_frames` N (with teacher forcing) supervises the head only on each episode's first N frames
    and, when acting, keeps the estimate of the episode's first frame for the whole episode, the token reading
    the object's starting position throughout (in training too). The object rests there until the grasp, and
    a head supervised on later frames learns where the hand is, which is near the object in every
    demonstration, instead of where the object is. Training batches give the start by `<object_feature>` at
    the episode's first frame and `<object_feature>_is_pad` for the frames that do not supervise (Flywheel's
    trainer; LeRobotDataset batches have neither, and then every frame supervises the current pose).
    `background_residual` gives the encoder each image beside its difference from that camera's background
    (the per-pixel median of training frames, set with `set_backgrounds` and saved with the weights; Flywheel's
    trainer sets them, `lerobot-train` leaves them zero and the residual is then the image itself): a small
    object that covers a few pixels stands out of the residual where it does not out of the image.
    `sample_average` executes the mean of that many flow samples per chunk. `temporal_ensemble`
    (ACT's coefficient, e.g. 0.01; None for off) predicts a chunk every `n_action_steps` (ACT: 1) and executes,
    at each step, the weighted mean of what all live chunks predict for it."""

    chunk_size: int = 8
    n_action_steps: int = 8
    dim: int = 128
    heads: int = 4
    layers: int = 2
    image_size: int = 64
    num_steps: int = 10
    sample_average: int = 1  # flow samples drawn per chunk and averaged (their mean approximates E[A | context])
    temporal_ensemble: float | None = None
    max_action_dim: int = 32
    action_reference: list[int] | None = None
    relative_scale: list[float] | None = None
    object_feature: str | None = None
    object_weight: float = 1.0
    object_token_truth_noise: float | None = None
    object_first_frames: int | None = None
    background_residual: bool = False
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
        for name in ("chunk_size", "n_action_steps", "num_steps", "sample_average", "dim", "heads", "layers"):
            _check_whole(name, getattr(self, name), least=1)  # n_action_steps 0 left the action queue empty
        _check_whole("image_size", self.image_size, least=MIN_IMAGE_SIZE,
                     why=" px (the encoder's two stride-2 convolutions leave smaller images nothing to locate)")
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps {self.n_action_steps} exceeds chunk_size {self.chunk_size}")
        if self.temporal_ensemble is not None:
            checked_coefficient(self.temporal_ensemble)
        noise = self.object_token_truth_noise
        if noise is not None and (isinstance(noise, bool) or not isinstance(noise, (int, float))
                                  or not math.isfinite(noise) or noise < 0):
            raise ValueError(f"object_token_truth_noise {noise!r} must be a finite number, at least 0 (or null for off)")
        if not isinstance(self.background_residual, bool):
            raise ValueError(f"background_residual {self.background_residual!r} must be true or false")
        if self.object_first_frames is not None:
            _check_whole("object_first_frames", self.object_first_frames, least=1, why=" (or null for every frame)")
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
        self.check_flywheel_options()
        if self.action_reference is not None:
            state = self.robot_state_feature
            if len(self.action_reference) != width:
                raise ValueError(f"action_reference has {len(self.action_reference)} entries for {width} action values")
            if state is None or any(j >= state.shape[0] for j in self.action_reference):
                raise ValueError(f"action_reference {self.action_reference} points outside observation.state")
            if self.relative_scale is not None and len(self.relative_scale) != width:
                raise ValueError(f"relative_scale has {len(self.relative_scale)} entries for {width} action values")
        if self.object_feature is not None:
            target = self.input_features.get(self.object_feature)
            if target is None or target.shape[0] < 3:
                raise ValueError(f"object_feature {self.object_feature!r} is not a pose feature of the dataset "
                                 f"(it needs at least x, y, z)")
            if not self.used_image_keys:
                raise ValueError("object_feature trains the image encoder, but the policy reads no camera")
            if self.object_first_frames is not None and self.object_token_truth_noise is None:
                raise ValueError("object_first_frames needs object_token_truth_noise (while training, the token reads "
                                 "the object's starting position, which only the ground truth gives every frame)")
        elif self.object_token_truth_noise is not None or self.object_first_frames is not None:
            option = "object_token_truth_noise" if self.object_token_truth_noise is not None else "object_first_frames"
            raise ValueError(f"{option} needs object_feature (the ground truth it reads while training)")
        if self.background_residual and not self.used_image_keys:
            raise ValueError("background_residual changes the camera images, but the policy reads no camera")

    @property
    def training_features(self) -> list[str]:
        """What a training batch must hold besides the action: the consumed features and the object target."""
        return [*self.consumed_features, *([self.object_feature] if self.object_feature else [])]

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
