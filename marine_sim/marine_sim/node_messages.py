"""The messages of one simulator step, built from a :class:`~marine_sim.core.StepPayload`."""

from __future__ import annotations

from typing import Any

from marine_sim.core import StepPayload
from marineformer.contract import codecs, topics

__all__ = ["step_messages", "goal_message"]


def step_messages(p: StepPayload, stamp_ns: int, cfg: Any) -> list[tuple[str, Any]]:
    """(relative topic name, message) of every sensor topic for one step, all stamped ``stamp_ns``."""
    s = cfg.sensors
    return [
        (topics.ODOM, codecs.encode_odom(stamp_ns, p.position, p.theta, p.velocity, p.yaw_rate)),
        (topics.WATER_SPEED, codecs.encode_water_speed(stamp_ns, p.water_speed)),
        (topics.SONAR, codecs.encode_sonar(stamp_ns, p.so, s.sonar_range, s.sonar_fov, cfg.world.dt)),
        (topics.OBSTACLES, codecs.encode_obstacles(stamp_ns, p.obstacles, p.obstacle_ids, p.predictions)),
        (topics.FLOW, codecs.encode_flow(stamp_ns, p.cf, s.flow_extent)),
    ]


def goal_message(p: StepPayload, stamp_ns: int) -> Any:
    return codecs.encode_goal(stamp_ns, p.goal)
