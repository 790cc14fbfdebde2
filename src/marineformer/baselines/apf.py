"""Artificial potential field (APF) controller (docs/spec.md §8, Table I row "APF").

Acts on the observation only, like every other method: the attractive force
pulls toward the goal with unit magnitude ``k_att``; every obstacle within
``d0`` of the USV's surface pushes it away with the classic Khatib magnitude
``k_rep (1/d − 1/d0) / d²`` (d the surface-to-surface distance), where static
obstacles are the sonar returns (each hit point is a repelling point) and
dynamic obstacles are the tracked circles. The summed force gives the desired
heading; the desired speed is ``v_cruise`` scaled by cos(heading error), and
(Δv, Δθ) track both within the action limits. The current is ignored.

Parameters were tuned on *training* scenes only (``python bench/tune_baselines.py``:
a grid over k_rep ∈ {1, 2, 4, 8}, d0 ∈ {1.5, 3, 5} m, v_cruise ∈ {1, 1.5, 2} m/s,
the same 256 scenes of the test-2 distribution from training stream seed 0
for each; best success rate). Result: k_rep = 1, d0 = 5 m, v_cruise = 2 m/s
with SR 48.4 % on those training scenes (runner-up k_rep = 2, d0 = 3: 47.7 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marineformer.baselines.common import beam_angles, track_velocity
from marineformer.config import EnvConfig

__all__ = ["APFParams", "APFPolicy"]


@dataclass(frozen=True)
class APFParams:
    k_att: float = 1.0
    k_rep: float = 1.0
    d0: float = 5.0  # m, influence distance (surface to surface)
    v_cruise: float = 2.0  # m/s
    d_min: float = 0.05  # m, floor on d to keep the force finite


class APFPolicy:
    """Batched APF; stateless (``reset`` is a no-op)."""

    def __init__(self, cfg: EnvConfig, num_envs: int, params: APFParams | None = None) -> None:
        self.cfg = cfg
        self.num_envs = num_envs
        self.p = params or APFParams()
        a = beam_angles(cfg)
        self._beam_dir = np.stack([np.cos(a), np.sin(a)], axis=1)  # USV frame

    def reset(self, env_mask: np.ndarray) -> None:
        return None

    def _repulsion(self, rel: np.ndarray, dist_surface: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Sum over obstacles of the repulsive force (E, 2) in the USV frame."""
        p = self.p
        d = np.maximum(dist_surface, p.d_min)
        mag = np.where(valid & (d < p.d0), p.k_rep * (1.0 / d - 1.0 / p.d0) / d**2, 0.0)
        norm = np.linalg.norm(rel, axis=-1, keepdims=True)
        away = -rel / np.maximum(norm, 1e-9)
        return np.sum(mag[..., None] * away, axis=1)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        p, cfg = self.p, self.cfg
        ego = obs["ego"].astype(np.float64)
        r_usv = cfg.world.usv_radius
        to_goal = ego[:, 4:6] - ego[:, 0:2]
        f_att = p.k_att * to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-9)

        rng = obs["so"][..., 0].astype(np.float64)
        hit = obs["so"][..., 1] > 0.5
        sonar_pts = rng[..., None] * self._beam_dir[None]
        f_rep = self._repulsion(sonar_pts, rng - r_usv, hit)

        ao = obs["ao"].astype(np.float64)
        rel = ao[..., 0:2]
        d_ao = np.linalg.norm(rel, axis=-1) - ao[..., -1] - r_usv
        f_rep += self._repulsion(rel, d_ao, obs["ao_mask"] > 0.5)

        c, s = ego[:, 7], ego[:, 8]
        f_rep_w = np.stack([c * f_rep[:, 0] - s * f_rep[:, 1], s * f_rep[:, 0] + c * f_rep[:, 1]], axis=1)
        force = f_att + f_rep_w
        direction = force / np.maximum(np.linalg.norm(force, axis=1, keepdims=True), 1e-9)
        return track_velocity(cfg, ego, p.v_cruise * direction, slow_turn=True)
