"""Learned hand copilots in the rig: a trained blind LSTM policy (`--copilot lstm:POLICY[@vN]`)."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from flywheel.errors import UsageError
from flywheel.rig.copilots import HandView
from flywheel.rig.embodiment import Embodiment

RATE_HZ = 30.0  # the rate the rig records, so the rate its training windows were sampled at


class LstmCopilot:
    """Rolls the trained LSTM over the last `window` steps of x_t = [q_hand, tau_hand, f_tac] while the grasp is
    triggered (it was trained on triggered spans); opens the hand otherwise."""

    name = "lstm"
    rate_hz = RATE_HZ
    autonomous = True

    def __init__(self, policy_path: Path, card: dict) -> None:
        import torch
        from safetensors.torch import load_file

        from flywheel.policies.lstm import LstmGraspPolicy, LstmPolicyConfig

        if card.get("recipe") != "lstm":
            raise UsageError(f"{policy_path}: a {card.get('recipe')!r} policy, not an lstm one")
        torch.set_num_threads(1)  # one rig per core: workers must not oversubscribe
        self.window = int(card["config"]["window"])
        self.residual = bool(card["config"].get("residual", False))  # targets relative to the measured joints
        self.model = LstmGraspPolicy(LstmPolicyConfig(**card["config"]["model"]))
        weights = load_file(str(policy_path / "model.safetensors"))
        for name in ("input_mean", "input_std"):
            self.model.register_buffer(name, weights[name])
        self.model.load_state_dict(weights)
        self.model.eval()
        self.name = self.label = f"lstm:{card.get('name')}@{card.get('version')}"  # recorded in episode metadata

    def reset(self, embodiment: Embodiment) -> None:
        if len(embodiment.actuated) != self.model.config.action_dim:
            raise UsageError(f"copilot {self.label} drives {self.model.config.action_dim} hand joints; the "
                             f"{embodiment.name} hand has {len(embodiment.actuated)} actuated")
        self.open = embodiment.open_pose()
        self.lower, self.upper = embodiment.limits()
        self.history: deque[np.ndarray] = deque(maxlen=self.window)

    def act(self, view: HandView) -> np.ndarray:
        import torch

        if view.grip < 0.5:
            self.history.clear()
            return self.open.copy()
        self.history.append(np.concatenate([view.q_all, view.torque, view.tactile_force.reshape(-1)]))
        window = torch.tensor(np.stack(self.history), dtype=torch.float32)[None]
        with torch.no_grad():
            actions, _ = self.model((window - self.model.input_mean) / self.model.input_std)
        target = actions[0, -1].numpy().astype(np.float64) + (view.q_all if self.residual else 0.0)
        return np.clip(target, self.lower, self.upper)


def lstm_copilot_factory(policies_root: Path):
    """The `lstm` entry of the copilot registry, resolving POLICY[@vN] in `policies_root`."""
    def make(argument: str | None) -> LstmCopilot:
        from flywheel.policies.registry import PolicyRegistry

        if not argument:
            raise UsageError("copilot lstm needs a trained policy: --copilot lstm:NAME[@vN] (flywheel policies list)")
        version = PolicyRegistry(policies_root).resolve(argument)
        return LstmCopilot(version.path, version.card)
    return make
