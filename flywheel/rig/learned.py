"""Learned hand copilots in the rig: a trained blind LSTM policy (`--copilot lstm:POLICY[@vN]`) and a trained
hand VLA, π_hand, that sees the wrist camera and touch (`--copilot vla:POLICY[@vN]`)."""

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
        from flywheel.policies.registry import loading

        if card.get("recipe") != "lstm":
            raise UsageError(f"{policy_path}: a {card.get('recipe')!r} policy, not an lstm one")
        torch.set_num_threads(1)  # one rig per core: workers must not oversubscribe
        self.window = int(card["config"]["window"])
        self.residual = bool(card["config"].get("residual", False))  # targets relative to the measured joints
        self.model = LstmGraspPolicy(LstmPolicyConfig(**card["config"]["model"]))
        with loading(policy_path):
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


class VlaHandCopilot:
    """A `hand-vla` policy as the hand copilot: it reads the latest recorded frame (the features it was trained
    on: wrist image, state, tactile) and its hand action values become the actuated joints' targets, while the
    grasp is triggered; the hand opens otherwise (the policy does not see the trigger)."""

    rate_hz = RATE_HZ
    autonomous = True

    def __init__(self, version) -> None:
        from flywheel.rig.policy_driver import LeRobotPolicyDriver

        if version.card.get("recipe") != "hand-vla":
            raise UsageError(f"{version.label}: a {version.card.get('recipe')!r} policy; --copilot vla needs a "
                             f"hand-vla one (flywheel train hand-vla ...)")
        self.indices = list(version.card["config"]["action_indices"])
        self.driver = LeRobotPolicyDriver(version.path, label=version.label, instruction="")
        self.name = self.label = f"vla:{version.label}"
        self._checked = False

    def reset(self, embodiment: Embodiment) -> None:
        if len(embodiment.actuated) != len(self.indices):
            raise UsageError(f"copilot {self.label} drives {len(self.indices)} hand joints; the "
                             f"{embodiment.name} hand has {len(embodiment.actuated)} actuated")
        self.open = embodiment.open_pose()
        self.lower, self.upper = embodiment.limits()
        self.driver.reset(0)

    def act(self, view: HandView) -> np.ndarray:
        if view.grip < 0.5 or view.frame is None:
            self.driver.reset(0)  # a fresh chunk when the grasp is triggered again
            return self.open.copy()
        if not self._checked:
            self._check(view.frame)
        self.driver.instruction = view.task
        action = self.driver.act(view.frame)
        return np.clip(action[self.indices], self.lower, self.upper)

    def _check(self, frame: dict) -> None:
        """The session records what the policy was trained on (same features, shapes, camera size)."""
        features = self.driver.policy.config.input_features
        for key in self.driver.inputs:
            if key not in frame:
                raise UsageError(f"copilot {self.label} reads {key}, which this session does not record "
                                 f"(it records {', '.join(sorted(frame))})")
            wanted = tuple(features[key].shape) if key in features else None
            shape = np.shape(frame[key])
            if key.startswith("observation.images."):
                shape = (shape[2], shape[0], shape[1])
            if wanted is not None and tuple(shape) != wanted:
                raise UsageError(f"copilot {self.label} was trained on {key} of shape {list(wanted)}; this session "
                                 f"records {list(shape)} (another mode, hand or --resolution?)")
        self._checked = True


def vla_copilot_factory(policies_root: Path):
    """The `vla` entry of the copilot registry, resolving POLICY[@vN] in `policies_root`."""
    def make(argument: str | None) -> VlaHandCopilot:
        from flywheel.policies.registry import PolicyRegistry

        if not argument:
            raise UsageError("copilot vla needs a trained hand-vla policy: --copilot vla:NAME[@vN] "
                             "(flywheel policies list)")
        return VlaHandCopilot(PolicyRegistry(policies_root).resolve(argument))
    return make


def lstm_copilot_factory(policies_root: Path):
    """The `lstm` entry of the copilot registry, resolving POLICY[@vN] in `policies_root`."""
    def make(argument: str | None) -> LstmCopilot:
        from flywheel.policies.registry import PolicyRegistry

        if not argument:
            raise UsageError("copilot lstm needs a trained policy: --copilot lstm:NAME[@vN] (flywheel policies list)")
        version = PolicyRegistry(policies_root).resolve(argument)
        return LstmCopilot(version.path, version.card)
    return make
