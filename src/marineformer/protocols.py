"""The batched policy protocol: what every method that drives the envs implements.

It sits in the bottom layers (docs/architecture.md) beside :mod:`marineformer.spaces`, the layout it
maps from and to, so that every layer that takes or wraps a policy (the MPC's shield in
``baselines/``, the learned methods and the registry in ``policies/``, the evaluation) imports it from
below. :mod:`marineformer.policies.registry` re-exports it under its old name.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["BatchPolicy"]


@runtime_checkable
class BatchPolicy(Protocol):
    """Deterministic batched controller over the env's observations.

    It maps a batch of observations (the dict layout of :mod:`marineformer.spaces`, leading axis
    ``num_envs``) to a batch of actions, and keeps whatever per-env history it needs, cleared by
    ``reset``. The evaluation CLI, the ROS policy node and the bag replay run every method through it.
    """

    def reset(self, env_mask: np.ndarray) -> None:
        """Clear the history of the envs where ``env_mask`` (bool, (E,)) is set."""

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Return actions (E, 2) float32 within the action limits."""
