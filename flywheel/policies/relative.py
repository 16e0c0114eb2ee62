"""Action chunks relative to the current state, for any backbone.

The arm moves about 0.01 rad per frame while its joint targets spread over about 0.5 rad. A flow-matching
expert that predicts absolute targets at a few per cent of their spread is off by several frames of
motion. Predicting each chunk relative to the state it starts from, scaled to unit size, makes the
expert's error scale with the motion instead of with the workspace.

Both sides are in normalised units: the processors normalise a referenced action value with its state
value's statistics (`share_state_statistics`), so `action - state` is a difference in the same units.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


class RelativeActions(nn.Module):
    """Maps normalised action chunks (B, H, D) to the expert's relative units and back.

    `reference[i]` is the state index action value i is relative to, or -1 for an absolute value;
    `scale[i]` is the typical size of value i's relative chunk entries (1 for absolute values).
    """

    def __init__(self, reference: Sequence[int], scale: Sequence[float] | None = None) -> None:
        super().__init__()
        reference = torch.tensor(list(reference), dtype=torch.long)
        self.register_buffer("mask", (reference >= 0).float(), persistent=False)
        self.register_buffer("index", reference.clamp_min(0), persistent=False)
        self.register_buffer("scale", torch.ones(len(reference)), persistent=False)
        if scale is not None:
            self.set_scale(scale)

    def set_scale(self, scale: Sequence[float]) -> None:
        values = torch.as_tensor(list(scale), dtype=torch.float32)
        if values.shape != self.scale.shape or not bool((values > 0).all()):
            raise ValueError(f"relative scale needs {len(self.scale)} positive values, got {list(scale)}")
        self.scale.copy_(values)

    def _origin(self, state: torch.Tensor) -> torch.Tensor:
        return (state[:, self.index] * self.mask)[:, None]  # (B, 1, D): zero for absolute values

    def encode(self, actions: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return (actions - self._origin(state)) / self.scale

    def decode(self, relative: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return relative * self.scale + self._origin(state)


def state_references(action_names: Sequence[str], state_names: Sequence[str], *, relative: Sequence[str]) -> list[int]:
    """For each action value, the index of the state value of the same name when it is in `relative`, else -1."""
    position = {name: i for i, name in enumerate(state_names)}
    return [position[name] if name in relative and name in position else -1 for name in action_names]


def share_state_statistics(stats: dict[str, dict], reference: Sequence[int]) -> dict[str, dict]:
    """`stats` with each referenced action value's mean and std replaced by its state value's."""
    if "action" not in stats or "observation.state" not in stats:
        raise ValueError("relative actions need statistics of both 'action' and 'observation.state'")
    action = dict(stats["action"])
    state = stats["observation.state"]
    for key in ("mean", "std"):
        values = action[key]
        tensor = isinstance(values, torch.Tensor)
        merged = np.array(values.cpu() if tensor else values, dtype=np.float64, copy=True)
        source = np.asarray(state[key].cpu() if isinstance(state[key], torch.Tensor) else state[key], dtype=np.float64)
        for i, j in enumerate(reference):
            if j >= 0:
                merged.reshape(-1)[i] = source.reshape(-1)[j]
        action[key] = torch.as_tensor(merged, dtype=values.dtype) if tensor else merged.astype(np.asarray(values).dtype)
    return {**stats, "action": action}


def relative_scale(actions: np.ndarray, states: np.ndarray, *, reference: Sequence[int], state_std: np.ndarray,
                   chunk_starts: np.ndarray, chunk_ends: np.ndarray, chunk: int) -> list[float]:
    """Root mean square of each referenced value's (action[t + k] - state[t]) / std over the training chunks.

    `chunk_starts` are the sampled frames t and `chunk_ends` one past their episode's last frame; steps past
    the end repeat the last action, as the training batches do. Absolute values get 1.
    """
    ahead = chunk_starts[:, None] + np.arange(chunk)[None]
    ahead = np.minimum(ahead, chunk_ends[:, None] - 1)
    scale = []
    for i, j in enumerate(reference):
        if j < 0:
            scale.append(1.0)
            continue
        relative = (actions[ahead, i] - states[chunk_starts, j][:, None]) / state_std[j]
        scale.append(max(float(np.sqrt(np.mean(relative ** 2))), 1e-3))
    return scale
