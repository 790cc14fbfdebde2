"""Neural networks: the MarineFormer backbone, its GRU/MLP variants and the actor-critic."""

from __future__ import annotations

from marineformer.nn.marineformer import (
    ActorCritic,
    Backbone,
    MemoryState,
    NetworkConfig,
    RunningNorm,
    build_actor_critic,
    masked_attention,
)

__all__ = [
    "ActorCritic",
    "Backbone",
    "MemoryState",
    "NetworkConfig",
    "RunningNorm",
    "build_actor_critic",
    "masked_attention",
]
