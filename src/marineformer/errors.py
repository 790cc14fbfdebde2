"""Exceptions of the core. Each message says what was wrong and what to do next."""

from __future__ import annotations

__all__ = [
    "MarineFormerError",
    "ConfigError",
    "SceneGenerationError",
    "ActionError",
    "CheckpointError",
    "ObservationError",
    "RunInterrupted",
]


class MarineFormerError(Exception):
    """Base class of every error the core raises on bad input."""


class ConfigError(MarineFormerError, ValueError):
    """A config value is out of its allowed range; the message names the field."""


class SceneGenerationError(MarineFormerError, RuntimeError):
    """The scene sampler could not satisfy the placement rules within its bounded tries."""


class ActionError(MarineFormerError, ValueError):
    """An action is NaN/inf or has the wrong shape; the state was left unchanged."""


class CheckpointError(MarineFormerError, ValueError):
    """A checkpoint is missing, malformed, or does not match the expected config/shapes."""


class ObservationError(MarineFormerError, ValueError):
    """An observation lacks a key, has the wrong shape or holds NaN/inf; the message names the field."""


class RunInterrupted(MarineFormerError):
    """A run was stopped by Ctrl-C (SIGINT) after saving a checkpoint; the message says how to continue."""
