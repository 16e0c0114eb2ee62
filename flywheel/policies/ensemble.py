"""ACT's temporal ensembling of action chunks: the action executed at a step is the weighted mean of what
every live chunk (predicted at or before that step, its horizon reaching it) predicts for that step."""

from __future__ import annotations

import math

import torch


def checked_coefficient(value: object) -> float:
    """`value` as an ensembling coefficient: a finite number (JSON's true is not one)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"temporal_ensemble {value!r} must be a finite number (e.g. 0.01) or null")
    return float(value)


class TemporalEnsemble:
    """Weights exp(-coefficient * i), i = 0 for the oldest live chunk (ACT's convention: a positive
    coefficient favours the older, committed predictions and smooths the motion). A fresh chunk is due every
    `interval` steps; ACT predicts one at every step (interval 1)."""

    def __init__(self, coefficient: float, *, interval: int = 1) -> None:
        if interval < 1:
            raise ValueError(f"the interval between chunks ({interval}) must be at least 1 step")
        self.coefficient = checked_coefficient(coefficient)
        self.interval = interval
        self._live: list[tuple[torch.Tensor, int]] = []  # (chunk (B, H, A), steps since it was predicted), oldest first

    def reset(self) -> None:
        self._live.clear()

    @property
    def due(self) -> bool:
        """Whether the next step needs a fresh chunk (none yet, or `interval` steps since the last)."""
        return not self._live or self._live[-1][1] >= self.interval

    def add(self, chunk: torch.Tensor) -> None:
        """A chunk (B, H, A) predicted now: its first action is for the next `step`."""
        self._live.append((chunk, 0))

    def step(self) -> torch.Tensor:
        """The action (B, A) to execute now, blended over the live chunks; then time moves on by one step."""
        if not self._live:
            raise RuntimeError("no chunk predicted yet: add one before the first step")
        predictions = torch.stack([chunk[:, age] for chunk, age in self._live])
        order = torch.arange(len(predictions), dtype=predictions.dtype, device=predictions.device)
        weights = torch.exp(-self.coefficient * order)
        weights = weights / weights.sum()
        self._live = [(chunk, age + 1) for chunk, age in self._live if age + 1 < chunk.shape[1]]
        return (predictions * weights[:, None, None]).sum(dim=0)
