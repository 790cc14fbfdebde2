"""The registry of named methods: each builds a :class:`~marineformer.protocols.BatchPolicy`.

Every method the evaluation CLI, the ROS policy node and the bag replay can run implements the
batched policy protocol, :class:`marineformer.protocols.BatchPolicy` (re-exported here as
``BatchPolicy``, the name it had when it lived in this module): it maps a batch of observations
(the dict layout of :mod:`marineformer.spaces`, leading axis ``num_envs``) to a batch of actions,
and keeps whatever per-env history it needs, cleared by ``reset``. The protocol lives below the
baselines, which take and wrap policies (the MPC's shield), so that they need not import this
module, which imports them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.policies.catalog import CLASSICAL, METHOD_ARCH
from marineformer.protocols import BatchPolicy

__all__ = ["BatchPolicy", "register_method", "make_policy", "available_methods"]


# factory(cfg, num_envs, checkpoint) -> BatchPolicy
PolicyFactory = Callable[[EnvConfig, int, "Path | None"], BatchPolicy]
_REGISTRY: dict[str, PolicyFactory] = {}


def register_method(name: str, factory: PolicyFactory) -> None:
    _REGISTRY[name] = factory


def _load_registry() -> None:
    """Register the catalogue's methods (once): the classical baselines and every learned method."""
    if _REGISTRY.keys() >= set(METHOD_ARCH) | set(CLASSICAL):
        return
    from marineformer.baselines import APFPolicy, MPCPolicy, ORCAPolicy
    from marineformer.policies.methods import make_learned_policy

    register_method("apf", lambda cfg, n, ckpt: APFPolicy(cfg, n))
    register_method("orca", lambda cfg, n, ckpt: ORCAPolicy(cfg, n))
    register_method("mpc", lambda cfg, n, ckpt: MPCPolicy(cfg, n))

    def learned(method: str, arch: str) -> PolicyFactory:
        return lambda cfg, n, ckpt: make_learned_policy(arch, cfg, n, ckpt, method)

    for name, arch in METHOD_ARCH.items():
        register_method(name, learned(name, arch))


def available_methods() -> list[str]:
    _load_registry()
    return sorted(_REGISTRY)


def make_policy(
    name: str, cfg: EnvConfig, num_envs: int, checkpoint: Path | str | None = None
) -> BatchPolicy:
    """Build the named method's batched policy (``checkpoint`` for learned ones)."""
    _load_registry()
    if name not in _REGISTRY:
        raise ConfigError(f"unknown method {name!r}: choose one of {sorted(_REGISTRY)}")
    return _REGISTRY[name](cfg, num_envs, Path(checkpoint) if checkpoint is not None else None)
