"""The learned methods' policy factories (the names are :mod:`marineformer.policies.catalog`'s).

``factory(cfg, num_envs, checkpoint)``: with a checkpoint (a run or checkpoint directory of
``marineformer train`` / ``distill``) the trained, deterministic policy, refused with
:class:`~marineformer.errors.CheckpointError` if its architecture or observation layout does not
match; without one, the method's shipped policy (:data:`~marineformer.policies.catalog.SHIPPED`,
under the repository's ``models/``), refused with a ``CheckpointError`` for a method that has none:
a learned method never runs an untrained network silently. :func:`untrained_policy` builds one on
purpose (for smoke tests and timing), its weights fixed by :data:`UNTRAINED_SEED`.
"""

from __future__ import annotations

from pathlib import Path

from marineformer.config import EnvConfig
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.policies.catalog import shipped_checkpoint
from marineformer.policies.checkpoints import MarineBatchPolicy, load_batch_policy
from marineformer.protocols import BatchPolicy

__all__ = ["UNTRAINED_SEED", "make_learned_policy", "untrained_policy"]

UNTRAINED_SEED = 0


def untrained_policy(arch: str, cfg: EnvConfig, num_envs: int) -> BatchPolicy:
    """An untrained network of ``arch`` (weights seeded by UNTRAINED_SEED): for smoke tests and timing."""
    return MarineBatchPolicy(
        build_actor_critic(NetworkConfig(arch=arch), cfg, seed=UNTRAINED_SEED), cfg, num_envs
    )


def make_learned_policy(
    arch: str, cfg: EnvConfig, num_envs: int, checkpoint: Path | None, method: str | None = None
) -> BatchPolicy:
    """The trained policy at ``checkpoint``, or without one ``method``'s shipped policy."""
    if checkpoint is None:
        checkpoint = shipped_checkpoint(method or "")
    return load_batch_policy(checkpoint, num_envs=num_envs, env_cfg=cfg, expect_arch=arch)
