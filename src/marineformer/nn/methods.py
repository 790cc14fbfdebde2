"""Registers the learned methods with :mod:`marineformer.policies`.

============  ==============  ==================================================
method        network arch    Table I row
============  ==============  ==================================================
``mf-ppo``    marineformer    MF-PPO
``ppo-gru``   gru             PPO+GRU
``mlp-ppo``   mlp             (a memoryless MLP baseline, not in the paper)
``mf-dagger`` marineformer    (DAgger from the privileged planner, not in the paper)
``gru-dagger`` gru            (the same with the GRU core)
``mlp-dagger`` mlp            (the same with the MLP)
============  ==============  ==================================================

A method name only picks the network a checkpoint must hold; the ``*-dagger``
names load ``marineformer distill`` students (:mod:`marineformer.distillation`).

``factory(cfg, num_envs, checkpoint)``: with a checkpoint (a run or checkpoint
directory of ``marineformer train``) the trained, deterministic policy, refused
with :class:`~marineformer.errors.CheckpointError` if its architecture or
observation layout does not match; without one an *untrained* network whose
weights are fixed by :data:`UNTRAINED_SEED` (for smoke tests and timing).
"""

from __future__ import annotations

from pathlib import Path

from marineformer.config import EnvConfig
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.policies import BatchPolicy, register_method

__all__ = ["UNTRAINED_SEED", "METHOD_ARCH", "make_learned_policy"]

UNTRAINED_SEED = 0
METHOD_ARCH = {
    "mf-ppo": "marineformer",
    "ppo-gru": "gru",
    "mlp-ppo": "mlp",
    "mf-dagger": "marineformer",
    "gru-dagger": "gru",
    "mlp-dagger": "mlp",
}


def make_learned_policy(arch: str, cfg: EnvConfig, num_envs: int, checkpoint: Path | None) -> BatchPolicy:
    from marineformer.policy import MarineBatchPolicy, load_batch_policy

    if checkpoint is None:
        net = build_actor_critic(NetworkConfig(arch=arch), cfg, seed=UNTRAINED_SEED)
        return MarineBatchPolicy(net, cfg, num_envs)
    return load_batch_policy(checkpoint, num_envs=num_envs, env_cfg=cfg, expect_arch=arch)


def _factory(arch: str):  # noqa: ANN202 - a PolicyFactory
    def factory(cfg: EnvConfig, num_envs: int, checkpoint: Path | None) -> BatchPolicy:
        return make_learned_policy(arch, cfg, num_envs, checkpoint)

    return factory


for _name, _arch in METHOD_ARCH.items():
    register_method(_name, _factory(_arch))
