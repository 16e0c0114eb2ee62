"""Arm-Hand Feature Enhancement (DESIGN.md §1.6), one piece of code for every backbone.

z_share (d_s) -> E_arm, E_hand (two-layer MLPs, Mish) -> z_arm, z_hand (d_s / 2). Auxiliary linear heads
H_arm, H_hand are supervised only on their limb's action indices; H_main reads [z_share, z_arm, z_hand].
L = L_main + lambda (L_hand + L_arm).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def _encoder(width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(width, width // 2), nn.Mish(), nn.Linear(width // 2, width // 2), nn.Mish())


class ArmHandFeatureEnhancement(nn.Module):
    def __init__(self, shared_dim: int, action_dim: int, *, arm: Sequence[int], hand: Sequence[int],
                 weight: float = 0.5) -> None:
        super().__init__()
        if shared_dim % 2:
            raise ValueError(f"shared_dim {shared_dim} must be even (z_arm and z_hand are half of it)")
        if set(arm) & set(hand):
            raise ValueError("arm and hand action indices overlap")
        self.weight = weight
        self.register_buffer("arm_mask", _mask(action_dim, arm))
        self.register_buffer("hand_mask", _mask(action_dim, hand))
        self.arm_encoder, self.hand_encoder = _encoder(shared_dim), _encoder(shared_dim)
        self.arm_head = nn.Linear(shared_dim // 2, action_dim)
        self.hand_head = nn.Linear(shared_dim // 2, action_dim)
        self.main_head = nn.Linear(2 * shared_dim, action_dim)

    def forward(self, shared: torch.Tensor) -> dict[str, torch.Tensor]:
        """Predictions of the main and the two auxiliary heads, all of the full action width."""
        arm, hand = self.arm_encoder(shared), self.hand_encoder(shared)
        return {"main": self.main_head(torch.cat([shared, arm, hand], dim=-1)),
                "arm": self.arm_head(arm), "hand": self.hand_head(hand)}

    def loss(self, predictions: dict[str, torch.Tensor], target: torch.Tensor, *,
             weights: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Each part and the total; the auxiliary losses see only their limb's indices.

        `weights` (broadcast to the target) leave out padding: padded chunk steps and action slots.
        """
        weights = torch.ones_like(target) if weights is None else weights.expand_as(target).to(target.dtype)
        main = _weighted_mse(predictions["main"], target, weights)
        arm = _weighted_mse(predictions["arm"], target, weights * self.arm_mask)
        hand = _weighted_mse(predictions["hand"], target, weights * self.hand_mask)
        return {"loss": main + self.weight * (arm + hand), "main": main, "arm": arm, "hand": hand}


def _mask(width: int, indices: Sequence[int]) -> torch.Tensor:
    mask = torch.zeros(width)
    mask[list(indices)] = 1.0
    return mask


def _weighted_mse(predicted: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    return ((predicted - target).pow(2) * weights).sum() / weights.sum().clamp_min(1.0)
