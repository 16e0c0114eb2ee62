"""A π0-style VLA small enough to train on CPU: context tokens from cameras, instruction, state and tactile
features; an action expert that denoises an action chunk by flow matching; optional AHFE heads."""

from __future__ import annotations

import math
from collections import deque

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import nn

from flywheel.policies.ahfe import ArmHandFeatureEnhancement
from flywheel.policies.ensemble import TemporalEnsemble
from flywheel.policies.expert import ActionExpert
from flywheel.policies.flow import euler_sample, noisy_actions, velocity_target
from flywheel.policies.relative import RelativeActions
from flywheel.policies.vision import image_encoder
from lerobot_policy_flywheel.configuration_flywheel_vla import FlywheelVLAConfig
from lerobot_policy_flywheel.tactile_tokens import (
    frozen_tactile_encoder,
    load_encoder_weights,
    tactile_mlps,
    tactile_tokens,
    two_layer_mlp,
)

MAX_TASK_BYTES = 128


def _time_embedding(tau: torch.Tensor, width: int) -> torch.Tensor:
    half = width // 2
    frequencies = torch.exp(-math.log(1000.0) * torch.arange(half, device=tau.device) / half)
    angles = tau[:, None] * frequencies[None] * 2 * math.pi
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class FlywheelVLAPolicy(PreTrainedPolicy):
    config_class = FlywheelVLAConfig
    name = "flywheel_vla"

    def __init__(self, config: FlywheelVLAConfig, **_: object) -> None:
        super().__init__(config)
        config.validate_features()
        d = config.dim
        self.image_keys = config.used_image_keys
        self.action_width = config.action_feature.shape[0]
        self.cnn = image_encoder(d, channels=6 if config.background_residual else 3)
        self.camera = nn.Parameter(torch.zeros(max(1, len(self.image_keys)), d))
        if config.background_residual:
            size = config.image_size
            self.register_buffer("backgrounds", torch.zeros(len(self.image_keys), 3, size, size))
        self.text = nn.EmbeddingBag(256, d, mode="mean")
        state = config.robot_state_feature
        self.state = nn.Linear(state.shape[0], d) if state is not None else None
        # tactile features get their own MLPs and join the action expert's context (DESIGN.md §1.4)
        self.tactile = tactile_mlps(config.input_features, d, encoder=config.tactile_encoder)
        if config.tactile_encoder:
            self.tactile_encoder = frozen_tactile_encoder()
        supervised = config.action_indices if config.action_indices is not None else range(self.action_width)
        self.register_buffer("action_weights", torch.zeros(config.max_action_dim).index_fill_(
            0, torch.tensor(list(supervised), dtype=torch.long), 1.0), persistent=False)
        self.action_in = nn.Linear(config.max_action_dim, d)
        self.time = two_layer_mlp(d, d)
        self.positions = nn.Parameter(torch.zeros(config.chunk_size, d))
        self.expert = ActionExpert(d, config.heads, config.layers)
        if config.ahfe:
            arm = range(config.arm_dims)
            hand = range(config.arm_dims, config.arm_dims + config.hand_dims)
            self.ahfe = ArmHandFeatureEnhancement(d, config.max_action_dim, arm=arm, hand=hand, weight=config.ahfe_weight)
        else:
            self.head = nn.Linear(d, config.max_action_dim)
        # where the object is, read from the camera tokens: supervised by the ground truth while training, and
        # its estimate joins the context, so acting uses the cameras' estimate and never the ground truth
        if config.object_feature is not None:
            self.object_head = nn.Sequential(nn.Linear(len(self.image_keys) * d, d), nn.GELU(), nn.Linear(d, 3))
            self.object_token = nn.Linear(3, d)
        else:
            self.object_head = None
        self.relative = (RelativeActions(config.action_reference, config.relative_scale)
                         if config.action_reference is not None else None)
        self._queue: deque[torch.Tensor] = deque()
        self._start_estimate: torch.Tensor | None = None  # with object_first_frames: the episode's first estimate
        self._ensemble = (TemporalEnsemble(config.temporal_ensemble, interval=config.n_action_steps)
                          if config.temporal_ensemble is not None else None)

    def get_optim_params(self) -> dict:
        return [p for p in self.parameters() if p.requires_grad]

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.tactile_encoder:
            self.tactile_encoder.eval()  # frozen, BatchNorm statistics included
        return self

    def load_tactile_encoder(self, state: dict[str, torch.Tensor]) -> None:
        """Take the encoder weights of a trained TactileAutoencoder's state dict."""
        load_encoder_weights(self.tactile_encoder, state)

    def reset(self) -> None:
        self._queue.clear()
        self._start_estimate = None
        if self._ensemble is not None:
            self._ensemble.reset()

    def set_relative_scale(self, scale: list[float]) -> None:
        """The size of each relative action value in the training data (kept in the config, so saved)."""
        if self.relative is None:
            raise ValueError("set_relative_scale needs a config with action_reference")
        self.relative.set_scale(scale)
        self.config.relative_scale = [float(v) for v in scale]

    def set_backgrounds(self, backgrounds: torch.Tensor) -> None:
        """Each camera's background image (cameras in `image_keys` order, values in [0, 1]), for background_residual."""
        if not self.config.background_residual:
            raise ValueError("set_backgrounds needs a config with background_residual")
        if backgrounds.shape != self.backgrounds.shape:
            raise ValueError(f"backgrounds of shape {tuple(backgrounds.shape)}; the policy reads "
                             f"{tuple(self.backgrounds.shape)} (cameras, 3, image_size, image_size)")
        self.backgrounds.copy_(backgrounds)

    def _camera_tokens(self, batch: dict) -> list[torch.Tensor]:
        size = self.config.image_size
        tokens = []
        for slot, key in enumerate(self.image_keys):
            images = nn.functional.interpolate(batch[key], size=(size, size), mode="bilinear", align_corners=False)
            if self.config.background_residual:
                images = torch.cat([images, images - self.backgrounds[slot]], dim=1)
            tokens.append(self.cnn(images) + self.camera[slot])
        return tokens

    def _locate(self, cameras: list[torch.Tensor]) -> torch.Tensor:
        """The object's position estimated from the camera tokens, in the target's standardised units."""
        return self.object_head(torch.cat(cameras, dim=-1))

    def _context(self, batch: dict, cameras: list[torch.Tensor] | None = None,
                 located: torch.Tensor | None = None) -> torch.Tensor:
        cameras = self._camera_tokens(batch) if cameras is None else cameras
        tokens = list(cameras)
        if self.object_head is not None:
            tokens.append(self.object_token(self._locate(cameras) if located is None else located))
        reference = tokens[0] if tokens else next(v for v in batch.values() if isinstance(v, torch.Tensor))
        batch_size, device = reference.shape[0], reference.device
        tokens.append(self._instruction(batch.get("task"), batch_size, device))
        if self.state is not None:
            tokens.append(self.state(batch["observation.state"]))
        tokens += tactile_tokens(self.tactile, batch, batch_size=batch_size, scale=self.config.tactile_scale,
                                 encoder=self.tactile_encoder if self.config.tactile_encoder else None)
        return torch.stack(tokens, dim=1)

    def _instruction(self, tasks, batch_size: int, device) -> torch.Tensor:
        if isinstance(tasks, str):
            tasks = [tasks] * batch_size
        tasks = list(tasks) if tasks is not None else [""] * batch_size
        encoded = [list(t.encode("utf-8")[:MAX_TASK_BYTES]) or [0] for t in tasks]
        flat = torch.tensor([b for e in encoded for b in e], dtype=torch.long, device=device)
        offsets = torch.tensor([0, *torch.tensor([len(e) for e in encoded]).cumsum(0)[:-1].tolist()], device=device)
        return self.text(flat, offsets)

    def _velocity(self, noisy: torch.Tensor, tau: torch.Tensor, context: torch.Tensor):
        queries = self.action_in(noisy) + self.positions[None]
        shared = self.expert(queries, context, self.time(_time_embedding(tau, self.config.dim)))
        return self.ahfe(shared) if self.config.ahfe else {"main": self.head(shared)}

    def _padded(self, actions: torch.Tensor) -> torch.Tensor:
        return nn.functional.pad(actions, (0, self.config.max_action_dim - actions.shape[-1]))

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        actions = batch["action"]
        if self.relative is not None:
            actions = self.relative.encode(actions, batch["observation.state"])
        actions = self._padded(actions)
        noise = torch.randn_like(actions)
        tau = torch.rand(actions.shape[0], device=actions.device)
        cameras = self._camera_tokens(batch)
        located = self._locate(cameras) if self.object_head is not None else None
        context = self._context(batch, cameras, self._object_token_input(batch, located))
        predictions = self._velocity(noisy_actions(actions, noise, tau), tau, context)
        target = velocity_target(actions, noise)
        weights = self.action_weights  # padding slots (and unsupervised actions) carry no loss
        steps = (~batch["action_is_pad"]).float()[..., None] if "action_is_pad" in batch else torch.ones_like(target[..., :1])
        weights = weights[None, None] * steps
        if self.config.ahfe:
            parts = self.ahfe.loss(predictions, target, weights=weights)
            loss = parts["loss"]
            logs = {"l_main": parts["main"].item(), "l_arm": parts["arm"].item(), "l_hand": parts["hand"].item()}
        else:
            loss = ((predictions["main"] - target).pow(2) * weights).sum() / weights.expand_as(target).sum().clamp_min(1.0)
            logs = {"l_main": loss.item()}
        if self.object_head is not None:
            # the preprocessor has standardised the target with the dataset's statistics
            l_object = self._object_loss(batch, located)
            loss = loss + self.config.object_weight * l_object
            logs["l_object"] = l_object.item()
        return loss, {"loss": loss.item(), **logs}

    def _object_loss(self, batch: dict, located: torch.Tensor) -> torch.Tensor:
        """Mean squared error of the estimate over the frames that supervise it (`<object_feature>_is_pad` marks
        the others, as `action_is_pad` marks padded actions)."""
        key = self.config.object_feature
        errors = (located - batch[key][:, :3]).pow(2).mean(dim=-1)
        unsupervised = batch.get(f"{key}_is_pad")
        if unsupervised is None:
            return errors.mean()
        supervised = (~unsupervised.reshape(-1)).float()
        return (errors * supervised).sum() / supervised.sum().clamp_min(1.0)

    def _acting_context(self, batch: dict) -> torch.Tensor:
        """The context to act on; with object_first_frames, the object token keeps the episode's first estimate."""
        if self.object_head is None or self.config.object_first_frames is None:
            return self._context(batch)
        cameras = self._camera_tokens(batch)
        if self._start_estimate is None:
            self._start_estimate = self._locate(cameras)
        return self._context(batch, cameras, self._start_estimate)

    def _object_token_input(self, batch: dict, located: torch.Tensor | None) -> torch.Tensor | None:
        """What the object token reads: the estimate, or in training mode the noised ground truth (teacher
        forcing; validation, in eval mode, reads the estimate as acting does)."""
        noise = self.config.object_token_truth_noise
        if located is None or noise is None or not self.training:
            return located
        truth = batch[self.config.object_feature][:, :3]
        return truth + noise * torch.randn_like(truth)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **_: object) -> torch.Tensor:
        draws = self.config.sample_average
        context = self._acting_context(batch).repeat_interleave(draws, dim=0)
        noise = torch.randn(context.shape[0], self.config.chunk_size, self.config.max_action_dim, device=context.device)
        sampled = euler_sample(lambda x, tau: self._velocity(x, tau, context)["main"], noise, steps=self.config.num_steps)
        sampled = sampled.reshape(-1, draws, *sampled.shape[1:]).mean(dim=1)[..., : self.action_width]
        return self.relative.decode(sampled, batch["observation.state"]) if self.relative is not None else sampled

    @torch.no_grad()
    def select_action(self, batch: dict, **_: object) -> torch.Tensor:
        if self._ensemble is not None:  # a fresh chunk every n_action_steps, blended with the live ones
            if self._ensemble.due:
                self._ensemble.add(self.predict_action_chunk(batch))
            return self._ensemble.step()
        if not self._queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._queue.extend(chunk.transpose(0, 1))
        return self._queue.popleft()
