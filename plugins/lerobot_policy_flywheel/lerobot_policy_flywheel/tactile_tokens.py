"""Tactile context tokens, one piece of code for both policy types (DESIGN.md §1.4).

The fingertip resultants (5x3) and the CAE latents (5x128) each go through their own MLP to a token of the
backbone's width; with a tactile encoder the latents are made inside the policy from the raw taxel grids by
a trained CAE's encoder, frozen.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import nn

from flywheel.policies.cae import LATENT, TactileAutoencoder, pad_grid
from lerobot_policy_flywheel.configuration_flywheel_vla import TACTILE_FORCE, TACTILE_GRID, TACTILE_LATENT


def two_layer_mlp(inputs: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, width), nn.GELU(), nn.Linear(width, width))


def _slot(key: str) -> str:
    return key.replace(".", "_")  # ModuleDict keys cannot hold dots


def tactile_mlps(input_features: Mapping, width: int, *, encoder: bool) -> nn.ModuleDict:
    """One MLP per tactile feature the policy reads; with `encoder`, the latents' MLP takes the encoder's."""
    mlps = nn.ModuleDict({_slot(key): two_layer_mlp(math.prod(input_features[key].shape), width)
                          for key in (TACTILE_FORCE, TACTILE_LATENT) if key in input_features})
    if encoder:
        fingers = input_features[TACTILE_GRID].shape[0]
        mlps[_slot(TACTILE_LATENT)] = two_layer_mlp(fingers * LATENT, width)
    return mlps


def frozen_tactile_encoder() -> nn.Module:
    """A CAE encoder that never trains; its weights come from a trained `cae` policy (load_encoder_weights)."""
    return TactileAutoencoder().encoder.requires_grad_(False)


def load_encoder_weights(encoder: nn.Module, state: Mapping[str, torch.Tensor]) -> None:
    """Take the encoder's weights out of a trained TactileAutoencoder's state dict."""
    encoder.load_state_dict({k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")})


def tactile_tokens(mlps: nn.ModuleDict, batch: Mapping, *, batch_size: int, encoder: nn.Module | None = None,
                   scale: float = 15.0) -> list[torch.Tensor]:
    """The tokens (batch, width) of the tactile features in `batch`, resultant first."""
    if encoder is not None:
        padded = pad_grid(batch[TACTILE_GRID].float(), scale=scale)
        batch = {**batch, TACTILE_LATENT: encoder(padded).reshape(batch_size, -1)}
    return [mlps[_slot(key)](batch[key].reshape(batch_size, -1))
            for key in (TACTILE_FORCE, TACTILE_LATENT) if _slot(key) in mlps]
