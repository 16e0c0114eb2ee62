"""VLA recipes: the plugin's π0-style policy, built and fed by LeRobot's own factory, processors and dataset."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from flywheel.errors import UsageError
from flywheel.progress import progress_bar

VLA_RECIPES: dict[str, dict[str, Any]] = {"uni": {"ahfe": False}, "uni-ahfe": {"ahfe": True}}
PI0_RECIPES = ("pi0-uni", "pi0-uni-ahfe", "pi0-hand")
CPU_SIZE = {"chunk_size": 8, "n_action_steps": 4, "dim": 96, "heads": 4, "layers": 2, "image_size": 48}


def pi0_unavailable(name: str) -> UsageError:
    """The one-line answer for π0 recipes: what is missing here and what to install where."""
    try:
        import transformers.models.siglip.check  # noqa: F401 - present only in lerobot[pi]'s patched transformers
    except ImportError:
        return UsageError(f"recipe {name!r} needs LeRobot's π0, which needs the patched transformers of "
                          "`pip install 'lerobot[pi]==0.4.4'` and π0 weights (e.g. lerobot/pi0_base) on a GPU "
                          "machine; neither is available here — use 'uni' or 'uni-ahfe' on CPU")
    return UsageError(f"recipe {name!r} is not implemented yet; 'uni' and 'uni-ahfe' are")


VALIDATION_FRACTION = 0.1


@dataclass(frozen=True)
class VlaRun:
    policy: Any
    preprocess: Any
    postprocess: Any
    losses: list[dict[str, float]]
    validation: float | None


def train_vla(root: Path, name: str, *, steps: int, batch_size: int, seed: int, device: str,
              progress: bool = False) -> VlaRun:
    """Train recipe `name` on the dataset folder `root` from a fresh initialisation."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    if "flywheel_vla" not in PreTrainedConfig.get_known_choices():
        raise UsageError("the LeRobot plugin lerobot_policy_flywheel is not installed; "
                         "pip install -e plugins/lerobot_policy_flywheel")
    config = PreTrainedConfig.get_choice_class("flywheel_vla")(device=device, push_to_hub=False, **CPU_SIZE,
                                                              **VLA_RECIPES[name])
    meta = LeRobotDatasetMetadata("flywheel/train", root=root)
    torch.manual_seed(seed)
    policy = make_policy(config, ds_meta=meta)
    preprocess, postprocess = make_pre_post_processors(config, dataset_stats=meta.stats)
    order = torch.randperm(meta.total_episodes, generator=torch.Generator().manual_seed(seed)).tolist()
    held = sorted(order[: int(meta.total_episodes * VALIDATION_FRACTION)])
    chunk = {"action": [i / meta.fps for i in range(config.chunk_size)]}
    dataset = LeRobotDataset("flywheel/train", root=root, video_backend="pyav", delta_timestamps=chunk,
                             episodes=sorted(order[len(held):]))
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, drop_last=False,
                                         generator=torch.Generator().manual_seed(seed))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=config.optimizer_lr,
                                  weight_decay=config.optimizer_weight_decay)
    losses: list[dict[str, float]] = []
    policy.train()
    with progress_bar(total=steps, description=f"training {name}", enabled=progress, unit="step") as advance:
        while len(losses) < steps:
            for batch in loader:
                loss, info = policy.forward(preprocess(batch))
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                losses.append(info)
                advance(1)
                if len(losses) == steps:
                    break
    validation = None
    if held:
        held_out = LeRobotDataset("flywheel/train", root=root, video_backend="pyav", delta_timestamps=chunk,
                                  episodes=held)
        validation = _validation_loss(policy, preprocess, held_out, batch_size=batch_size, seed=seed)
    return VlaRun(policy, preprocess, postprocess, losses, validation)


def _validation_loss(policy, preprocess, dataset, *, batch_size: int, seed: int, batches: int = 8) -> float:
    """Mean flow-matching loss over held-out episodes (noise and times drawn from a fixed seed)."""
    policy.eval()
    torch.manual_seed(seed)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    with torch.no_grad():
        values = [float(policy.forward(preprocess(batch))[0]) for _, batch in zip(range(batches), loader)]
    return sum(values) / len(values)
