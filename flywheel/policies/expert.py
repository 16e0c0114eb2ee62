"""The action expert: transformer blocks over the chunk's action tokens, cross-attending to the context.

Each block is modulated by a conditioning vector (the flow time and the pooled context) through adaptive
layer norm with zero-initialised gates (DiT's adaLN-Zero): every block starts as the identity, and the flow
time scales the features instead of only being added to the input tokens. On a single demonstration, after
500 steps, the first sampled action missed the recorded one by 0.049 rad per arm joint with these blocks and
0.073 rad with plain pre-norm decoder layers whose input tokens had the time added (README, Models).
"""

from __future__ import annotations

import torch
from torch import nn


class ExpertBlock(nn.Module):
    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(width, elementwise_affine=False) for _ in range(3))
        self.self_attention = nn.MultiheadAttention(width, heads, batch_first=True)
        self.cross_attention = nn.MultiheadAttention(width, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))
        self.modulation = nn.Linear(width, 9 * width)  # shift, scale and gate of each of the three sublayers
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, tokens: torch.Tensor, context: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        shifts_scales_gates = self.modulation(nn.functional.silu(condition))[:, None].chunk(9, dim=-1)
        for sublayer in range(3):
            shift, scale, gate = shifts_scales_gates[3 * sublayer: 3 * sublayer + 3]
            x = self.norms[sublayer](tokens) * (1 + scale) + shift
            if sublayer == 0:
                x = self.self_attention(x, x, x, need_weights=False)[0]
            elif sublayer == 1:
                x = self.cross_attention(x, context, context, need_weights=False)[0]
            else:
                x = self.mlp(x)
            tokens = tokens + gate * x
        return tokens


class ActionExpert(nn.Module):
    """(B, H, d) action tokens, (B, N, d) context, (B, d) flow-time embedding -> (B, H, d)."""

    def __init__(self, width: int, heads: int, layers: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(ExpertBlock(width, heads) for _ in range(layers))
        self.pool = nn.Linear(width, width)
        self.final_norm = nn.LayerNorm(width)

    def forward(self, tokens: torch.Tensor, context: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        condition = time + self.pool(context.mean(dim=1))
        for block in self.blocks:
            tokens = block(tokens, context, condition)
        return self.final_norm(tokens)
