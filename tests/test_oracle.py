"""The privileged planner: its future is the world's, its model is the world's, and it solves scenes."""

from __future__ import annotations

import numpy as np
import pytest

from marineformer.config import env_config_for
from marineformer.oracle import OracleConfig, OracleLabeler, OraclePlanner, obstacle_trajectories
from marineformer.scenes import fixed_scene
from marineformer.world import RUNNING, SUCCESS, World


@pytest.fixture(scope="module")
def cfg():
    return env_config_for("test-2")


def test_obstacle_future_does_not_depend_on_the_usv(cfg):
    scene = fixed_scene("test-2", 3, cfg)
    traj = obstacle_trajectories(cfg, scene)
    assert traj.shape == (cfg.world.max_steps + 1, cfg.obstacles.max_dynamic, 2)
    w = World(cfg, 1)
    w.load(0, scene)
    rng = np.random.default_rng(0)
    live = np.ones(1, np.bool_)
    for t in range(1, 120):
        w.step(rng.uniform(-0.1, 0.1, (1, 2)), live)  # a wandering USV, stepped past any collision
        np.testing.assert_array_equal(w.ao_pos[0], traj[t])


def test_planned_arrival_happens_when_the_plan_is_played_open_loop(cfg):
    """The planner simulates exactly what the world does: a plan that says 'goal in k steps' gets there in k."""
    checked = 0
    for k in range(8):
        scene = fixed_scene("test-2", k, cfg)
        w = World(cfg, 1)
        w.load(0, scene)
        lab = OracleLabeler(w, OracleConfig(horizon=120))
        lab.start(0)
        live = np.ones(1, np.bool_)
        for _ in range(30):  # replan a while, then trust the last plan
            w.step(lab.act(live), live)
            if w.outcome[0] != RUNNING:
                break
        if w.outcome[0] != RUNNING:
            continue
        lab.act(live)
        cost = lab.cost[0]
        if cost >= 120:  # the goal is beyond this horizon
            continue
        plan = lab._plans[0].copy()
        n = int(round(cost))
        for i in range(n):
            assert w.outcome[0] == RUNNING
            w.step(plan[i : i + 1], live)
        assert int(w.outcome[0]) == SUCCESS
        checked += 1
    assert checked >= 3


def test_oracle_solves_nearly_every_scene(cfg):
    planner = OraclePlanner(cfg, OracleConfig(horizon=60, n_noisy=24))
    results = [planner.run(fixed_scene("test-2", k, cfg), k) for k in range(12)]
    assert sum(r["outcome"] == "success" for r in results) >= 11
    assert all(r["steps"] <= cfg.world.max_steps for r in results)


def test_labeler_needs_its_start(cfg):
    w = World(cfg, 2)
    w.load(0, fixed_scene("test-2", 0, cfg))
    lab = OracleLabeler(w)
    with pytest.raises(ValueError, match="call start"):
        lab.act(np.array([True, False]))
    with pytest.raises(ValueError, match="holds no scene"):
        lab.start(1)


def test_sense_radius_limits_what_the_planner_plans_around(cfg):
    scene = fixed_scene("test-2", 4, cfg)

    def first_actions(radius):  # noqa: ANN001, ANN202
        w = World(cfg, 1)
        w.load(0, scene)
        lab = OracleLabeler(w, OracleConfig(horizon=40, n_noisy=8, sense_radius=radius))
        lab.start(0)
        live = np.ones(1, np.bool_)
        acts = []
        for _ in range(40):
            a = lab.act(live)
            acts.append(a.copy())
            w.step(a, live)
        return np.concatenate(acts)

    # a radius that keeps every obstacle plans exactly as no radius
    np.testing.assert_array_equal(first_actions(None), first_actions(1e9))
    # a planner that sees only the obstacles within the tracker's 5 m still solves nearly every scene
    planner = OraclePlanner(cfg, OracleConfig(horizon=60, n_noisy=24, clearance=0.3, sense_radius=5.0))
    results = [planner.run(fixed_scene("test-2", k, cfg), k) for k in range(12)]
    assert sum(r["outcome"] == "success" for r in results) >= 11
