"""Pre/post-processing pipelines for flywheel_vla, as LeRobot builds them for its own policies."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from flywheel.policies.relative import share_state_statistics
from lerobot_policy_flywheel.configuration_flywheel_vla import TACTILE_GRID, FlywheelVLAConfig


MIN_STD = 1e-2  # radians, newtons: a feature (nearly) constant in the training data must not blow up


def floored_stats(stats: dict[str, dict[str, Any]] | None) -> dict[str, dict[str, Any]] | None:
    """`stats` with every standard deviation at least MIN_STD.

    A joint that barely moved in the demonstrations (a wrist held still) has a standard deviation of 1e-5;
    mean/std normalisation then turns any other value into 1e5 and the flow-matching loss explodes.
    """
    if stats is None:
        return None
    floored = {}
    for key, values in stats.items():
        values = dict(values)
        if "std" in values:
            std = values["std"]
            values["std"] = torch.clamp(std, min=MIN_STD) if isinstance(std, torch.Tensor) else np.maximum(std, MIN_STD)
        floored[key] = values
    return floored


def prepared_stats(config, dataset_stats: dict[str, dict[str, Any]] | None) -> dict[str, dict[str, Any]] | None:
    """The statistics a Flywheel policy normalises with: floored, and shared by relative actions and their state."""
    dataset_stats = floored_stats(dataset_stats)
    reference = getattr(config, "action_reference", None)
    if dataset_stats is not None and reference is not None:
        # a referenced action value is normalised like its state value, so their difference is meaningful
        dataset_stats = share_state_statistics(dataset_stats, reference)
    return dataset_stats


def input_normalizer(config, stats: dict[str, dict[str, Any]] | None) -> NormalizerProcessorStep:
    """Every input and the action normalised, except the raw taxel grid: it reaches the CAE encoder in newtons
    (the encoder scales them as it was trained to)."""
    return NormalizerProcessorStep(features={**config.input_features, **config.output_features},
                                   norm_map=config.normalization_mapping, stats=stats, device=config.device,
                                   normalize_observation_keys={k for k in config.input_features if k != TACTILE_GRID})


def output_pipeline(config, stats: dict[str, dict[str, Any]] | None) -> PolicyProcessorPipeline[PolicyAction, PolicyAction]:
    steps = [UnnormalizerProcessorStep(features=config.output_features, norm_map=config.normalization_mapping,
                                       stats=stats),
             DeviceProcessorStep(device="cpu")]
    return PolicyProcessorPipeline[PolicyAction, PolicyAction](steps=steps, name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
                                                               to_transition=policy_action_to_transition,
                                                               to_output=transition_to_policy_action)


def flywheel_pipelines(config, dataset_stats: dict[str, dict[str, torch.Tensor]] | None, *, text_steps=()
                       ) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
                                  PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    """A Flywheel policy's (pre, post) pipelines: batch, `text_steps` (a tokenizer), device, Flywheel's
    normalisation; unnormalised actions back on the CPU."""
    stats = prepared_stats(config, dataset_stats)
    before = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        *text_steps,
        DeviceProcessorStep(device=config.device),
        input_normalizer(config, stats),
    ]
    return (
        PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](steps=before, name=POLICY_PREPROCESSOR_DEFAULT_NAME),
        output_pipeline(config, stats),
    )


def make_flywheel_vla_pre_post_processors(
    config: FlywheelVLAConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return flywheel_pipelines(config, dataset_stats)
