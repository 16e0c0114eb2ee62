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

    def build(self, episodes: Episodes, *, seed: int) -> torch.nn.Module: ...

    def batch(self, episodes: Episodes, size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]: ...

    def loss(self, model: torch.nn.Module, batch: tuple[torch.Tensor, ...]) -> dict[str, torch.Tensor]: ...

    def config(self) -> dict[str, Any]: ...


@dataclass
class LstmRecipe:
    """The blind LSTM copilot: [q_hand, tau_hand, f_tac] windows -> hand joint targets."""

    window: int = 16
    name: str = "lstm"
    features: tuple[str, ...] = ("observation.state", "observation.effort", "observation.tactile.force", "action")

    def _inputs(self, episodes: Episodes, index: int) -> tuple[np.ndarray, np.ndarray]:
        state, effort, force, action = (episodes.features[f][index] for f in self.features)
        return (np.concatenate([state[:, HAND], effort, force.reshape(len(force), -1)], axis=1), action[:, HAND])

    def build(self, episodes: Episodes, *, seed: int) -> torch.nn.Module:
        usable = [i for i in range(len(episodes)) if len(episodes.features["action"][i]) >= self.window]
        if not usable:
            raise UsageError(f"no episode has {self.window} frames, the LSTM window; record longer episodes")
        inputs = np.concatenate([self._inputs(episodes, i)[0] for i in usable])
        self._mean, self._std = inputs.mean(0), inputs.std(0) + 1e-6
        torch.manual_seed(seed)
        model = LstmGraspPolicy(LstmPolicyConfig())
        model.register_buffer("input_mean", torch.tensor(self._mean))
        model.register_buffer("input_std", torch.tensor(self._std))
        return model

    def batch(self, episodes: Episodes, size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        usable = [i for i in range(len(episodes)) if len(episodes.features["action"][i]) >= self.window]
        windows, targets = [], []
        for pick in torch.randint(len(usable), (size,), generator=generator).tolist():
            inputs, actions = self._inputs(episodes, usable[pick])
            start = int(torch.randint(len(actions) - self.window + 1, (1,), generator=generator))
            windows.append(inputs[start:start + self.window])
            targets.append(actions[start:start + self.window])
        return torch.tensor(np.stack(windows)), torch.tensor(np.stack(targets))

    def loss(self, model, batch):
        windows, targets = batch
        return model.loss((windows - model.input_mean) / model.input_std, targets)

    def config(self) -> dict[str, Any]:
        return {"window": self.window, "model": asdict(LstmPolicyConfig())}


@dataclass
class CaeRecipe:
    """The tactile autoencoder on every fingertip grid."""

    scale: float = 15.0  # newtons mapped to 1 (fingertip grip force is about 15 N)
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
PLANNED = ("hand-vla",)


def recipe(name: str) -> Recipe:
    from flywheel.train.vla import PI0_RECIPES, VLA_RECIPES, pi0_unavailable

    if name in RECIPES:
        return RECIPES[name]()
    if name in PI0_RECIPES:
        raise pi0_unavailable(name)
    known = ", ".join([*RECIPES, *VLA_RECIPES])
    if name in PLANNED:
        raise UsageError(f"recipe {name!r} is not implemented yet (available: {known})")
    raise UsageError(f"unknown recipe {name!r}; available: {known}")
