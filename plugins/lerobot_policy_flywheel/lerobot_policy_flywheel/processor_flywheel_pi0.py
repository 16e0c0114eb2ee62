"""Pre/post-processing for flywheel_pi0: LeRobot's π0 pipeline (PaliGemma tokenizer) with Flywheel's
normalisation (floored statistics; the raw taxel grid left in newtons for the CAE encoder)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.pi0.processor_pi0 import Pi0NewLineProcessor
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, TokenizerProcessorStep

from lerobot_policy_flywheel.configuration_flywheel_pi0 import FlywheelPI0Config
from lerobot_policy_flywheel.processor_flywheel_vla import flywheel_pipelines

PALIGEMMA_TOKENIZER = "google/paligemma-3b-pt-224"  # the tokenizer LeRobot's π0 pipeline uses


def make_flywheel_pi0_pre_post_processors(
    config: FlywheelPI0Config, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    text = [
        Pi0NewLineProcessor(),  # PaliGemma's prompts end in a newline
        TokenizerProcessorStep(tokenizer_name=PALIGEMMA_TOKENIZER, max_length=config.tokenizer_max_length,
                               padding_side="right", padding="max_length"),
    ]
    return flywheel_pipelines(config, dataset_stats, text_steps=text)
