"""Pieces shared by the learners: rollout storage and action distributions."""

from __future__ import annotations

from marineformer.algos.common.buffers import RolloutBatch, RolloutBuffer, compute_gae
from marineformer.algos.common.distributions import DiagGaussian, scale_action, unscale_action

__all__ = ["RolloutBatch", "RolloutBuffer", "compute_gae", "DiagGaussian", "scale_action", "unscale_action"]
