"""LeRobot's π0 (PI0Policy of LeRobot 0.4.4) with tactile tokens in the action expert and AHFE heads.

LeRobot builds PaliGemma and the Gemma action expert only with lerobot[pi]'s patched transformers, so the
whole model runs on machines that have it (GPUs, π0 weights). What Flywheel adds is kept in functions and
modules that do not need it: placing context tokens in the expert's suffix, the enhanced output head, the
loss weighting and the checkpoint key accounting.
"""

from __future__ import annotations

import builtins
import contextlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import torch
from lerobot.policies.pi0.modeling_pi0 import PI0Policy, PI0Pytorch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import nn

from flywheel.policies.ahfe import ArmHandFeatureEnhancement
from lerobot_policy_flywheel.configuration_flywheel_pi0 import FlywheelPI0Config
from lerobot_policy_flywheel.tactile_tokens import (
    frozen_tactile_encoder,
    load_encoder_weights,
    tactile_mlps,
    tactile_tokens,
)

WEIGHTS = "model.safetensors"
HEAD = "model.action_out_proj."
# what Flywheel adds to π0's modules: absent from π0's own checkpoints, initialised fresh when fine-tuning
ADDED_PREFIXES = ("model.tactile.", "model.tactile_encoder.", f"{HEAD}ahfe.")


def with_context_tokens(embs: torch.Tensor, pad_masks: torch.Tensor, att_masks: torch.Tensor,
                        tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """π0's suffix (state token, then the action tokens) with `tokens` (batch, n, width) right after the state.

    An attention-mask value of 0 joins the block of the token before (LeRobot's make_att_2d_masks): the
    tokens share the state's block, so they and the state see each other and the prefix, the action tokens
    see them, and neither the prefix nor they see the action tokens.
    """
    batch, count = tokens.shape[:2]
    device = embs.device
    embs = torch.cat([embs[:, :1], tokens.to(embs.dtype), embs[:, 1:]], dim=1)
    pad_masks = torch.cat([pad_masks[:, :1], torch.ones(batch, count, dtype=pad_masks.dtype, device=device),
                           pad_masks[:, 1:]], dim=1)
    att_masks = torch.cat([att_masks[:, :1], torch.zeros(batch, count, dtype=att_masks.dtype, device=device),
                           att_masks[:, 1:]], dim=1)
    return embs, pad_masks, att_masks


class EnhancedActionHead(nn.Module):
    """π0's action_out_proj replaced by AHFE over the expert's action tokens: returns H_main's prediction (what
    π0's flow integrates) and keeps every head's prediction of the last call for the loss."""

    def __init__(self, width: int, action_dim: int, *, arm: Iterable[int], hand: Iterable[int], weight: float) -> None:
        super().__init__()
        self.ahfe = ArmHandFeatureEnhancement(width, action_dim, arm=list(arm), hand=list(hand), weight=weight)
        self.predictions: dict[str, torch.Tensor] | None = None

    def forward(self, shared: torch.Tensor) -> torch.Tensor:
        self.predictions = self.ahfe(shared)
        return self.predictions["main"]

    @torch.no_grad()
    def adopt(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        """Start H_main as π0's pretrained output projection: its z_share columns take the projection, the
        z_arm and z_hand columns start at zero, so the enhanced policy first predicts what π0 does."""
        main = self.ahfe.main_head
        main.weight.zero_()
        main.weight[:, : weight.shape[1]] = weight.to(main.weight.dtype)
        main.bias.copy_(bias.to(main.bias.dtype))


class FlywheelPI0Pytorch(PI0Pytorch):
    """PI0Pytorch whose expert suffix also holds the tactile tokens, and whose output head may be AHFE."""

    def __init__(self, config: FlywheelPI0Config, rtc_processor=None) -> None:
        super().__init__(config, rtc_processor=rtc_processor)
        width = self.action_in_proj.out_features
        self.tactile = tactile_mlps(config.input_features, width, encoder=config.tactile_encoder)
        self.tactile_encoder = frozen_tactile_encoder() if config.tactile_encoder else None
        if config.ahfe:
            self.action_out_proj = EnhancedActionHead(
                width, config.max_action_dim, arm=range(config.arm_dims),
                hand=range(config.arm_dims, config.arm_dims + config.hand_dims), weight=config.ahfe_weight)
        self._context: torch.Tensor | None = None

    def context_tokens(self, batch: Mapping) -> torch.Tensor | None:
        """The tactile tokens (batch, n, width) of a preprocessed batch; None where the policy reads none."""
        tokens = tactile_tokens(self.tactile, batch, batch_size=batch[OBS_STATE].shape[0],
                                encoder=self.tactile_encoder, scale=self.config.tactile_scale)
        return torch.stack(tokens, dim=1) if tokens else None

    def embed_suffix(self, state, noisy_actions, timestep):
        embs, pad_masks, att_masks, adarms_cond = super().embed_suffix(state, noisy_actions, timestep)
        if self._context is not None:
            embs, pad_masks, att_masks = with_context_tokens(embs, pad_masks, att_masks, self._context)
        return embs, pad_masks, att_masks, adarms_cond

    def forward(self, *inputs, context: torch.Tensor | None = None, **options):
        with self._using(context):
            return super().forward(*inputs, **options)

    def sample_actions(self, *inputs, context: torch.Tensor | None = None, **options):
        with self._using(context):
            return super().sample_actions(*inputs, **options)

    @contextlib.contextmanager
    def _using(self, context: torch.Tensor | None):
        # LeRobot's forward and sample_actions build the suffix themselves (embed_suffix, also in every
        # denoising step): the tokens reach it through the model for the length of one call
        self._context = context
        try:
            yield
        finally:
            self._context = None


def supervised_weights(action_dim: int, padded_dim: int, indices: list[int] | None) -> torch.Tensor:
    """1 for each action value the loss covers (all real ones, or `indices`), 0 for the others and π0's padding."""
    chosen = range(action_dim) if indices is None else indices
    return torch.zeros(padded_dim).index_fill_(0, torch.tensor(list(chosen), dtype=torch.long), 1.0)


def loss_weights(value_weights: torch.Tensor, action_is_pad: torch.Tensor | None, *, batch: int,
                 steps: int) -> torch.Tensor:
    """(batch, steps, padded_dim) weights: the supervised values of the chunk steps that are real frames."""
    real = (torch.ones(batch, steps, device=value_weights.device) if action_is_pad is None
            else (~action_is_pad).float())
    return real[..., None] * value_weights[None, None]


def check_checkpoint_keys(own: Iterable[str], loaded: Iterable[str], *, source: str,
                          tied: Iterable[Iterable[str]] = ()) -> bool:
    """Whether `loaded` is a π0 checkpoint for a policy with keys `own`; False: π0's own, Flywheel's parts
    to start fresh. ValueError, naming the first offending key, for anything else. Keys in one `tied` group
    share a tensor (PaliGemma's embedding and output head): safetensors stores one of them, which loads all."""
    own, loaded = set(own), set(loaded)
    for group in map(set, tied):
        if group & loaded:
            loaded |= group & own
    added = {key for key in own if key.startswith(ADDED_PREFIXES)}
    unexpected = sorted(loaded - own)
    missing = sorted((own - added) - loaded)
    if unexpected or missing:
        first = f"unexpected {unexpected[0]!r}" if unexpected else f"missing {missing[0]!r}"
        raise ValueError(f"{source}: not π0 weights for this policy ({len(missing)} keys missing, "
                         f"{len(unexpected)} unexpected; {first}); give a π0 checkpoint such as lerobot/pi0_base")
    present = added & loaded
    if present and present != added:
        raise ValueError(f"{source}: holds some of Flywheel's tactile/AHFE weights but not "
                         f"{sorted(added - present)[0]!r}; its config differs from this policy's")
    return bool(present)


class FlywheelPI0Policy(PI0Policy):
    config_class = FlywheelPI0Config
    name = "flywheel_pi0"

    def __init__(self, config: FlywheelPI0Config, **_: object) -> None:
        # PI0Policy.__init__ with Flywheel's model (building π0 twice to replace it would cost minutes and GBs)
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.init_rtc_processor()
        self.model = FlywheelPI0Pytorch(config, rtc_processor=self.rtc_processor)
        if config.gradient_checkpointing:
            self.model.gradient_checkpointing_enable()
        width = config.output_features[ACTION].shape[0]
        self.register_buffer("value_weights", supervised_weights(width, config.max_action_dim, config.action_indices),
                             persistent=False)
        self.to(config.device)
        self.reset()

    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]  # the vision encoder is frozen

    def train(self, mode: bool = True):
        super().train(mode)
        if self.model.tactile_encoder is not None:
            self.model.tactile_encoder.eval()  # frozen, BatchNorm statistics included
        return self

    def load_tactile_encoder(self, state: Mapping[str, torch.Tensor]) -> None:
        """Take the encoder weights of a trained TactileAutoencoder's state dict."""
        load_encoder_weights(self.model.tactile_encoder, state)

    def _inputs(self, batch: dict) -> tuple:
        images, img_masks = self._preprocess_images(batch)
        return images, img_masks, batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK], self.prepare_state(batch)

    def forward(self, batch: dict, reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        if reduction != "mean":
            raise ValueError("flywheel_pi0 reduces its loss over the batch (reduction='mean')")
        actions = self.prepare_action(batch)
        noise = self.model.sample_noise(actions.shape, actions.device)
        time = self.model.sample_time(actions.shape[0], actions.device)
        squared = self.model.forward(*self._inputs(batch), actions, noise=noise, time=time,
                                     context=self.model.context_tokens(batch))
        weights = loss_weights(self.value_weights, batch.get("action_is_pad"), batch=actions.shape[0],
                               steps=actions.shape[1])
        if self.config.ahfe:
            head = self.model.action_out_proj
            parts = head.ahfe.loss(head.predictions, noise - actions, weights=weights)  # π0's target u = ε − A
            return parts["loss"], {"loss": parts["loss"].item(), "l_main": parts["main"].item(),
                                   "l_arm": parts["arm"].item(), "l_hand": parts["hand"].item()}
        loss = (squared * weights).sum() / weights.sum().clamp_min(1.0)
        return loss, {"loss": loss.item(), "l_main": loss.item()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        self.eval()
        actions = self.model.sample_actions(*self._inputs(batch), context=self.model.context_tokens(batch), **kwargs)
        return actions[:, :, : self.config.output_features[ACTION].shape[0]]

    @classmethod
    def from_pretrained(cls: builtins.type[FlywheelPI0Policy], pretrained_name_or_path: str | Path, *,
                        config: FlywheelPI0Config | None = None, force_download: bool = False,
                        token: str | bool | None = None, cache_dir: str | Path | None = None,
                        local_files_only: bool = False, revision: str | None = None, **kwargs) -> FlywheelPI0Policy:
        """π0's own weights (e.g. lerobot/pi0_base; Flywheel's parts start fresh, H_main from π0's head) or a
        saved flywheel_pi0 policy; safetensors only, nothing unpickled."""
        from safetensors.torch import load_file

        from flywheel.policies.config_file import CONFIG, read_policy_config

        hub = {"force_download": force_download, "token": token, "cache_dir": cache_dir,
               "local_files_only": local_files_only, "revision": revision}
        if config is None:
            config = read_policy_config(_checkpoint_file(pretrained_name_or_path, CONFIG, **hub))
        policy = cls(config, **kwargs)
        weights = load_file(str(_checkpoint_file(pretrained_name_or_path, WEIGHTS, **hub)))
        state = policy._fix_pytorch_state_dict_keys(weights, policy.config)
        state = {key if key.startswith("model.") else f"model.{key}": value for key, value in state.items()}
        pretrained_head = {key: state.pop(key) for key in (f"{HEAD}weight", f"{HEAD}bias")
                           if config.ahfe and key in state}
        own = policy.state_dict()
        complete = check_checkpoint_keys(own, state, source=str(pretrained_name_or_path), tied=_tied_keys(own))
        policy.load_state_dict(state, strict=False)  # what is missing was checked, tied keys and fresh parts
        if pretrained_head and not complete:
            policy.model.action_out_proj.adopt(pretrained_head[f"{HEAD}weight"], pretrained_head[f"{HEAD}bias"])
        return policy


def _tied_keys(state: Mapping[str, torch.Tensor]) -> list[list[str]]:
    """Groups of state-dict keys whose tensors share storage."""
    by_storage: dict[tuple, list[str]] = {}
    for key, tensor in state.items():
        by_storage.setdefault((tensor.untyped_storage().data_ptr(), tensor.storage_offset(), tuple(tensor.shape)),
                              []).append(key)
    return [keys for keys in by_storage.values() if len(keys) > 1]


def _checkpoint_file(name_or_path: str | Path, filename: str, **hub) -> Path:
    local = Path(name_or_path) / filename
    if local.is_file():
        return local
    from huggingface_hub import hf_hub_download

    try:
        return Path(hf_hub_download(str(name_or_path), filename, **{k: v for k, v in hub.items() if v is not None}))
    except Exception as failed:  # noqa: BLE001 - the Hub's errors are many; each means "no file from there"
        raise ValueError(f"{name_or_path}: no {filename} in that folder, and the Hub could not give one "
                         f"({type(failed).__name__}); give a local π0 checkpoint folder") from None
