"""Shared pieces of the classical controllers: observed obstacles and velocity tracking."""

from __future__ import annotations

import numpy as np

from marineformer.config import EnvConfig

__all__ = ["beam_angles", "track_velocity"]


def beam_angles(cfg: EnvConfig) -> np.ndarray:
    """Sonar beam angles (rad) relative to the heading, as the env lays them out."""
    s = cfg.sensors
    if s.n_beams == 1:
        return np.zeros(1)
    return -0.5 * s.sonar_fov + np.arange(s.n_beams) * s.sonar_fov / (s.n_beams - 1)


def track_velocity(cfg: EnvConfig, ego: np.ndarray, desired_world: np.ndarray, slow_turn: bool) -> np.ndarray:
    """Map a desired steering velocity (E, 2) in the world frame into (Δv, Δθ) actions.

    The heading turns toward the desired direction by at most Δθ_max per step;
    the speed moves toward the desired speed by at most Δv_max, and with
    ``slow_turn`` is scaled by cos(heading error) (no forward speed while the
    desired direction is behind), so the USV turns before it accelerates.
    """
    w = cfg.world
    theta = np.arctan2(ego[:, 8], ego[:, 7])
    v = ego[:, 6]
    speed = np.linalg.norm(desired_world, axis=1)
    psi = np.arctan2(desired_world[:, 1], desired_world[:, 0])
    err = np.angle(np.exp(1j * (psi - theta)))
    target_v = np.minimum(speed, w.max_steer_speed)
    if slow_turn:
        target_v = target_v * np.clip(np.cos(err), 0.0, 1.0)
    dth = np.clip(err, -w.max_delta_theta, w.max_delta_theta)
    dv = np.clip(target_v - v, -w.max_delta_v, w.max_delta_v)
    return np.stack([dv, dth], axis=1).astype(np.float32)
