"""The blind LSTM hand policy (DESIGN.md §1.2): x_t = [q_hand 12, tau_hand 12, f_tac 15] -> a_t in R^12."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

PROPRIOCEPTION = 24  # q_hand (12) + tau_hand (12)
TACTILE = 15  # resultant force per fingertip, 5 x 3


@dataclass(frozen=True)
class LstmPolicyConfig:
    proprioception_dim: int = PROPRIOCEPTION
    tactile_dim: int = TACTILE
    branch_dim: int = 128  # each branch; concatenated to 256
    hidden_dim: int = 256
    action_dim: int = 12
    weight_decay: float = 1e-5  # lambda of the L2 term


def _mlp(inputs: int, width: int) -> nn.Sequential:
    """Three layers, ReLU + BatchNorm, as the paper's parallel branches."""
    layers: list[nn.Module] = []
    for index in range(3):
        layers += [nn.Linear(inputs if index == 0 else width, width), nn.BatchNorm1d(width), nn.ReLU()]
    return nn.Sequential(*layers)


class LstmGraspPolicy(nn.Module):
    """Two parallel MLPs (proprioception, tactile) -> concat -> one LSTM layer -> linear head."""

    def __init__(self, config: LstmPolicyConfig = LstmPolicyConfig()) -> None:
        super().__init__()
        self.config = config
        self.proprioception = _mlp(config.proprioception_dim, config.branch_dim)
        self.tactile = _mlp(config.tactile_dim, config.branch_dim)
        self.lstm = nn.LSTM(2 * config.branch_dim, config.hidden_dim, num_layers=1, batch_first=True)
        self.head = nn.Linear(config.hidden_dim, config.action_dim)

    def forward(self, window: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None):
        """`window` (B, T, 39) -> actions (B, T, 12) and the LSTM state, for rolling the policy online."""
        batch, steps, width = window.shape
        expected = self.config.proprioception_dim + self.config.tactile_dim
        if width != expected:
            raise ValueError(f"input has {width} features per step, expected {expected} (q, tau, f_tac)")
        flat = window.reshape(batch * steps, width)
        split = self.config.proprioception_dim
        features = torch.cat([self.proprioception(flat[:, :split]), self.tactile(flat[:, split:])], dim=-1)
        hidden, state = self.lstm(features.reshape(batch, steps, -1), state)
        return self.head(hidden), state

    def loss(self, window: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """MSE + lambda * ||Theta||^2, each part reported."""
        predicted, _ = self(window)
        mse = nn.functional.mse_loss(predicted, actions)
        l2 = sum(parameter.pow(2).sum() for parameter in self.parameters())
        return {"loss": mse + self.config.weight_decay * l2, "mse": mse, "l2": l2}
