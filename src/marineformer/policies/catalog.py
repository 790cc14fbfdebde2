"""Every method name: the algorithm that trains it, the network it holds, its shipped directory.

============  ==============  ===========  ==================================================
method        network arch    algorithm    Table I row
============  ==============  ===========  ==================================================
``mf-ppo``    marineformer    ppo          MF-PPO
``ppo-gru``   gru             ppo          PPO+GRU
``mlp-ppo``   mlp             ppo          (a memoryless MLP baseline, not in the paper)
``mf-dagger`` marineformer    distill      (DAgger from the planner, not in the paper)
``gru-dagger`` gru            distill      (the same with the GRU core)
``mlp-dagger`` mlp            distill      (the same with the MLP)
``mf-sac``    marineformer    sac          MF-SAC (``marineformer train --algo sac``)
``mf-td3``    marineformer    td3          MF-TD3 (``marineformer train --algo td3``)
``m-dqn``     lin             dqn          M-DQN (Lin et al.; ``train --algo dqn --arch lin``)
``m-a-iqn``   lin             iqn          M-A-IQN (``--algo iqn``)
``m-ac-iqn``  lin             aciqn        M-AC-IQN (``--algo aciqn``)
``m-sac``     lin             sac          M-SAC (``--algo sac --arch lin``)
``*-vel``     lin             (as above)   the same "+ velocity" (the flow grid in the input)
============  ==============  ===========  ==================================================

The classical methods (:data:`CLASSICAL`: apf, orca, mpc) hold no network.
:func:`method_of` names what a trainer's run is (every trainer records it in its checkpoints);
:data:`METHOD_ARCH` the learned methods ``marineformer eval`` and the nodes load, and the network a
checkpoint of each must hold; :data:`SHIPPED` the directory of ``models/`` a learned method stands
for without a checkpoint; :data:`DEFAULT_POLICY` the default policy. Nothing here imports a network.
"""

from __future__ import annotations

from pathlib import Path

from marineformer.errors import CheckpointError, ConfigError

__all__ = [
    "MODELS_DIR",
    "DEFAULT_POLICY",
    "CLASSICAL",
    "METHOD_ARCH",
    "SHIPPED",
    "PPO_METHODS",
    "DISTILL_METHODS",
    "LIN_METHODS",
    "method_of",
    "shipped_checkpoint",
]

MODELS_DIR = Path(__file__).resolve().parents[3] / "models"  # the repository's shipped policies
# the default policy (the demo, policy_node's model:=default, bag-eval --policy default,
# load_policy("default")): the best MarineFormer on the validation sets
DEFAULT_POLICY = "mf-dagger-long"

CLASSICAL = ("apf", "orca", "mpc")
# the method of a run, by trainer and network
PPO_METHODS = {"marineformer": "mf-ppo", "gru": "ppo-gru", "mlp": "mlp-ppo", "lin": "lin-ppo"}
DISTILL_METHODS = {"marineformer": "mf-dagger", "gru": "gru-dagger", "mlp": "mlp-dagger"}
LIN_METHODS = {"dqn": "m-dqn", "iqn": "m-a-iqn", "aciqn": "m-ac-iqn", "sac": "m-sac"}  # Lin et al.'s network
_ARCH_PREFIX = {"marineformer": "mf", "gru": "gru", "mlp": "mlp"}  # the off-policy algorithms' others

# the learned methods that eval, the nodes and load_policy know, and the network each holds
METHOD_ARCH = {
    **{PPO_METHODS[a]: a for a in ("marineformer", "gru", "mlp")},
    **{m: a for a, m in DISTILL_METHODS.items()},
    "mf-sac": "marineformer",
    "mf-td3": "marineformer",
    **{f"{m}{v}": "lin" for m in LIN_METHODS.values() for v in ("", "-vel")},
}
# the shipped policy a learned method name stands for without a checkpoint (a directory of MODELS_DIR).
# mf-dagger: the best MarineFormer student on the validation sets (docs/models.md)
SHIPPED = {
    "mf-ppo": "mf-ppo",
    "ppo-gru": "ppo-gru",
    "mf-dagger": DEFAULT_POLICY,
    "mf-sac": "mf-sac",
    "mf-td3": "mf-td3",
    **{f"{m}{v}": f"{m}{v}" for m in LIN_METHODS.values() for v in ("", "-vel")},
}


def method_of(algo: str, arch: str, no_flow: bool = False) -> str:
    """The method name of a run of ``algo`` (ppo, distill, or an off-policy one) training ``arch``;
    ``no_flow``: Lin et al.'s network without the flow grid (the "+ velocity" variants have it)."""
    if algo == "ppo":
        return PPO_METHODS[arch]
    if algo == "distill":
        return DISTILL_METHODS[arch]
    if arch == "lin":
        if algo not in LIN_METHODS:
            raise ConfigError(f"network.arch='lin' runs {sorted(LIN_METHODS)}, not {algo!r}")
        return LIN_METHODS[algo] + ("" if no_flow else "-vel")
    return f"{_ARCH_PREFIX[arch]}-{algo}"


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
