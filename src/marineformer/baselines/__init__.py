"""Classical baselines (SPEC §8): APF and ORCA controllers acting on observations."""

from __future__ import annotations

from marineformer.baselines.apf import APFParams, APFPolicy
from marineformer.baselines.orca_policy import ORCAParams, ORCAPolicy
from marineformer.policies import register_method

__all__ = ["APFPolicy", "APFParams", "ORCAPolicy", "ORCAParams"]

register_method("apf", lambda cfg, n, ckpt: APFPolicy(cfg, n))
register_method("orca", lambda cfg, n, ckpt: ORCAPolicy(cfg, n))
