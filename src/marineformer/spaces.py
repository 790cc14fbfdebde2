"""Observation and action layout shared by the envs, the networks and the ROS codecs.

One observation is a dict of float32 arrays (a leading ``num_envs`` axis in the
vector env):

========  ==================  =====  ===============================================
key       shape               frame  content
========  ==================  =====  ===============================================
ego       (9,)                world  p_x, p_y, V_ego_x, V_ego_y (= V_cf + V_steer, m/s),
                                     g_x, g_y (goal), v (steering speed), cos θ, sin θ
so        (N, 2)              USV    per sonar beam: range to the first static surface
                                     (m, ``sonar_range`` when no return), hit flag (1/0).
                                     Beam b points at θ + (-fov/2 + b·fov/(N-1)).
ao        (M, 4 + 2K + 1)     USV    closest-first tracked obstacles: x, y (relative
                                     position), vx, vy (obstacle velocity), K predicted
                                     relative positions x_k = x + k·dt·vx (k = 1..K),
                                     radius. Zero rows where the mask is 0.
ao_mask   (M,)                -      1.0 for a tracked obstacle, 0.0 for an empty slot
cf        (G, G, 2)           USV    flow (u, v) in the USV axes at cell (i, j) whose
                                     centre is ((i+½)·E/G − E/2, (j+½)·E/G − E/2) in
                                     the USV frame (i along the heading, j to its left)
========  ==================  =====  ===============================================

With ``SensorConfig.memory`` the env adds the episode's maps (:mod:`marineformer.mapping.features`,
docs/spec.md §8b), computed from the observations so far (defaults in brackets):

===========  ==================  =====  ============================================
key          shape               frame  content
===========  ==================  =====  ============================================
mem_cf       (Gm, Gm, 2) [8]     USV    the current map's flow (u, v) at cell (i, j)
                                        of a grid of extent Em [20 m] laid out as cf's
mem_cf_mask  (Gm, Gm)            -      1.0 where the map is trusted and supported
mem_so       (D, 3) [8]          USV    the static map's nearest discs (surface within
                                        ``memory_range`` [12 m]): x, y, radius
mem_so_mask  (D,)                -      1.0 for a disc, 0.0 for an empty row
mem_ao       (M, 2H) [H = 3]     USV    per ao slot: its forecast position relative to
                                        its present one at each horizon [1, 2, 4 s]
===========  ==================  =====  ============================================

USV frame: origin at the USV, x along the heading θ, y to its left (REP-103).
Action: (Δv, Δθ) in m/s and rad, each clipped to ±``max_delta_v`` / ±``max_delta_theta``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from marineformer.config import EnvConfig

__all__ = [
    "EGO_DIM", "OBS_KEYS", "MEMORY_KEYS", "observation_space", "action_space", "obs_shapes", "memory_shapes"
]  # fmt: skip

EGO_DIM = 9
OBS_KEYS = ("ego", "so", "ao", "ao_mask", "cf")
MEMORY_KEYS = ("mem_cf", "mem_cf_mask", "mem_so", "mem_so_mask", "mem_ao")  # with SensorConfig.memory


def obs_shapes(cfg: EnvConfig) -> dict[str, tuple[int, ...]]:
    s = cfg.sensors
    return {
        "ego": (EGO_DIM,),
        "so": (s.n_beams, 2),
        "ao": (s.max_tracked, s.ao_features),
        "ao_mask": (s.max_tracked,),
        "cf": (s.flow_grid, s.flow_grid, 2),
    } | (memory_shapes(cfg) if s.memory else {})


def memory_shapes(cfg: EnvConfig) -> dict[str, tuple[int, ...]]:
    """The shapes of the memory features (:data:`MEMORY_KEYS`), whether ``cfg`` turns them on or not."""
    s = cfg.sensors
    g = s.memory_grid
    return {
        "mem_cf": (g, g, 2),
        "mem_cf_mask": (g, g),
        "mem_so": (s.memory_discs, 3),
        "mem_so_mask": (s.memory_discs,),
        "mem_ao": (s.max_tracked, s.memory_ao_features),
    }


def observation_space(cfg: EnvConfig) -> gym.spaces.Dict:
    shapes = obs_shapes(cfg)
    bounded = {"ao_mask": (0.0, 1.0), "mem_cf_mask": (0.0, 1.0), "mem_so_mask": (0.0, 1.0)}
    return gym.spaces.Dict(
        {
            k: gym.spaces.Box(
                low=bounded.get(k, (-np.inf, np.inf))[0],
                high=bounded.get(k, (-np.inf, np.inf))[1],
                shape=shp,
                dtype=np.float32,
            )
            for k, shp in shapes.items()
        }
    )


def action_space(cfg: EnvConfig) -> gym.spaces.Box:
    w = cfg.world
    high = np.array([w.max_delta_v, w.max_delta_theta], dtype=np.float32)
    return gym.spaces.Box(low=-high, high=high, dtype=np.float32)
