"""The policy node's maps and forecasts without ROS running (issue 52.6): marine_nav.node_maps and its
use by marine_nav.policy_core, fed with the simulator's messages or the env's observations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marineformer.baselines.mpc import MPCParams
from marineformer.config import env_config_for
from marineformer.contract import topics
from marineformer.policies.deployment import make_node_policy, mpc_params, node_policy

MAPS_MPC = "flow_model=map,static_model=map,forecast=orca"


class Still:
    """A policy that always holds its course (zero action), whatever it is shown."""

    def reset(self, mask: np.ndarray) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.zeros((1, 2), np.float32)


def _maps(model: str = "apf", test_set: str = "val-1", mpc: str = "", shield: str = "", publish: bool = True):  # noqa: ANN202
    from marine_nav.node_maps import NodeMaps

    made = node_policy(model, env_config_for(test_set), shield=shield, mpc=mpc)
    return NodeMaps(made.policy, made.cfg, publish, mpc_params(mpc)), made


def _core(policy=None, test_set: str = "val-1", mpc: str = ""):  # noqa: ANN001, ANN202
    from marine_nav.node_maps import NodeMaps
    from marine_nav.policy_core import PolicyCore

    cfg = env_config_for(test_set)
    pol = make_node_policy("apf", cfg)[0] if policy is None else policy
    core = PolicyCore(
        pol, "apf", cfg, 0.5, node_name="/usv/policy_node", maps=NodeMaps(pol, cfg, True, mpc_params(mpc))
    )
    core.map_rate = 2.0
    return core


def _drive(core, test_set: str, episode: int, steps: int, stamp0: int = 1_000_000_000):  # noqa: ANN001, ANN202
    """Start ``episode`` of ``test_set`` in the core (the start event first, as the simulator sends it)
    and drive it ``steps`` steps, each command applied as the simulator applies it; the SimCore."""
    from marine_sim.core import SimCore
    from marine_sim.node_messages import goal_message, step_messages

    sim = SimCore(test_set, start=episode, count=1)
    sim.next_episode()
    core.episode_start(stamp0)
    core.add(topics.GOAL, goal_message(sim.payload(), stamp0), 0.0)
    for k in range(steps):
        stamp = stamp0 + k * 250_000_000
        step = [core.add(n, m, 0.0) for n, m in step_messages(sim.payload(), stamp, sim.cfg)][-1]
        cmd = core.act(step, iter([0.0, 0.0]).__next__)
        core.sent(cmd.stamp_ns, 0.0, now=float(k))
        core.after_command(iter([0.0, 0.001]).__next__)
        sim.step(sim.action_from_cmd(cmd.speed, cmd.dtheta))
        if sim.done:
            break
    return sim


def _near_statics(centres: np.ndarray, radii: np.ndarray, scene) -> np.ndarray:  # noqa: ANN001
    """Whether each disc (centres, radii) touches one of the scene's static obstacles (within 0.1 m)."""
    if not centres.shape[0]:
        return np.zeros(0, bool)
    d = np.hypot(
        centres[:, None, 0] - scene.so_pos[None, :, 0], centres[:, None, 1] - scene.so_pos[None, :, 1]
    )
    return (d <= radii[:, None] + scene.so_radius[None, :] + 0.1).any(axis=1)


def test_the_node_keeps_the_models_maps_when_it_has_them_and_its_own_otherwise():
    maps, _ = _maps("apf")
    assert maps.source == {"current": "node", "static": "node", "tracks": "node", "forecasts": "node"}
    maps, made = _maps("mpc", mpc=MAPS_MPC)
    mpc = made.policy
    assert maps.source == {"current": "model", "static": "model", "tracks": "model", "forecasts": "model"}
    assert maps.current is mpc.current_maps[0] and maps.statics is mpc.static_maps[0]
    assert maps.tracks is mpc.track_tables[0]
    # the MPC with its defaults of today's issue 52: what it does not keep, the node keeps
    maps, made = _maps("mpc", mpc="flow_model=fit,static_model=sonar,forecast=cv")
    assert maps.source == {"current": "node", "static": "node", "tracks": "node", "forecasts": "model"}
    # a shield's MPC remembers every step (its maps are shown) but forecasts only on the steps it checks
    maps, made = _maps("apf", mpc=MAPS_MPC, shield="mpc")
    assert maps.source == {"current": "model", "static": "model", "tracks": "node", "forecasts": "node"}
    assert maps.current is made.policy.mpc.current_maps[0]
    # not published: the maps are kept all the same (their counts are the diagnostics), no forecasts made
    maps, _ = _maps("apf", publish=False)
    assert maps.source == {"current": "node", "static": "node", "tracks": "node", "forecasts": "none"}
    assert maps.view() is None and maps.counts()["current_samples"] == 0


@pytest.mark.parametrize(("model", "mpc"), [("apf", ""), ("mpc", MAPS_MPC)])
def test_an_episode_start_resets_every_map_so_none_is_carried_into_the_next(model: str, mpc: str):
    """val-1 episode 4 sees static obstacles from step 12: its maps hold them; the next episode's start
    (episode 0, or a restarted simulator: the same event) leaves nothing of them, and episode 0's own
    static map holds only episode 0's obstacles."""
    from marineformer.sim.scenes import fixed_scene

    policy = make_node_policy(model, env_config_for("val-1"), mpc_params(mpc))[0]
    core = _core(policy, mpc=mpc)
    maps = core.maps
    sim = _drive(core, "val-1", 4, 40)
    view = maps.view()
    assert view is not None and view.radii.shape[0] > 0 and view.points.shape[0] > 0
    assert _near_statics(view.centres, view.radii, sim.env.scene).all()
    before = maps.counts()
    assert before["current_samples"] > 0 and before["static_discs"] > 0
    core.episode_start(50_000_000_000)
    after = maps.counts()
    assert (after["current_samples"], after["static_discs"], after["tracks"], after["steps_in_maps"]) == (
        0,
        0,
        0,
        0,
    )
    assert maps.view() is None  # nothing to show until the new episode's first step
    if model == "mpc":
        mpc_pol = policy
        assert mpc_pol.current_maps[0].n == 0 and mpc_pol.last_forecast[0] is None
    sim0 = _drive(core, "val-1", 0, 40, stamp0=50_000_000_000)
    view = maps.view()
    assert view is not None and view.radii.shape[0] > 0
    assert _near_statics(view.centres, view.radii, sim0.env.scene).all()  # episode 0's obstacles only
    assert not _near_statics(view.centres, view.radii, fixed_scene("val-1", 4, sim0.cfg)).any()
    assert view.stamp_ns >= 50_000_000_000
    assert maps.counts()["pose_jumps"] == 0  # the simulator's own odometry: no jump, two episodes long


def test_the_arrows_are_where_the_current_map_has_samples_near_as_its_own_test_says():
    """The node remembers which arrow points the map supports (a map never drops a sample until reset):
    the arrows shown are exactly the points within ARROW_REACH that CurrentMap.supported accepts."""
    from marine_nav.node_maps import ARROW_REACH, ARROW_SPACING, NodeMaps

    from marineformer.sim.env import MarineNavEnv

    cfg = env_config_for("val-1")
    maps = NodeMaps(Still(), cfg, True)
    env = MarineNavEnv(cfg, test_set="val-1")
    obs, _ = env.reset(options={"episode": 3})
    action = np.array([0.1, 0.02], np.float32)  # speeding up along a gentle turn: new ground each step
    for k in range(60):
        stamp = 1_000_000_000 + k * 250_000_000
        maps.before_step(obs, stamp)
        maps.after_step(obs, stamp)
        if k % 3 == 2:
            view = maps.view()
            assert view is not None and maps.current is not None
            usv = obs["ego"][0:2].astype(np.float64)
            r = int(ARROW_REACH // ARROW_SPACING)
            g = np.round(usv / ARROW_SPACING) * ARROW_SPACING
            lattice = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij"), -1)
            pts = (g + ARROW_SPACING * lattice).reshape(-1, 2)
            pts = pts[np.hypot(*(pts - usv).T) <= ARROW_REACH]
            want = pts[maps.current.supported(pts)]
            assert sorted(map(tuple, view.points)) == sorted(map(tuple, want)), k
        obs, *_ = env.step(action)


def test_a_pose_jump_is_counted_and_resets_the_maps_which_stay_usable():
    core = _core()
    maps = core.maps
    sim = _drive(core, "val-1", 4, 20)
    n_before = maps.counts()["current_samples"]
    assert n_before > 64 and maps.counts()["pose_jumps"] == 0
    # the odometry relocalises the boat 5 m east: the next step is a pose jump
    from marine_sim.node_messages import step_messages

    stamp = 1_000_000_000 + 20 * 250_000_000
    p = sim.payload()
    p.position = p.position + np.array([5.0, 0.0])
    step = [core.add(n, m, 0.0) for n, m in step_messages(p, stamp, sim.cfg)][-1]
    cmd = core.act(step, iter([0.0, 0.0]).__next__)
    core.sent(cmd.stamp_ns, 0.0, now=30.0)
    core.after_command(iter([0.0, 0.001]).__next__)
    c = maps.counts()
    assert c["pose_jumps"] == 1 and 0 < c["current_samples"] <= 64  # only the step after the jump
    view = maps.view()
    assert view is not None and np.isfinite(view.current).all() and np.isfinite(view.forecasts).all()
    status = next(s for s in core.diagnostics(now=31.0) if s.name == "policy_node: maps")
    assert status.level == 0 and status.values["pose_jumps"] == "1"
    assert status.values["map_step_p99_ms"] == "1.000"  # each step's feeding, timed by the clock passed in
    # normal steps again: no further jump
    sim.step(sim.action_from_cmd(cmd.speed, cmd.dtheta))
    step = [core.add(n, m, 0.0) for n, m in step_messages(sim.payload(), stamp + 250_000_000, sim.cfg)][-1]
    core.act(step, iter([0.0, 0.0]).__next__)
    assert maps.counts()["pose_jumps"] == 2  # the boat is back where the simulator has it: a jump again
    assert maps.counts()["map_resets"] == 3  # the episode start and the two jumps


def test_nan_and_out_of_range_samples_are_dropped_counted_and_leave_the_maps_usable():
    """Samples no codec lets through (NaN) and ones it does (a 100 m/s current, a 60 m/s track) reach the
    maps from a model that passes them: each is dropped and counted, the maps and forecasts stay finite."""
    from marine_nav.node_maps import NodeMaps

    from marineformer.sim.env import MarineNavEnv

    cfg = env_config_for("val-1")
    maps = NodeMaps(Still(), cfg, True, mpc_params("forecast=orca"))
    env = MarineNavEnv(cfg, test_set="val-1")
    obs, _ = env.reset(options={"episode": 7})
    for k in range(30):
        o = {key: v.copy() for key, v in obs.items()}
        if k == 10:
            o["cf"][0, 0] = np.nan
            o["cf"][1, 1] = (100.0, 0.0)
            o["so"][3, 0] = np.nan
        if k == 11:
            o["so"][2] = (7.5, 1.0)  # a return past the sonar's 5 m
        if k == 12:
            o["ao"][0, 0] = np.nan
            o["ao_mask"][0] = 1.0
        if k == 13:
            o["ao"][0, 2] = 60.0
            o["ao_mask"][0] = 1.0
        stamp = 1_000_000_000 + k * 250_000_000
        maps.before_step(o, stamp)
        maps.after_step(o, stamp)
        obs, *_ = env.step(np.zeros(2, np.float32))
    view = maps.view()
    c = maps.counts()
    assert c["current_rejected_samples"] == 2 and c["sonar_rejected_scans"] == 2
    assert c["track_reports_rejected"] == 2 and c["pose_jumps"] == 0
    assert view is not None and view.points.shape[0] > 0 and np.isfinite(view.current).all()
    assert np.isfinite(view.centres).all() and np.isfinite(view.forecasts).all()
    assert c["current_samples"] > 0 and maps.current is not None and maps.current.trusted


def test_a_track_that_vanishes_and_comes_back_keeps_its_identity_is_counted_and_forecast():
    from marine_nav.node_maps import NodeMaps

    from marineformer.spaces import obs_shapes

    cfg = env_config_for("val-1")
    maps = NodeMaps(Still(), cfg, True, mpc_params("forecast=learned"))
    for k in range(20):
        obs = {key: np.zeros(s, np.float32) for key, s in obs_shapes(cfg).items()}
        obs["ego"][7] = 1.0  # the boat stands at the origin heading east
        obs["so"][:, 0] = cfg.sensors.sonar_range
        if not 8 <= k < 11:  # an obstacle crossing 3 m ahead at 0.5 m/s north, unseen for 3 steps
            obs["ao"][0, 0:4] = (3.0, -2.0 + 0.125 * k, 0.0, 0.5)
            obs["ao"][0, -1] = 0.3
            obs["ao_mask"][0] = 1.0
        stamp = 1_000_000_000 + k * 250_000_000
        maps.before_step(obs, stamp)
        maps.after_step(obs, stamp)
    c = maps.counts()
    assert c["tracks"] == 1 and c["tracks_reacquired"] == 1
    view = maps.view()
    assert view is not None and view.forecasts.shape == (MPCParams().horizon + 1, 1, 2)
    assert np.isfinite(view.forecasts).all()
    assert view.forecasts[0, 0] == pytest.approx([3.0, -2.0 + 0.125 * 19], abs=1e-5)
    assert view.forecasts[-1, 0, 1] > view.forecasts[0, 0, 1] + 1.0  # it goes on north


def test_the_mpcs_forecasts_are_shown_as_it_planned_with_them():
    maps, made = _maps("mpc", mpc=MAPS_MPC)
    from marineformer.sim.env import MarineNavEnv

    env = MarineNavEnv(made.cfg, test_set="val-1")
    obs, _ = env.reset(options={"episode": 0})  # an obstacle tracked from the first steps
    tracked = []
    for k in range(25):
        stamp = 1_000_000_000 + k * 250_000_000
        maps.before_step(obs, stamp)
        action = made.policy.act({key: v[None] for key, v in obs.items()})[0]
        maps.after_step(obs, stamp)
        tracked.append(int(obs["ao_mask"].sum()))
        obs, *_ = env.step(action)
    view = maps.view()
    assert view is not None and view.forecasts is made.policy.last_forecast[0]
    assert view.forecasts.shape == (MPCParams().horizon + 1, tracked[-1], 2) and max(tracked) > 0


def test_a_failing_map_update_is_counted_and_reported_never_raised():
    core = _core()
    maps = core.maps

    def broken(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise RuntimeError("boom")

    maps.after_step = broken  # type: ignore[method-assign]
    _drive(core, "val-1", 4, 3)
    status = next(s for s in core.diagnostics(now=1.0) if s.name == "policy_node: maps")
    assert status.level == 1 and "boom" in status.message and status.values["map_errors"] == "3"
    assert core.steps == 3  # the commands went out all the same


def test_mpc_params_parse_overrides_and_refuse_what_is_no_field():
    from marineformer.baselines.mpc import MPCParams
    from marineformer.errors import ConfigError

    assert mpc_params("") is None and mpc_params("  ") is None
    p = mpc_params(" flow_model=map, static_model = map,forecast=learned,noise=(0.01, 0.02),horizon=40")
    assert p == MPCParams(
        flow_model="map", static_model="map", forecast="learned", noise=(0.01, 0.02), horizon=40
    )
    with pytest.raises(ConfigError, match="'flow' is no MPCParams field"):
        mpc_params("flow=map")
    with pytest.raises(ConfigError, match="give key=value"):
        mpc_params("map")
    with pytest.raises(ConfigError, match="MPCParams.forecast="):
        mpc_params("forecast=psychic")
    made = node_policy("mpc", env_config_for("val-1"), mpc="forecast=orca")
    assert made.policy.p.forecast == "orca" and made.name == "mpc (forecast=orca)"
    shielded = node_policy("apf", made.cfg, shield="mpc", mpc="horizon=30,shield_horizon=10")
    assert shielded.policy.mpc.p.horizon == 30 and math.isfinite(shielded.policy.mpc.p.clearance)
