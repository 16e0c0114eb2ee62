"""Flow matching over action chunks, in π0's convention: A^tau = tau A + (1 - tau) eps, target u = eps - A."""

from __future__ import annotations

from collections.abc import Callable

import torch


def noisy_actions(actions: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """A^tau for per-sample times tau (B,) and chunks (B, H, D)."""
    tau = tau.reshape(-1, *([1] * (actions.dim() - 1)))
    return tau * actions + (1 - tau) * noise


def velocity_target(actions: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    return noise - actions


def euler_sample(velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], noise: torch.Tensor, *,
                 steps: int) -> torch.Tensor:
    """Integrate from noise (tau = 0) to actions (tau = 1): dA/dtau = A - eps = -u."""
    if steps < 1:
        raise ValueError("steps must be at least 1")
    current = noise
    for step in range(steps):
        tau = torch.full((noise.shape[0],), step / steps, dtype=noise.dtype, device=noise.device)
        current = current - velocity(current, tau) / steps
    return current
