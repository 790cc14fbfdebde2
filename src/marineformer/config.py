"""Frozen configuration dataclasses: the single source of every default.

Every value pinned by ``docs/spec.md`` (world, flow, obstacles, sensors, reward, test
sets) is a default here. The scalar env, the vector env, the CLI and the ROS
nodes' declared parameters all read these classes; no physics constant is a
literal elsewhere. ``validate()`` on each class raises
:class:`marineformer.errors.ConfigError` naming the field and its allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from marineformer.errors import ConfigError

__all__ = [
    "WorldConfig",
    "FlowConfig",
    "OrcaConfig",
    "ObstacleConfig",
    "SensorConfig",
    "RewardConfig",
    "EnvConfig",
    "TEST_SETS",
    "DENSITY_SWEEP",
    "VALIDATION_SETS",
    "EVAL_SETS",
    "env_config_for",
]


def _check(cond: bool, name: str, allowed: str, value: Any) -> None:
    if not cond:
        raise ConfigError(f"{name}={value!r} is invalid: allowed {allowed}")


def _check_range(name: str, lo_hi: tuple[float, float], lower: float = 0.0) -> None:
    lo, hi = lo_hi
    _check(
        math.isfinite(lo) and math.isfinite(hi) and lower <= lo <= hi,
        name,
        f"a finite (low, high) pair with {lower} <= low <= high",
        lo_hi,
    )


@dataclass(frozen=True)
class WorldConfig:
    """Arena, episode and USV kinematics (docs/spec.md §1–2). Units: m, s, rad."""

    arena_half: float = 20.0  # arena is [-arena_half, arena_half]^2
    dt: float = 0.25  # control step (s)
    max_steps: int = 440  # 110 s -> truncated
    usv_radius: float = 0.3
    start_radius: float = 20.0  # start is on this circle around the origin
    goal_min_dist: float = 12.0  # goal at least this far from the start
    goal_tolerance: float = 0.6  # d_tgt
    max_steer_speed: float = 2.0  # v in [0, max_steer_speed]
    max_delta_v: float = 0.1  # |Δv| limit per step (m/s)
    max_delta_theta: float = 0.1  # |Δθ| limit per step (rad)
    max_flow_at_endpoints: float = 1.5  # feasibility: |V_cf| at start and goal
    max_scene_tries: int = 200  # bounded resampling of flow / obstacles
    substeps: int = 1  # position sub-steps per control step (1 = the Euler step of docs/spec.md §2)

    def validate(self) -> None:
        _check(self.arena_half > 0, "world.arena_half", "> 0", self.arena_half)
        _check(self.dt > 0, "world.dt", "> 0", self.dt)
        _check(self.max_steps >= 1, "world.max_steps", ">= 1", self.max_steps)
        _check(self.usv_radius > 0, "world.usv_radius", "> 0", self.usv_radius)
        _check(self.start_radius > 0, "world.start_radius", "> 0", self.start_radius)
        _check(
            0 <= self.goal_min_dist < self.start_radius + self.arena_half * math.sqrt(2),
            "world.goal_min_dist",
            f"[0, {self.start_radius + self.arena_half * math.sqrt(2):.1f})",
            self.goal_min_dist,
        )
        _check(self.goal_tolerance > 0, "world.goal_tolerance", "> 0", self.goal_tolerance)
        _check(self.max_steer_speed > 0, "world.max_steer_speed", "> 0", self.max_steer_speed)
        _check(self.max_delta_v > 0, "world.max_delta_v", "> 0", self.max_delta_v)
        _check(self.max_delta_theta > 0, "world.max_delta_theta", "> 0", self.max_delta_theta)
        _check(self.max_scene_tries >= 1, "world.max_scene_tries", ">= 1", self.max_scene_tries)
        _check(1 <= self.substeps <= 16, "world.substeps", "1..16", self.substeps)


@dataclass(frozen=True)
class FlowConfig:
    """Potential-flow current (docs/spec.md §3): uniform stream + Rankine vortices + sources/sinks."""

    uniform_speed: float = 1.0  # m/s
    attack_angle_range: tuple[float, float] = (0.0, math.pi / 4)
    n_vortices: int = 4
    n_sources: int = 4  # sources or sinks, sign ±1 with p = 1/2
    strength_range: tuple[float, float] = (5 * math.pi, 10 * math.pi)  # Γ and Λ (m²/s)
    core_radius: float = 0.5  # Rankine core: induced speed linear in r inside it
    min_separation: float = 3.0  # core centres ≥ this from start, goal and each other

    def validate(self) -> None:
        _check(self.uniform_speed >= 0, "flow.uniform_speed", ">= 0", self.uniform_speed)
        _check_range("flow.attack_angle_range", self.attack_angle_range, lower=-math.pi)
        _check(0 <= self.n_vortices <= 32, "flow.n_vortices", "0..32", self.n_vortices)
        _check(0 <= self.n_sources <= 32, "flow.n_sources", "0..32", self.n_sources)
        _check_range("flow.strength_range", self.strength_range)
        _check(self.core_radius > 0, "flow.core_radius", "> 0", self.core_radius)
        _check(self.min_separation >= 0, "flow.min_separation", ">= 0", self.min_separation)


@dataclass(frozen=True)
class OrcaConfig:
    """RVO2 simulator parameters for the dynamic obstacles (docs/spec.md §4)."""

    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    time_horizon_obst: float = 5.0
    # Static circles enter ORCA as RVO2 polygon obstacles: a regular polygon with this
    # many sides circumscribing the circle (RVO2 has no circular obstacles).
    polygon_sides: int = 12

    def validate(self) -> None:
        _check(self.neighbor_dist > 0, "orca.neighbor_dist", "> 0", self.neighbor_dist)
        _check(0 <= self.max_neighbors <= 64, "orca.max_neighbors", "0..64", self.max_neighbors)
        _check(self.time_horizon > 0, "orca.time_horizon", "> 0", self.time_horizon)
        _check(self.time_horizon_obst > 0, "orca.time_horizon_obst", "> 0", self.time_horizon_obst)
        _check(3 <= self.polygon_sides <= 64, "orca.polygon_sides", "3..64", self.polygon_sides)


@dataclass(frozen=True)
class ObstacleConfig:
    """Static submerged (so) and dynamic above-water (ao) obstacles (docs/spec.md §4, §7)."""

    n_static: int = 10
    static_radius_range: tuple[float, float] = (0.2, 0.3)
    static_gap: float = 5.0  # surface gap between static obstacles
    static_clearance: float = 2.0  # surface clearance from start and goal
    max_dynamic: int = 25  # count per episode uniform in {1 .. max_dynamic}
    dynamic_radius: float = 0.3
    pref_speed_range: tuple[float, float] = (0.5, 2.0)  # m/s; also each agent's max speed
    dynamic_start_clearance: float = 3.0  # spawn ≥ this from the USV start
    dynamic_separation: float = 1.0  # spawn centres ≥ this apart
    dynamic_static_clearance: float = 1.0  # spawn surfaces ≥ this from static surfaces
    dynamic_goal_tolerance: float = 0.3  # new goal on arrival
    goal_switch_period: float = 5.0  # s; every period a new goal with probability p
    goal_switch_prob: float = 0.5
    orca: OrcaConfig = field(default_factory=OrcaConfig)

    def validate(self) -> None:
        _check(0 <= self.n_static <= 64, "obstacles.n_static", "0..64", self.n_static)
        _check_range("obstacles.static_radius_range", self.static_radius_range)
        _check(
            self.static_radius_range[0] > 0,
            "obstacles.static_radius_range",
            "radii > 0",
            self.static_radius_range,
        )
        _check(self.static_gap >= 0, "obstacles.static_gap", ">= 0", self.static_gap)
        _check(self.static_clearance >= 0, "obstacles.static_clearance", ">= 0", self.static_clearance)
        _check(1 <= self.max_dynamic <= 64, "obstacles.max_dynamic", "1..64", self.max_dynamic)
        _check(self.dynamic_radius > 0, "obstacles.dynamic_radius", "> 0", self.dynamic_radius)
        _check_range("obstacles.pref_speed_range", self.pref_speed_range)
        _check(
            self.pref_speed_range[0] > 0,
            "obstacles.pref_speed_range",
            "speeds > 0",
            self.pref_speed_range,
        )
        _check(self.dynamic_separation >= 0, "obstacles.dynamic_separation", ">= 0", self.dynamic_separation)
        _check(self.goal_switch_period > 0, "obstacles.goal_switch_period", "> 0", self.goal_switch_period)
        _check(0 <= self.goal_switch_prob <= 1, "obstacles.goal_switch_prob", "[0, 1]", self.goal_switch_prob)
        self.orca.validate()


@dataclass(frozen=True)
class SensorConfig:
    """Sonar (sensor I), tracker (sensor II) and flow grid (docs/spec.md §5)."""

    n_beams: int = 11
    sonar_fov: float = math.pi  # beams evenly over [-fov/2, +fov/2] of heading
    sonar_range: float = 5.0
    max_tracked: int = 30  # M
    tracker_range: float = 5.0  # obstacle *surface* within this distance
    n_predictions: int = 5  # K constant-velocity predictions, k*dt ahead
    flow_grid: int = 8
    flow_extent: float = 5.0  # grid covers extent x extent m centred on the USV
    # the episode's maps as observation features (mem_* keys, docs/spec.md §8b; off: the observation of §5)
    memory: bool = False
    memory_grid: int = 8  # mem_cf: the current map sampled on grid x grid cells ...
    memory_extent: float = 20.0  # ... covering extent x extent m centred on the USV
    memory_discs: int = 8  # mem_so: the static map's nearest discs, at most this many ...
    memory_range: float = 12.0  # ... whose surface is within this distance (m) of the USV's centre
    memory_horizons: tuple[float, ...] = (1.0, 2.0, 4.0)  # mem_ao: the tracks' forecasts at these times (s)

    def validate(self) -> None:
        _check(1 <= self.n_beams <= 360, "sensors.n_beams", "1..360", self.n_beams)
        _check(0 < self.sonar_fov <= 2 * math.pi, "sensors.sonar_fov", "(0, 2π]", self.sonar_fov)
        _check(self.sonar_range > 0, "sensors.sonar_range", "> 0", self.sonar_range)
        _check(1 <= self.max_tracked <= 128, "sensors.max_tracked", "1..128", self.max_tracked)
        _check(self.tracker_range > 0, "sensors.tracker_range", "> 0", self.tracker_range)
        _check(0 <= self.n_predictions <= 32, "sensors.n_predictions", "0..32", self.n_predictions)
        _check(1 <= self.flow_grid <= 64, "sensors.flow_grid", "1..64", self.flow_grid)
        _check(self.flow_extent > 0, "sensors.flow_extent", "> 0", self.flow_extent)
        _check(isinstance(self.memory, bool), "sensors.memory", "true or false", self.memory)
        _check(1 <= self.memory_grid <= 64, "sensors.memory_grid", "1..64", self.memory_grid)
        _check(self.memory_extent > 0, "sensors.memory_extent", "> 0", self.memory_extent)
        _check(1 <= self.memory_discs <= 64, "sensors.memory_discs", "1..64", self.memory_discs)
        _check(self.memory_range > 0, "sensors.memory_range", "> 0", self.memory_range)
        h = tuple(self.memory_horizons)
        _check(
            1 <= len(h) <= 16 and all(0 < x <= 60 for x in h) and list(h) == sorted(set(h)),
            "sensors.memory_horizons",
            "1 to 16 increasing times in (0, 60] s",
            self.memory_horizons,
        )

    @property
    def ao_features(self) -> int:
        """Per tracked obstacle: x, y, vx, vy, K predicted (x, y), radius."""
        return 4 + 2 * self.n_predictions + 1

    @property
    def memory_ao_features(self) -> int:
        """Per tracked obstacle of mem_ao: the forecast (x, y) relative to it at each horizon."""
        return 2 * len(self.memory_horizons)


@dataclass(frozen=True)
class RewardConfig:
    """Paper eq. 8–11. Each shaping term can be switched off (ablation table)."""

    collision: float = -20.0  # r_c
    goal: float = 10.0  # r_g
    alpha: float = 3.0  # r_pot = alpha * (d_{t-1} - d_t)
    k_ao: int = 5
    k_so: int = 3
    d_enc: float = 0.3
    stagnation: float = -0.2  # r_cf
    d_cf: float = 0.07
    use_pot: bool = True
    use_ao: bool = True
    use_so: bool = True
    use_cf: bool = True

    def validate(self) -> None:
        _check(0 <= self.k_ao <= 32, "reward.k_ao", "0..32", self.k_ao)
        _check(0 <= self.k_so <= 32, "reward.k_so", "0..32", self.k_so)
        _check(self.d_enc >= 0, "reward.d_enc", ">= 0", self.d_enc)
        for name in ("collision", "goal", "alpha", "stagnation", "d_cf"):
            v = getattr(self, name)
            _check(math.isfinite(v), f"reward.{name}", "a finite number", v)


@dataclass(frozen=True)
class EnvConfig:
    """Everything one environment needs; shared by the scalar and the vector env."""

    world: WorldConfig = field(default_factory=WorldConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    def validate(self) -> EnvConfig:
        self.world.validate()
        self.flow.validate()
        self.obstacles.validate()
        self.sensors.validate()
        self.reward.validate()
        if self.sensors.memory:  # mem_ao's forecasts are taken at whole steps
            steps = [h / self.world.dt for h in self.sensors.memory_horizons]
            _check(
                all(abs(k - round(k)) < 1e-6 for k in steps),
                "sensors.memory_horizons",
                f"multiples of world.dt = {self.world.dt} s",
                self.sensors.memory_horizons,
            )
        return self

    def replace(self, **sections: Any) -> EnvConfig:
        """Return a copy with whole sections or ``section__field`` values replaced."""
        updates: dict[str, Any] = {}
        for key, value in sections.items():
            if "__" in key:
                section, name = key.split("__", 1)
                base = updates.get(section, getattr(self, section))
                updates[section] = dataclasses.replace(base, **{name: value})
            else:
                updates[key] = value
        return dataclasses.replace(self, **updates)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ConfigError."""

        def build(klass: type, values: dict[str, Any], prefix: str) -> Any:
            known = {f.name: f for f in dataclasses.fields(klass)}
            unknown = set(values) - set(known)
            if unknown:
                raise ConfigError(f"unknown config keys {sorted(unknown)} in {prefix or 'env'}")
            kwargs = {}
            for name, value in values.items():
                default = getattr(klass(), name)
                if dataclasses.is_dataclass(default):
                    kwargs[name] = build(type(default), value, f"{prefix}{name}.")
                elif isinstance(default, tuple):
                    kwargs[name] = tuple(value)
                else:
                    kwargs[name] = value
            return klass(**kwargs)

        return build(cls, data, "").validate()


# docs/spec.md §7: the two fixed test sets (the "10/5" and "25/10" scenes).
TEST_SETS: dict[str, ObstacleConfig] = {
    "test-1": ObstacleConfig(n_static=5, static_radius_range=(1.0, 1.5), max_dynamic=10),
    "test-2": ObstacleConfig(n_static=10, static_radius_range=(0.2, 0.3), max_dynamic=25),
}

# docs/spec.md §7 density sweep (paper Fig. 3): ao limit / so count, test-2 radii.
DENSITY_SWEEP: dict[str, ObstacleConfig] = {
    f"density-{ao}-{so}": ObstacleConfig(n_static=so, static_radius_range=(0.2, 0.3), max_dynamic=ao)
    for ao, so in ((5, 2), (10, 5), (15, 6), (20, 8), (25, 10))
}


# docs/spec.md §7 validation sets: the test sets' distributions under their own names, so their episodes
# (SeedSequence of ("val-1" | "val-2", k)) are other scenes. Every choice between runs, checkpoints or
# settings is made on them (or on training seeds); a test set is evaluated once per shipped policy.
VALIDATION_SETS: dict[str, ObstacleConfig] = {
    "val-1": TEST_SETS["test-1"],
    "val-2": TEST_SETS["test-2"],
}

# every named set of fixed episodes: what ``marineformer eval --test-set`` and the simulator node take
EVAL_SETS: dict[str, ObstacleConfig] = {**TEST_SETS, **VALIDATION_SETS, **DENSITY_SWEEP}


def env_config_for(test_set: str, base: EnvConfig | None = None) -> EnvConfig:
    """The env config of a named set (``test-1``, ``test-2``, ``val-1``, ``val-2`` or a density level)."""
    sets = EVAL_SETS
    if test_set not in sets:
        raise ConfigError(f"unknown test set {test_set!r}: choose one of {sorted(sets)}")
    base = base or EnvConfig()
    return dataclasses.replace(base, obstacles=sets[test_set]).validate()
