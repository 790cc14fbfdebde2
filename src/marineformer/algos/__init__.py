"""Reinforcement-learning algorithms (stable-baselines3 layout: ``common/`` + one module each)."""

from __future__ import annotations

from marineformer.algos.ppo import PPO, PPOConfig, RolloutStats

__all__ = ["PPO", "PPOConfig", "RolloutStats"]
