"""The tactile convolutional autoencoder (DESIGN.md §1.3): a fingertip's 10 x 12 x 3 grid -> 128-d latent."""

from __future__ import annotations

import torch
from torch import nn

GRID = (10, 12, 3)
PADDED = 16
LATENT = 128


def pad_grid(grid: torch.Tensor, *, scale: float) -> torch.Tensor:
    """(..., 10, 12, 3) forces -> (N, 3, 16, 16): divided by `scale` (normalised), zero-padded, channels first."""
    if tuple(grid.shape[-3:]) != GRID:
        raise ValueError(f"tactile grid has shape {tuple(grid.shape[-3:])}, expected {GRID}")
    flat = grid.reshape(-1, *GRID).permute(0, 3, 1, 2) / scale
    rows, cols = PADDED - GRID[0], PADDED - GRID[1]
    return nn.functional.pad(flat, (cols // 2, cols - cols // 2, rows // 2, rows - rows // 2))


def _down(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(inputs, outputs, 3, stride=2, padding=1), nn.BatchNorm2d(outputs), nn.ReLU())


def _up(inputs: int, outputs: int, *, last: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = [nn.ConvTranspose2d(inputs, outputs, 3, stride=2, padding=1, output_padding=1)]
    if not last:
        layers += [nn.BatchNorm2d(outputs), nn.ReLU()]
    return nn.Sequential(*layers)


class TactileAutoencoder(nn.Module):
    """Three 3x3 stride-2 convolutions (32, 64, 128) to 2x2x128, a 128-d latent, and the mirrored decoder."""

    def __init__(self, latent: int = LATENT) -> None:
        super().__init__()
        self.encoder = nn.Sequential(_down(3, 32), _down(32, 64), _down(64, 128), nn.Flatten(), nn.Linear(512, latent))
        self.expand = nn.Linear(latent, 512)
        self.decoder = nn.Sequential(_up(128, 64), _up(64, 32), _up(32, 3, last=True))

    def encode(self, padded: torch.Tensor) -> torch.Tensor:
        return self.encoder(padded)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.expand(latent).reshape(-1, 128, 2, 2))

    def forward(self, padded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        latent = self.encode(padded)
        return self.decode(latent), latent

    def loss(self, padded: torch.Tensor) -> torch.Tensor:
        """Mean squared reconstruction error over the 3 x 16 x 16 values."""
        reconstruction, _ = self(padded)
        return nn.functional.mse_loss(reconstruction, padded)
