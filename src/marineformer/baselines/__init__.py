"""Classical baselines (docs/spec.md §8): APF, ORCA and the sensor-only MPC, acting on observations."""

from __future__ import annotations

from marineformer.baselines.apf import APFParams, APFPolicy
from marineformer.baselines.mpc import MPCParams, MPCPolicy, ShieldedPolicy
from marineformer.baselines.orca_policy import ORCAParams, ORCAPolicy
from marineformer.registry import register_method

__all__ = ["APFPolicy", "APFParams", "MPCParams", "MPCPolicy", "ORCAPolicy", "ORCAParams", "ShieldedPolicy"]

register_method("apf", lambda cfg, n, ckpt: APFPolicy(cfg, n))
register_method("orca", lambda cfg, n, ckpt: ORCAPolicy(cfg, n))
register_method("mpc", lambda cfg, n, ckpt: MPCPolicy(cfg, n))
