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

USV frame: origin at the USV, x along the heading θ, y to its left (REP-103).
Action: (Δv, Δθ) in m/s and rad, each clipped to ±``max_delta_v`` / ±``max_delta_theta``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from marineformer.config import EnvConfig

__all__ = ["EGO_DIM", "OBS_KEYS", "mirror", "observation_space", "action_space", "obs_shapes"]

EGO_DIM = 9
OBS_KEYS = ("ego", "so", "ao", "ao_mask", "cf")


def obs_shapes(cfg: EnvConfig) -> dict[str, tuple[int, ...]]:
    s = cfg.sensors
    return {
        "ego": (EGO_DIM,),
        "so": (s.n_beams, 2),
        "ao": (s.max_tracked, s.ao_features),
        "ao_mask": (s.max_tracked,),
        "cf": (s.flow_grid, s.flow_grid, 2),
    }


def observation_space(cfg: EnvConfig) -> gym.spaces.Dict:
    shapes = obs_shapes(cfg)
    bounded = {"ao_mask": (0.0, 1.0)}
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


def mirror(
    obs: dict[str, np.ndarray], actions: np.ndarray, line_angle: float
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The observations and actions of the mirror-image world, reflected in the line through the
    origin at ``line_angle`` (rad, world frame). Any leading axes; returns new arrays.

    In the USV frame a reflection only turns left into right: the sonar beams run the other way, the
    tracks' and the flow's lateral (y) components change sign and the flow grid's columns (j, to
    the left) reverse; Δθ changes sign. The world-frame ego vectors (position, velocity, goal,
    heading) are reflected. The kinematics, the sensors and the reward are the same under it, so a
    planner's action in a state mirrors to its action in the mirrored state. The mirrored scene
    is one of the training distribution where that is symmetric in the line: the arena and start
    circle (docs/spec.md §1) and the vortex and source signs (§3) are, the uniform stream's attack
    angle range [a, b] is in the line at (a + b) / 2.
    """
    c, s = np.cos(2.0 * line_angle), np.sin(2.0 * line_angle)
    ego = obs["ego"].copy()
    for i in (0, 2, 4, 7):  # (p_x, p_y), (V_x, V_y), (g_x, g_y), (cos θ, sin θ)
        x, y = obs["ego"][..., i], obs["ego"][..., i + 1]
        ego[..., i], ego[..., i + 1] = c * x + s * y, s * x - c * y
    ao = obs["ao"].copy()
    ao[..., 1::2] *= -1.0  # y, vy and the predicted y_k: the odd features (the radius is the last, even)
    cf = obs["cf"][..., ::-1, :].copy()
    cf[..., 1] *= -1.0
    out = {**obs, "ego": ego, "so": obs["so"][..., ::-1, :].copy(), "ao": ao, "cf": cf}
    act = actions.copy()
    act[..., 1] *= -1.0
    return out, act
