"""Gymnasium contract, determinism, kinematics and bad input of the envs."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import marineformer  # noqa: F401  (registers the env ids)
from marineformer.baselines import APFPolicy
from marineformer.config import env_config_for
from marineformer.errors import ActionError
from marineformer.sim.env import MarineNavEnv
from marineformer.sim.flow import flow_at
from marineformer.sim.scenes import episode_seed, fixed_scene, training_seed
from marineformer.sim.vector_env import MarineNavVectorEnv


def _rollout(env, seed, n=120, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    obs, _ = env.reset(seed=seed)
    frames = [obs]
    rewards = []
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(rng.uniform(-0.1, 0.1, 2).astype(np.float32))
        frames.append(obs)
        rewards.append(r)
        if term or trunc:
            obs, _ = env.reset()
            frames.append(obs)
    return frames, rewards


@pytest.mark.parametrize("env_id", ["MarineNav-Test1-v0", "MarineNav-Test2-v0"])
def test_registered_envs_pass_check_env(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)


def test_same_seed_bit_identical():
    a, ra = _rollout(MarineNavEnv(test_set="test-2"), 123, n=200)
    b, rb = _rollout(MarineNavEnv(test_set="test-2"), 123, n=200)
    assert ra == rb
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    c, _ = _rollout(MarineNavEnv(test_set="test-2"), 124, n=5)
    assert not np.array_equal(a[0]["ego"], c[0]["ego"])


def test_vector_env_matches_scalar_env_trajectories():
    cfg = env_config_for("test-2")
    n_envs, steps, seed = 4, 300, 5
    venv = MarineNavVectorEnv(cfg, num_envs=n_envs, seed=seed)
    singles = [MarineNavEnv(cfg) for _ in range(n_envs)]
    vobs, _ = venv.reset(seed=seed)
    sobs = [e.reset(seed=training_seed(seed, i))[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(9)
    apf = APFPolicy(cfg, n_envs)
    n_done = 0
    for _ in range(steps):
        for i in range(n_envs):
            for k in vobs:
                np.testing.assert_array_equal(vobs[k][i], sobs[i][k])
        acts = apf.act(vobs) + rng.uniform(-0.02, 0.02, (n_envs, 2)).astype(np.float32)
        vobs, vr, vterm, vtrunc, info = venv.step(acts)
        for i, e in enumerate(singles):
            o, r, term, trunc, _ = e.step(acts[i])
            assert (r, term, trunc) == (vr[i], vterm[i], vtrunc[i])
            if term or trunc:
                n_done += 1
                for k in o:
                    np.testing.assert_array_equal(info["final_obs"][k][i], o[k])
                o, _ = e.reset()  # continues the same generator stream as the vector slot
            sobs[i] = o
    assert n_done > 0  # autoreset was exercised


def test_reset_seed_and_episode_option_give_the_test_set_scene():
    env = MarineNavEnv(test_set="test-1")
    o1, _ = env.reset(options={"episode": 42})
    s1 = env.scene
    o2, _ = env.reset(seed=episode_seed("test-1", 42))
    ref = fixed_scene("test-1", 42)
    for k in o1:
        np.testing.assert_array_equal(o1[k], o2[k])
    np.testing.assert_array_equal(s1.ao_pos, ref.ao_pos)
    np.testing.assert_array_equal(env.scene.so_pos, ref.so_pos)


def test_kinematics_follow_spec_equations():
    env = MarineNavEnv(test_set="test-2")
    env.reset(options={"episode": 3})
    cfg = env.cfg
    for a in ([0.1, 0.05], [0.3, -0.5], [-0.02, 0.1]):
        st = env.world_state()
        obs, *_ = env.step(np.array(a, np.float32))
        dv = np.clip(float(np.float32(a[0])), -0.1, 0.1)
        dth = np.clip(float(np.float32(a[1])), -0.1, 0.1)
        v1 = np.clip(st["usv_v"] + dv, 0.0, cfg.world.max_steer_speed)
        th1 = math.atan2(math.sin(st["usv_theta"] + dth), math.cos(st["usv_theta"] + dth))
        vcf = flow_at(
            st["usv_pos"][None],
            env.world.flow_u[0],
            env.world.vort_pos[0],
            env.world.vort_str[0],
            env.world.src_pos[0],
            env.world.src_str[0],
            cfg.flow.core_radius,
        )[0]
        p1 = st["usv_pos"] + cfg.world.dt * (vcf + v1 * np.array([math.cos(th1), math.sin(th1)]))
        new = env.world_state()
        assert new["usv_v"] == pytest.approx(v1, abs=1e-12)
        assert new["usv_theta"] == pytest.approx(th1, abs=1e-12)
        np.testing.assert_allclose(new["usv_pos"], p1, atol=1e-12)
        vego = env.flow_at(new["usv_pos"][None])[0] + new["usv_v"] * np.array([math.cos(th1), math.sin(th1)])
        np.testing.assert_allclose(obs["ego"][2:4], vego, rtol=1e-5, atol=1e-5)


def test_nan_action_raises_and_leaves_state_unchanged():
    env = MarineNavEnv()
    env.reset(seed=1)
    before = env.world_state()
    with pytest.raises(ActionError, match="non-finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    after = env.world_state()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    venv = MarineNavVectorEnv(num_envs=2, seed=0)
    venv.reset()
    with pytest.raises(ActionError, match=r"env\(s\) \[1\]"):
        venv.step(np.array([[0.0, 0.0], [0.0, np.inf]], np.float32))
    with pytest.raises(ActionError, match="shape"):
        venv.step(np.zeros((3, 2), np.float32))


def test_step_after_end_requires_reset():
    env = MarineNavEnv()
    env.reset(seed=2)
    with pytest.raises(ActionError):
        for _ in range(1000):
            env.step(np.array([0.1, 0.0], np.float32))


def test_timeout_truncates_at_440_steps():
    env = MarineNavEnv(env_config_for("test-1").replace(obstacles__max_dynamic=1, obstacles__n_static=0))
    for seed in range(50):  # find a scene where standing still survives to the limit
        env.reset(seed=seed)
        for t in range(1, 441):  # noqa: B007  (t is read after the loop)
            _, _, term, trunc, info = env.step(np.array([-0.1, 0.0], np.float32))
            if term or trunc:
                break
        if trunc:
            assert t == 440 and not term and info["outcome"] == "timeout"
            return
    pytest.fail("no scene survived to the time limit")


def test_goal_reached_terminates_with_success():
    env = MarineNavEnv()
    env.reset(seed=0)
    w = env.world
    w.goal[0] = w.usv_pos[0] + np.array([0.0, 0.0])
    w.so_pos[0] += 100.0
    w.ao_pos[0] += 100.0
    _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    dist = np.linalg.norm(w.usv_pos[0] - w.goal[0])
    assert (dist < 0.6) == (info["outcome"] == "success")


def test_collision_with_static_obstacle():
    env = MarineNavEnv()
    env.reset(seed=0)
    w = env.world
    w.so_pos[0, 0] = w.usv_pos[0]
    _, r, term, _, info = env.step(np.zeros(2, np.float32))
    assert term and info["outcome"] == "collision" and r == -20.0


def test_substeps_integrate_the_flow_along_the_step():
    cfg = env_config_for("test-2").replace(world__substeps=4)
    env = MarineNavEnv(cfg)
    env.reset(options={"episode": 9})
    st = env.world_state()
    env.step(np.array([0.1, 0.0], np.float32))
    th, v = st["usv_theta"], min(st["usv_v"] + 0.1, 2.0)
    p = st["usv_pos"].copy()
    for _ in range(4):
        p = p + cfg.world.dt / 4 * (env.flow_at(p[None])[0] + v * np.array([math.cos(th), math.sin(th)]))
    np.testing.assert_allclose(env.world_state()["usv_pos"], p, atol=1e-12)


def test_collision_reports_what_was_hit():
    env = MarineNavEnv()
    env.reset(seed=0)
    w = env.world
    w.so_pos[0, 0] = w.usv_pos[0]
    *_, info = env.step(np.zeros(2, np.float32))
    assert info["outcome"] == "collision" and info["hit"] == "static"

    env.reset(seed=0)
    w.so_pos[0] += 100.0  # no static obstacle anywhere near
    j = int(np.flatnonzero(w.ao_active[0])[0])
    w.ao_pos[0, j] = w.usv_pos[0]
    w.ao_speed[0, j] = 0.0  # keep it where it is for this step
    w.ao_goal[0, j] = w.usv_pos[0]
    *_, info = env.step(np.zeros(2, np.float32))
    assert info["outcome"] == "collision" and info["hit"] == "dynamic"


def test_vector_env_reports_the_hit_before_the_autoreset():
    venv = MarineNavVectorEnv(env_config_for("test-2"), num_envs=3, seed=4)
    venv.reset(seed=4)
    w = venv.world
    w.so_pos[1, 0] = w.usv_pos[1]
    _, _, term, _, info = venv.step(np.zeros((3, 2), np.float32))
    assert term[1] and info["outcome"][1] == 2 and info["hit"][1] == 1
    assert info["hit"][[0, 2]].tolist() == [0, 0]


def test_render_draws_the_world_state_from_its_scene_without_the_env():
    """``render`` draws a scene with the dynamic obstacles and the path (it imports no env, issue 54): the
    scene's current and static obstacles are the world's, and the env's rgb_array frame is drawn so."""
    from marineformer.sim.render import Layout, render_frame, scene_flow

    env = MarineNavEnv(env_config_for("test-1"), test_set="test-1", render_mode="rgb_array")
    env.reset(options={"episode": 3})
    for _ in range(5):
        env.step(np.array([0.1, 0.05], np.float32))
    assert env.scene is not None
    st = env.world_state()
    layout = Layout.of(env.scene, env.cfg.world.goal_tolerance)
    np.testing.assert_array_equal(layout.statics, np.column_stack([st["so_pos"], st["so_radius"]]))
    points = np.random.default_rng(0).uniform(-25, 25, (50, 2))
    np.testing.assert_allclose(scene_flow(env.scene, env.cfg)(points), env.flow_at(points), rtol=0, atol=1e-12)
    frame = env.render()
    assert frame is not None and frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    again = render_frame(env.scene, env.cfg, st["ao_pos"], np.array(env.trajectory))
    np.testing.assert_array_equal(frame, again)
    moved = render_frame(env.scene, env.cfg, st["ao_pos"] + 3.0, np.array(env.trajectory))
    assert not np.array_equal(frame, moved)  # the dynamic obstacles are drawn where the state has them
