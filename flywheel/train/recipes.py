"""Training recipes: which model, which features, how batches are drawn. Pluggable through RECIPES."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
import torch

from flywheel.errors import UsageError
from flywheel.policies.cae import TactileAutoencoder, pad_grid
from flywheel.policies.lstm import LstmGraspPolicy, LstmPolicyConfig
from flywheel.train.data import Episodes

HAND = slice(6, 18)  # hand joints within observation.state and action (DESIGN.md §3)


class Recipe(Protocol):
    name: str
    features: tuple[str, ...]
    optional_features: tuple[str, ...]  # used when the dataset has them

    def build(self, episodes: Episodes, *, seed: int) -> torch.nn.Module: ...

    def batch(self, episodes: Episodes, size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]: ...

    def loss(self, model: torch.nn.Module, batch: tuple[torch.Tensor, ...]) -> dict[str, torch.Tensor]: ...

    def config(self) -> dict[str, Any]: ...


@dataclass
class LstmRecipe:
    """The blind LSTM copilot: [q_hand, tau_hand, f_tac] windows -> hand joint targets."""

    window: int = 16
    # targets relative to the measured hand joints: the copilot's per-step corrections are a few hundredths
    # of a radian, far below the error of regressing absolute angles
    residual: bool = True
    name: str = "lstm"
    features: tuple[str, ...] = ("observation.state", "observation.effort", "observation.tactile.force", "action")
    # the grasp trigger (rig sessions record it): the copilot acts only while it is on, so it learns from those
    # frames alone; without it, whole episodes are used
    optional_features: tuple[str, ...] = ("observation.grip",)

    def _usable(self, episodes: Episodes) -> list[tuple[np.ndarray, np.ndarray]]:
        """(inputs, hand targets) of every triggered span at least one window long, joined once per episode set."""
        cache = self.__dict__.setdefault("_joined", {})
        if id(episodes) not in cache:
            joined = []
            grips = episodes.features.get("observation.grip") or [None] * len(episodes)
            for state, effort, force, action, grip in zip(*(episodes.features[f] for f in self.features), grips):
                inputs = np.concatenate([state[:, HAND], effort, force.reshape(len(force), -1)], axis=1)
                targets = action[:, HAND] - state[:, HAND] if self.residual else action[:, HAND]
                for span in _triggered_spans(grip, len(action)):
                    if span.stop - span.start >= self.window:
                        joined.append((inputs[span], targets[span]))
            cache[id(episodes)] = (episodes, joined)  # holding `episodes` keeps its id from being reused
        return cache[id(episodes)][1]

    def build(self, episodes: Episodes, *, seed: int) -> torch.nn.Module:
        usable = self._usable(episodes)
        if not usable:
            raise UsageError(f"no episode has {self.window} frames, the LSTM window; record longer episodes")
        inputs = np.concatenate([inputs for inputs, _ in usable])
        torch.manual_seed(seed)
        model = LstmGraspPolicy(LstmPolicyConfig())
        model.register_buffer("input_mean", torch.tensor(inputs.mean(0)))
        model.register_buffer("input_std", torch.tensor(inputs.std(0) + 1e-6))
        return model

    def batch(self, episodes: Episodes, size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        usable = self._usable(episodes)
        windows, targets = [], []
        for pick in torch.randint(len(usable), (size,), generator=generator).tolist():
            inputs, actions = usable[pick]
            start = int(torch.randint(len(actions) - self.window + 1, (1,), generator=generator))
            windows.append(inputs[start:start + self.window])
            targets.append(actions[start:start + self.window])
        return torch.tensor(np.stack(windows)), torch.tensor(np.stack(targets))

    def loss(self, model, batch):
        windows, targets = batch
        return model.loss((windows - model.input_mean) / model.input_std, targets)

    def config(self) -> dict[str, Any]:
        return {"window": self.window, "residual": self.residual, "model": asdict(LstmPolicyConfig())}


def _triggered_spans(grip: np.ndarray | None, length: int) -> list[slice]:
    """The runs of frames where the grasp trigger is on (the whole episode when it was not recorded)."""
    if grip is None:
        return [slice(0, length)]
    on = np.concatenate([[False], np.asarray(grip).reshape(-1) >= 0.5, [False]])
    edges = np.flatnonzero(on[1:] != on[:-1])
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


@dataclass
class CaeRecipe:
    """The tactile autoencoder on every fingertip grid."""

    scale: float = 15.0  # newtons mapped to 1 (fingertip grip force is about 15 N)
    optional_features: tuple[str, ...] = ()
    name: str = "cae"
    features: tuple[str, ...] = ("observation.tactile.grid",)

    def build(self, episodes: Episodes, *, seed: int) -> torch.nn.Module:
        torch.manual_seed(seed)
        return TactileAutoencoder()

    def batch(self, episodes: Episodes, size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        grids = episodes.features["observation.tactile.grid"]
        frames = []
        for pick in torch.randint(len(grids), (size,), generator=generator).tolist():
            frames.append(grids[pick][int(torch.randint(len(grids[pick]), (1,), generator=generator))])
        return (pad_grid(torch.tensor(np.stack(frames)), scale=self.scale),)

    def loss(self, model, batch):
        return {"loss": model.loss(batch[0])}

    def config(self) -> dict[str, Any]:
        return {"scale": self.scale, "latent": 128}


RECIPES: dict[str, type] = {"lstm": LstmRecipe, "cae": CaeRecipe}


def recipe(name: str) -> Recipe:
    from flywheel.train.vla import PI0_RECIPES, VLA_RECIPES

    if name in RECIPES:
        return RECIPES[name]()
    known = ", ".join([*RECIPES, *VLA_RECIPES, *PI0_RECIPES])
    raise UsageError(f"unknown recipe {name!r}; available: {known}")
