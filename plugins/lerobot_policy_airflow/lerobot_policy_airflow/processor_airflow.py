"""The airflow policy's pre/post-processors: LeRobot's default policy pipeline (`make_default_pre_post_processors`).

Preprocessor: rename (none), add a batch dimension, move to ``config.device``, normalize (``normalization_mapping``:
images as they are, float in [0, 1]; state and action MEAN_STD with the dataset's statistics). The ``task`` strings
pass through as complementary data; the policy embeds them itself. Postprocessor: unnormalize the action, move to
the CPU. Saved with a checkpoint as ``policy_preprocessor.json`` / ``policy_postprocessor.json``.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from lerobot_policy_airflow.configuration_airflow import AirflowConfig


def make_airflow_pre_post_processors(
    config: AirflowConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    """(preprocessor, postprocessor) of ``config`` with ``dataset_stats`` (module docstring)."""
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
