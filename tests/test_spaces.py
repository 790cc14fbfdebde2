"""The mirror image of an observation is the observation of the mirror-image world."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from marineformer.config import env_config_for
from marineformer.scenes import Scene, fixed_scene
from marineformer.spaces import mirror, obs_shapes
from marineformer.world import NO_GRID, NO_POSE, World, usv_move


def _reflect(p: np.ndarray, phi: float) -> np.ndarray:
    c, s = math.cos(2 * phi), math.sin(2 * phi)
    return np.stack([c * p[..., 0] + s * p[..., 1], s * p[..., 0] - c * p[..., 1]], -1)


def _mirror_scene(sc: Scene, phi: float) -> Scene:
    return dataclasses.replace(
        sc,
        start=_reflect(sc.start, phi),
        heading=2 * phi - sc.heading,
        goal=_reflect(sc.goal, phi),
        flow_uniform=_reflect(sc.flow_uniform, phi),
        vort_pos=_reflect(sc.vort_pos, phi),
        vort_str=-sc.vort_str,  # a reflection turns counter-clockwise into clockwise
        src_pos=_reflect(sc.src_pos, phi),
        so_pos=_reflect(sc.so_pos, phi),
        ao_pos=_reflect(sc.ao_pos, phi),
        ao_goal=_reflect(sc.ao_goal, phi),
    )


@pytest.mark.parametrize("test_set", ["test-1", "test-2"])
def test_mirrored_observation_is_that_of_the_mirrored_world(test_set):
    cfg = env_config_for(test_set)
    lo, hi = cfg.flow.attack_angle_range
    phi = 0.5 * (lo + hi)
    rng = np.random.default_rng(5)
    checked = {"so_hits": 0, "tracked": 0}
    for k in range(12):
        sc = fixed_scene(test_set, k, cfg)
        w = World(cfg, 2)
        w.load(0, sc)
        w.load(1, _mirror_scene(sc, phi))
        # put the USV somewhere busy: next to an obstacle, moving, with the tracks moving too
        j = int(rng.integers(sc.n_dynamic))
        near = sc.ao_pos[j] + rng.uniform(-2.0, 2.0, 2)
        if k % 2 and len(sc.so_pos):
            near = sc.so_pos[0] + (sc.so_radius[0] + 1.0) * np.array([1.0, 0.0])
        w.usv_pos[0], w.usv_pos[1] = near, _reflect(near, phi)
        th = float(rng.uniform(-math.pi, math.pi))
        w.usv_theta[0], w.usv_theta[1] = th, 2 * phi - th
        w.usv_v[:] = 1.3
        vel = rng.uniform(-1.5, 1.5, (sc.n_dynamic, 2))
        w.ao_vel[0, : sc.n_dynamic], w.ao_vel[1, : sc.n_dynamic] = vel, _reflect(vel, phi)
        out = {key: np.zeros((2, *s), np.float32) for key, s in obs_shapes(cfg).items()}
        w.observe(np.ones(2, np.bool_), out)
        a = rng.uniform(-0.1, 0.1, (2,)).astype(np.float32)
        want, want_a = mirror({key: v[0] for key, v in out.items()}, a, phi)
        for key in out:
            np.testing.assert_allclose(out[key][1], want[key], atol=2e-4, err_msg=f"{key} of scene {k}")
        checked["so_hits"] += int(out["so"][0, :, 1].sum())
        checked["tracked"] += int(out["ao_mask"][0].sum())

        # the kinematics too: the mirrored action moves the mirrored USV to the mirrored pose
        args = (w.flow_u, w.vort_pos, w.vort_str, w.src_pos, w.src_str)
        moved = [
            usv_move(
                w.wp,
                *w.usv_pos[i],
                w.usv_theta[i],
                w.usv_v[i],
                *act,
                *(x[i] for x in args),
                0.0,
                0.0,
                -1.0,
                NO_GRID,
                NO_POSE,
            )
            for i, act in ((0, a), (1, want_a))
        ]
        np.testing.assert_allclose(moved[1][:2], _reflect(np.array(moved[0][:2]), phi), atol=1e-9)
        assert math.cos(moved[1][2] - (2 * phi - moved[0][2])) == pytest.approx(1.0)
    assert checked["so_hits"] > 0 and checked["tracked"] > 0  # the scenes did exercise both sensors


def test_mirror_is_an_involution_and_keeps_what_has_no_side():
    cfg = env_config_for("test-2")
    rng = np.random.default_rng(0)
    obs = {k: rng.normal(size=(3, 4, *s)).astype(np.float32) for k, s in obs_shapes(cfg).items()}
    act = rng.normal(size=(3, 4, 2)).astype(np.float32)
    m_obs, m_act = mirror(obs, act, 0.3)
    back, back_act = mirror(m_obs, m_act, 0.3)
    for k in obs:
        np.testing.assert_allclose(back[k], obs[k], atol=1e-6)
    np.testing.assert_allclose(back_act, act)
    np.testing.assert_array_equal(m_act[..., 0], act[..., 0])  # Δv has no side
    np.testing.assert_array_equal(m_obs["ao"][..., -1], obs["ao"][..., -1])  # the radius
    np.testing.assert_array_equal(m_obs["ao_mask"], obs["ao_mask"])
    np.testing.assert_array_equal(m_obs["ego"][..., 6], obs["ego"][..., 6])  # the steering speed
    assert not np.allclose(m_obs["cf"], obs["cf"])
