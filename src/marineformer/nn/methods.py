"""Registers the learned methods with :mod:`marineformer.registry`.

============  ==============  ==================================================
method        network arch    Table I row
============  ==============  ==================================================
``mf-ppo``    marineformer    MF-PPO
``ppo-gru``   gru             PPO+GRU
``mlp-ppo``   mlp             (a memoryless MLP baseline, not in the paper)
``mf-dagger`` marineformer    (DAgger from the privileged planner, not in the paper)
``gru-dagger`` gru            (the same with the GRU core)
``mlp-dagger`` mlp            (the same with the MLP)
``mf-sac``    marineformer    MF-SAC (``marineformer train --algo sac``)
``mf-td3``    marineformer    MF-TD3 (``marineformer train --algo td3``)
``m-dqn``     lin             M-DQN (Lin et al.; ``train --algo dqn --arch lin``)
``m-a-iqn``   lin             M-A-IQN (``--algo iqn``)
``m-ac-iqn``  lin             M-AC-IQN (``--algo aciqn``)
``m-sac``     lin             M-SAC (``--algo sac --arch lin``)
``*-vel``     lin             the same "+ velocity" (the flow grid in the input)
============  ==============  ==================================================

A method name only picks the network a checkpoint must hold; the ``*-dagger``
names load ``marineformer distill`` students (:mod:`marineformer.distillation`).

``factory(cfg, num_envs, checkpoint)``: with a checkpoint (a run or checkpoint
directory of ``marineformer train``) the trained, deterministic policy, refused
with :class:`~marineformer.errors.CheckpointError` if its architecture or
observation layout does not match; without one, the method's shipped policy
(:data:`SHIPPED`, under the repository's ``models/``), refused with a
``CheckpointError`` for a method that has none: a learned method never runs an
untrained network silently. :func:`untrained_policy` builds one on purpose (for
smoke tests and timing), its weights fixed by :data:`UNTRAINED_SEED`.
"""

from __future__ import annotations

from pathlib import Path

from marineformer.config import EnvConfig
from marineformer.errors import CheckpointError
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.registry import BatchPolicy, register_method

__all__ = [
    "UNTRAINED_SEED",
    "METHOD_ARCH",
    "SHIPPED",
    "DEFAULT_POLICY",
    "MODELS_DIR",
    "make_learned_policy",
    "shipped_checkpoint",
    "untrained_policy",
]

MODELS_DIR = Path(__file__).resolve().parents[3] / "models"  # the repository's shipped policies
# the shipped policy a learned method name stands for without a checkpoint (a directory of MODELS_DIR).
# mf-dagger: the best MarineFormer student on the validation sets (README, "How policies ... are chosen")
SHIPPED = {
    "mf-ppo": "mf-ppo",
    "ppo-gru": "ppo-gru",
    "mf-dagger": "mf-dagger5",
    "mf-sac": "mf-sac",
    "mf-td3": "mf-td3",
    **{f"{m}{v}": f"{m}{v}" for m in ("m-dqn", "m-a-iqn", "m-ac-iqn", "m-sac") for v in ("", "-vel")},
}
# the default policy (the demo, policy_node's model:=default, bag-eval --policy default,
# load_policy("default")): the best MarineFormer on the validation sets
DEFAULT_POLICY = "mf-dagger5"

UNTRAINED_SEED = 0
METHOD_ARCH = {
    "mf-ppo": "marineformer",
    "ppo-gru": "gru",
    "mlp-ppo": "mlp",
    "mf-dagger": "marineformer",
    "gru-dagger": "gru",
    "mlp-dagger": "mlp",
    "mf-sac": "marineformer",
    "mf-td3": "marineformer",
    **{f"{m}{v}": "lin" for m in ("m-dqn", "m-a-iqn", "m-ac-iqn", "m-sac") for v in ("", "-vel")},
}


def shipped_checkpoint(method: str) -> Path:
    """The shipped policy directory of a learned ``method``; CheckpointError if it has none."""
    name = SHIPPED.get(method)
    path = MODELS_DIR / name if name is not None else None
    if path is None or not (path / "config.json").is_file():
        have = (
            ", ".join(m for m, d in SHIPPED.items() if (MODELS_DIR / d / "config.json").is_file()) or "none"
        )
        raise CheckpointError(
            f"method {method!r} has no shipped policy (shipped: {have}): give a checkpoint directory "
            "(--checkpoint DIR, or model:=DIR for the ROS node)"
        )
    return path


def untrained_policy(arch: str, cfg: EnvConfig, num_envs: int) -> BatchPolicy:
    """An untrained network of ``arch`` (weights seeded by UNTRAINED_SEED): for smoke tests and timing."""
    from marineformer.checkpoints import MarineBatchPolicy

    return MarineBatchPolicy(
        build_actor_critic(NetworkConfig(arch=arch), cfg, seed=UNTRAINED_SEED), cfg, num_envs
    )


def make_learned_policy(
    arch: str, cfg: EnvConfig, num_envs: int, checkpoint: Path | None, method: str | None = None
) -> BatchPolicy:
    """The trained policy at ``checkpoint``, or without one ``method``'s shipped policy."""
    from marineformer.checkpoints import load_batch_policy

    if checkpoint is None:
        checkpoint = shipped_checkpoint(method or "")
    return load_batch_policy(checkpoint, num_envs=num_envs, env_cfg=cfg, expect_arch=arch)


def _factory(method: str, arch: str):  # noqa: ANN202 - a PolicyFactory
    def factory(cfg: EnvConfig, num_envs: int, checkpoint: Path | None) -> BatchPolicy:
        return make_learned_policy(arch, cfg, num_envs, checkpoint, method)

    return factory


for _name, _arch in METHOD_ARCH.items():
    register_method(_name, _factory(_name, _arch))
