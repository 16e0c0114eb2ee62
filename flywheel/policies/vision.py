"""The CPU VLA's image encoder: a small CNN whose feature maps become keypoints by a spatial softmax.

Global average pooling would discard where things are in the image, which is what a pick needs; the
spatial softmax keeps, per channel, the expected image coordinates of its activation (Levine et al. 2016,
as in Diffusion Policy's ResNet variant).
"""

from __future__ import annotations

import torch
from torch import nn


class SpatialSoftmax(nn.Module):
    """(B, C, H, W) feature maps -> (B, 2C) expected (x, y) in [-1, 1] of each channel's softmax over pixels."""

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        batch, channels, height, width = features.shape
        weights = torch.softmax(features.reshape(batch, channels, height * width), dim=-1)
        ys = torch.linspace(-1.0, 1.0, height, device=features.device, dtype=features.dtype)
        xs = torch.linspace(-1.0, 1.0, width, device=features.device, dtype=features.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        expected_x = (weights * grid_x.reshape(1, 1, -1)).sum(-1)
        expected_y = (weights * grid_y.reshape(1, 1, -1)).sum(-1)
        return torch.cat([expected_x, expected_y], dim=-1)


def image_encoder(width: int, *, keypoints: int = 64, channels: int = 3) -> nn.Sequential:
    """(B, channels, S, S) images (RGB, or RGB and more planes) -> (B, width): two stride-2 convolutions, one at
    full resolution, keypoints, a projection."""
    return nn.Sequential(
        nn.Conv2d(channels, 32, 5, stride=2, padding=2), nn.GELU(),
        nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.GELU(),
        nn.Conv2d(64, keypoints, 3, stride=1, padding=1),
        SpatialSoftmax(), nn.Linear(2 * keypoints, width))
