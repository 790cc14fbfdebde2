"""The episode's maps as observation features (issue 53; docs/spec.md §8b): the env option, the
features themselves, and the networks that read them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from marineformer.config import EnvConfig, env_config_for
from marineformer.errors import CheckpointError, ConfigError
from marineformer.mapping.features import MemoryFeatures
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.sim.env import MarineNavEnv
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.spaces import MEMORY_KEYS, OBS_KEYS, obs_shapes, observation_space

MODELS = Path(__file__).resolve().parents[1] / "models"
BASE = env_config_for("test-2")
MEM = BASE.replace(sensors__memory=True).validate()
SHAPES = {
    "mem_cf": (8, 8, 2),
    "mem_cf_mask": (8, 8),
    "mem_so": (8, 3),
    "mem_so_mask": (8,),
    "mem_ao": (30, 6),
}


def _actions(n: int, t: int) -> np.ndarray:
    """Deterministic actions that speed the USVs up and turn them a little."""
    a = np.zeros((n, 2), np.float32)
    a[:, 0] = 0.1
    a[:, 1] = 0.05 * np.sin(0.3 * t + np.arange(n))
    return a


def _blank(cfg: EnvConfig, n: int = 1) -> dict[str, np.ndarray]:
    """An observation batch of ``n`` envs with nothing sensed: USV at the origin heading +x."""
    obs = {k: np.zeros((n, *s), np.float32) for k, s in obs_shapes(cfg).items() if k in OBS_KEYS}
    obs["ego"][:, 7] = 1.0
    obs["so"][..., 0] = cfg.sensors.sonar_range
    return obs


# --------------------------------------------------------------------------- the env option


def test_memory_off_is_the_observation_of_before_and_on_adds_only_the_memory_keys():
    """Off (the default): the five keys of spaces.OBS_KEYS, nothing else. On: the same five with the same
    values step by step (autoresets included), plus the memory keys, with their shapes and dtypes."""
    assert EnvConfig().sensors.memory is False
    assert tuple(obs_shapes(BASE)) == OBS_KEYS and set(observation_space(BASE).spaces) == set(OBS_KEYS)
    assert {k: v for k, v in obs_shapes(MEM).items() if k in OBS_KEYS} == obs_shapes(BASE)
    assert {k: obs_shapes(MEM)[k] for k in MEMORY_KEYS} == SHAPES
    off, on = MarineNavVectorEnv(BASE, 3, seed=5), MarineNavVectorEnv(MEM, 3, seed=5)
    assert off.memory is None and on.memory is not None
    o_off, _ = off.reset()
    o_on, _ = on.reset()
    ended = 0
    for t in range(12):
        assert set(o_off) == set(OBS_KEYS) and set(o_on) == set(OBS_KEYS) | set(MEMORY_KEYS)
        for k in OBS_KEYS:
            np.testing.assert_array_equal(o_off[k], o_on[k])
        for k, shape in SHAPES.items():
            assert o_on[k].shape == (3, *shape) and o_on[k].dtype == np.float32
            assert np.isfinite(o_on[k]).all()
        a = _actions(3, t)
        a[0] = (0.1, 0.1) if t < 6 else (0.1, 0.0)
        o_off, r_off, te_off, tr_off, info_off = off.step(a)
        o_on, r_on, te_on, tr_on, info_on = on.step(a)
        np.testing.assert_array_equal(r_off, r_on)
        np.testing.assert_array_equal(te_off | tr_off, te_on | tr_on)
        ended += int((te_on | tr_on).sum())
        if "final_obs" in info_on:
            assert set(info_on["final_obs"]) == set(o_on)
    sp = on.single_observation_space
    assert sp["mem_cf_mask"].low.min() == 0.0 and sp["mem_cf_mask"].high.max() == 1.0


def test_the_scalar_env_adds_the_features_and_resets_them_per_episode():
    env = MarineNavEnv(MEM)
    obs, _ = env.reset(options={"episode": 3})
    assert set(obs) == set(OBS_KEYS) | set(MEMORY_KEYS) and obs["mem_cf"].shape == (8, 8, 2)
    assert env.observation_space.contains(obs)
    for t in range(6):
        obs, *_ = env.step(_actions(1, t)[0])
    assert env.memory is not None and env.memory.current_maps[0].n > 64  # six grids folded in
    env.reset(options={"episode": 4})
    assert env.memory.current_maps[0].n <= 64 and env.memory.track_tables[0].t == 0  # one grid: the new first


def test_an_autoreset_starts_the_slots_maps_afresh_and_the_ending_episode_keeps_its_features():
    """The vector env's features are those of a MemoryFeatures fed that slot's observations since its
    episode's start: the last observation of the ending episode (final_obs) with its whole episode,
    the next episode's first with nothing before it; the other slot keeps its maps."""
    env = MarineNavVectorEnv(MEM, 2, seed=11)
    obs, _ = env.reset()
    replica = MemoryFeatures(MEM, 1)  # slot 0's, fed what the env returned
    replica.observe({k: obs[k][:1] for k in OBS_KEYS})
    for t in range(8):
        if t == 4:  # slot 0's episode ends: its USV is put on a static obstacle
            env.world.usv_pos[0] = env.world.so_pos[0, 0]
        obs, _, te, tr, info = env.step(_actions(2, t))
        done = bool((te | tr)[0])
        last = info["final_obs"] if done else obs
        got = replica.observe({k: last[k][:1] for k in OBS_KEYS})
        for k in MEMORY_KEYS:
            np.testing.assert_array_equal(last[k][:1], got[k], err_msg=f"step {t}: {k}")
        if done:
            assert env.memory is not None and env.memory.track_tables[1].t == t + 1  # slot 1 went on
            replica.reset()
            got = replica.observe({k: obs[k][:1] for k in OBS_KEYS})
            for k in MEMORY_KEYS:
                np.testing.assert_array_equal(obs[k][:1], got[k], err_msg=f"the new episode's first: {k}")
            assert env.memory.track_tables[0].t == 0
            return
    raise AssertionError("slot 0's episode did not end")


def test_reset_clears_the_maps_of_the_envs_named_only():
    """After some steps both envs have a trusted current map and a static disc; after a reset of env 0,
    the same observation with nothing sensed (no returns, a NaN flow grid) gives env 0 no trusted cell,
    no disc and no forecast, and env 1 its maps."""
    mf = MemoryFeatures(MEM, 2)
    for t in range(6):
        obs = _blank(MEM, 2)
        obs["ego"][:, 0] = 0.3 * t  # the USVs drive along +x in a uniform current
        obs["cf"][:] = (0.3, 0.1)
        obs["so"][:, 5] = (2.0 - 0.3 * t, 1.0)  # a return from a fixed point ahead
        obs["ao"][:, 0, 0:4] = (2.0, 1.0, 0.5, 0.0)
        obs["ao_mask"][:, 0] = 1.0
        out = mf.observe(obs)
    for k in ("mem_cf_mask", "mem_so_mask"):
        assert out[k][0].sum() > 0 and out[k][1].sum() > 0, k
    assert np.abs(out["mem_ao"][:, 0]).min() > 0
    mf.reset(np.array([True, False]))
    assert mf.current_maps[0].n == 0 and mf.static_maps[0].n == 0 and mf.track_tables[0].n_ids == 0
    quiet = _blank(MEM, 2)
    quiet["ego"][:, 0] = 1.8
    quiet["cf"][:] = np.nan
    out = mf.observe(quiet)
    assert out["mem_cf_mask"][0].sum() == 0 and out["mem_so_mask"][0].sum() == 0
    for k in MEMORY_KEYS:
        assert np.all(out[k][0] == 0), k
    assert out["mem_cf_mask"][1].sum() > 0 and out["mem_so_mask"][1].sum() > 0  # env 1's maps are kept


# --------------------------------------------------------------------------- the features


def test_mem_ao_is_the_forecast_of_a_constant_velocity_obstacle_in_the_usv_axes():
    """One obstacle moving at a constant 0.9 m/s past a USV turned 0.7 rad: its forecast displacement is
    about its velocity × each horizon, in the USV axes; empty slots are zero."""
    th = 0.7
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    vel_w, pos_w = np.array([0.8, -0.4]), np.array([2.0, 1.5])
    mf = MemoryFeatures(MEM, 1)
    for t in range(12):
        obs = _blank(MEM)
        obs["ego"][0, [0, 1, 7, 8]] = (-3.0, 2.0, math.cos(th), math.sin(th))
        obs["ao"][0, 0, 0:2] = (pos_w + vel_w * MEM.world.dt * t) @ rot
        obs["ao"][0, 0, 2:4] = vel_w @ rot
        obs["ao"][0, 0, -1] = 0.3
        obs["ao_mask"][0, 0] = 1.0
        out = mf.observe(obs)
    want = np.concatenate([(vel_w @ rot) * h for h in MEM.sensors.memory_horizons])
    got = out["mem_ao"][0, 0]
    assert np.abs(got - want).max() < 0.1 * np.abs(want).max(), (got, want)
    assert np.abs(got[:2] - want[:2]).max() < 0.05  # one second ahead: little beyond constant velocity
    assert np.all(out["mem_ao"][0, 1:] == 0)


def test_mem_cf_is_the_mapped_current_in_the_usv_axes_where_supported():
    """A uniform current sensed by a USV turned 0.7 rad: the trusted map gives the same vector in the USV
    axes at every supported cell (the 4 × 4 central cells, within 3 m of the 5 m grid), and 0 beyond."""
    th = 0.7
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    flow_usv = np.array([0.5, 0.2]) @ rot
    mf = MemoryFeatures(MEM, 1)
    for _ in range(3):
        obs = _blank(MEM)
        obs["ego"][0, [0, 1, 7, 8]] = (4.0, -1.0, math.cos(th), math.sin(th))
        obs["cf"][0] = flow_usv
        out = mf.observe(obs)
    mask = out["mem_cf_mask"][0]
    want = np.zeros((8, 8))
    want[2:6, 2:6] = 1.0
    np.testing.assert_array_equal(mask, want)
    np.testing.assert_allclose(out["mem_cf"][0][mask > 0], np.tile(flow_usv, (16, 1)), atol=1e-5)
    assert np.all(out["mem_cf"][0][mask == 0] == 0)


def test_mem_so_is_the_nearest_discs_within_range_in_the_usv_frame():
    """Three returns seen from the origin (1, 2 and 4 m away to the left, ahead and to the right) stay in
    the map as the USV backs off: the discs come nearest surface first, the one beyond 12 m is dropped,
    and at most ``memory_discs`` are given."""
    two = MEM.replace(sensors__memory_discs=2).validate()
    mf, mf2 = MemoryFeatures(MEM, 1), MemoryFeatures(two, 1)
    for x in (0.0, -9.0, -10.5):
        obs = _blank(MEM)
        obs["ego"][0, 0] = x
        if x == 0.0:  # beams 0, 5 and 10 point to the right, ahead and to the left
            obs["so"][0, [0, 5, 10]] = ((4.0, 1.0), (2.0, 1.0), (1.0, 1.0))
        out, out2 = mf.observe(obs), mf2.observe(obs)
    # from (-10.5, 0): the disc ahead (centre (2.3, 0), 0.3 m) is 12.5 m off; the others 10.28 and 11.05 m
    want = np.array([[10.5, 1.3, 0.3], [10.5, -4.3, 0.3]])
    np.testing.assert_allclose(out["mem_so"][0, :2], want, atol=1e-4)
    np.testing.assert_array_equal(out["mem_so_mask"][0], [1, 1, 0, 0, 0, 0, 0, 0])
    assert np.all(out["mem_so"][0, 2:] == 0)
    np.testing.assert_allclose(out2["mem_so"][0], want, atol=1e-4)


def test_mem_so_lists_the_mapped_static_obstacles_nearest_first():
    """In a real episode the discs the features give (taken back to the world frame) lie on true static
    obstacles, surfaces within 12 m, nearest first, zero-padded."""
    env = MarineNavVectorEnv(env_config_for("test-1").replace(sensors__memory=True).validate(), 4, seed=2)
    obs, _ = env.reset()
    seen = 0
    for t in range(30):
        obs, *_ = env.step(_actions(4, t))
        for i in range(4):
            m = obs["mem_so_mask"][i] > 0.5
            k = int(m.sum())
            assert np.all(m[:k]) and np.all(obs["mem_so"][i][~m] == 0)
            if not k:
                continue
            seen += 1
            e = obs["ego"][i].astype(np.float64)
            rot = np.array([[e[7], -e[8]], [e[8], e[7]]])
            disc = obs["mem_so"][i][m].astype(np.float64)
            gap = np.hypot(disc[:, 0], disc[:, 1]) - disc[:, 2]
            assert np.all(gap <= 12.0 + 1e-4) and np.all(np.diff(gap) >= -1e-4)
            centre = e[0:2] + disc[:, 0:2] @ rot.T
            st = env.world_state(i)
            d = np.hypot(*(centre[:, None] - st["so_pos"][None]).transpose(2, 0, 1)) - st["so_radius"][None]
            assert np.all(d.min(1) < 0.6), "a mapped disc far from every static obstacle"
    assert seen > 0, "no static obstacle was mapped"


def test_nan_and_out_of_range_inputs_never_crash_and_give_finite_features():
    mf = MemoryFeatures(MEM, 3)
    for _ in range(4):
        obs = _blank(MEM, 3)
        obs["ego"][1, 0] = np.nan  # no pose
        obs["ego"][2, 7:9] = 0.0  # no heading
        obs["cf"][0, 2, 3] = (np.nan, 1e6)
        obs["so"][0, 1] = (np.nan, 1.0)
        obs["ao"][:, 0, 0:4] = (1.0, np.nan, 1e3, 0.0)
        obs["ao"][:, 1, 0:4] = (2.0, 0.5, 0.5, 0.0)
        obs["ao_mask"][:, 0:2] = 1.0
        out = mf.observe(obs)
        for k in MEMORY_KEYS:
            assert np.isfinite(out[k]).all(), k
    assert np.all(out["mem_ao"][:, 0] == 0) and np.all(out["mem_ao"][1:] == 0)
    assert np.abs(out["mem_ao"][0, 1]).max() > 0  # the valid report is forecast
    assert (
        mf.current_maps[0].rejected > 0 and mf.static_maps[0].rejected > 0 and mf.track_tables[0].rejected > 0
    )


def test_the_features_are_deterministic():
    env = MarineNavVectorEnv(BASE, 2, seed=8)
    obs, _ = env.reset()
    a, b = MemoryFeatures(MEM, 2), MemoryFeatures(MEM, 2)
    for t in range(8):
        fa, fb = a.observe(obs), b.observe(obs)
        for k in MEMORY_KEYS:
            np.testing.assert_array_equal(fa[k], fb[k])
        obs, *_ = env.step(_actions(2, t))


def test_a_forecaster_that_cannot_be_loaded_is_a_config_error(tmp_path: Path):
    with pytest.raises(ConfigError, match="no forecaster here"):
        MemoryFeatures(MEM, 1, forecaster=tmp_path)
    (tmp_path / "config.json").write_text("{not json")
    (tmp_path / "model.safetensors").write_bytes(b"\0" * 16)
    with pytest.raises(ConfigError, match="memory features' forecaster cannot be loaded"):
        MemoryFeatures(MEM, 1, forecaster=tmp_path)


def test_the_memory_settings_are_checked():
    with pytest.raises(ConfigError, match="memory_horizons"):
        BASE.replace(sensors__memory=True, sensors__memory_horizons=(1.0, 1.1)).validate()
    with pytest.raises(ConfigError, match="memory_horizons"):
        BASE.replace(sensors__memory_horizons=(2.0, 1.0)).validate()
    with pytest.raises(ConfigError, match="sensors.memory_grid"):
        BASE.replace(sensors__memory_grid=0).validate()
    from marineformer.recipes import apply_sets, check_layout, sensor_config

    recipe = apply_sets({}, ["sensors.memory=true"])
    check_layout(recipe, "ppo", set())
    assert sensor_config(recipe).memory is True and sensor_config({}) is None
    with pytest.raises(ConfigError, match="true or false"):
        sensor_config({"sensors": {"memory": 1}})
    assert EnvConfig.from_dict(MEM.to_dict()) == MEM  # recorded and read back


# --------------------------------------------------------------------------- the networks


def _rollout(cfg: EnvConfig, n: int, steps: int) -> list[dict[str, np.ndarray]]:
    env = MarineNavVectorEnv(cfg, n, seed=4)
    obs, _ = env.reset()
    out = [obs]
    for t in range(steps - 1):
        obs, *_ = env.step(_actions(n, t))
        out.append(obs)
    return out


def test_a_network_on_the_default_space_has_the_parameters_of_a_shipped_model():
    from marineformer.policies.checkpoints import build_from_checkpoint, read_checkpoint

    ck = read_checkpoint(MODELS / "mf-dagger5")
    assert ck.env_cfg.sensors.memory is False
    shipped = {k: tuple(v.shape) for k, v in ck.model.items()}
    built = {k: tuple(v.shape) for k, v in build_actor_critic(ck.net_cfg, BASE, seed=0).state_dict().items()}
    assert built == shipped
    build_from_checkpoint(ck)  # loads through the normal path
    mem = {k: tuple(v.shape) for k, v in build_actor_critic(ck.net_cfg, MEM, seed=0).state_dict().items()}
    extra = set(mem) - set(built)
    assert set(built) <= set(mem) and {mem[k] for k in built} == {built[k] for k in built}
    assert extra and all(".mem_" in k or ".ao_in_mem." in k for k in extra)


@pytest.mark.parametrize("arch", ["marineformer", "gru"])
def test_a_memory_network_reads_each_memory_feature(arch: str):
    torch.manual_seed(0)
    net = build_actor_critic(NetworkConfig(arch=arch), MEM, seed=0).eval()
    obs = _rollout(MEM, 2, 20)[-1]
    obs["ao_mask"][:, 0] = 1.0  # a tracked slot, so that its forecast is read
    obs["mem_cf_mask"][:, 2:6, 2:6] = 1.0
    obs["mem_so_mask"][:, 0] = 1.0

    def feat(o: dict[str, np.ndarray]) -> torch.Tensor:
        t = {k: torch.as_tensor(v) for k, v in o.items()}
        with torch.no_grad():
            f, _ = net.backbone.step(t, torch.ones(2, dtype=torch.bool), net.backbone.initial_state(2))
        return f

    f0 = feat(obs)
    assert torch.isfinite(f0).all()
    for key, where in (("mem_cf", np.s_[:, 3, 3]), ("mem_so", np.s_[:, 0]), ("mem_ao", np.s_[:, 0])):
        o = {k: v.copy() for k, v in obs.items()}
        o[key][where] += 0.7
        assert (feat(o) - f0).abs().max() > 1e-4, f"{key} is not read"
    o = {k: v.copy() for k, v in obs.items()}  # masked entries are not read
    o["mem_cf"][:, 0, 0] += 5.0
    o["mem_so"][:, 7] += 5.0
    o["mem_ao"][:, 29] += 5.0
    torch.testing.assert_close(feat(o), f0)


def test_a_memory_network_trains_on_a_sequence_and_streams_as_it_trains():
    net = build_actor_critic(NetworkConfig(), MEM, seed=0)
    steps = _rollout(MEM, 2, 6)
    seq = {k: torch.as_tensor(np.stack([o[k] for o in steps])) for k in steps[0]}
    starts = torch.zeros(6, 2, dtype=torch.bool)
    starts[0] = True
    net.eval()
    with torch.no_grad():
        whole = net.backbone.sequence(seq, starts)
        state = net.backbone.initial_state(2)
        for t in range(6):
            f, state = net.backbone.step({k: v[t] for k, v in seq.items()}, starts[t], state)
            torch.testing.assert_close(f, whole[t], atol=1e-5, rtol=1e-5)
    net.train()
    net.backbone.sequence(seq, starts).sum().backward()
    assert net.backbone.encoder.mem_cf_net[0].weight.grad is not None


def test_networks_that_do_not_read_the_memory_features_refuse_them():
    for cfg, match in (
        (NetworkConfig(arch="mlp"), "does not read the memory features"),
        (NetworkConfig(arch="lin"), "does not read the memory features"),
        (NetworkConfig(no_flow=True), "no flow node"),
    ):
        with pytest.raises(ConfigError, match=match):
            build_actor_critic(cfg, MEM)
    with pytest.raises(ConfigError, match="sensors.memory=False"):
        build_actor_critic(NetworkConfig(), BASE, obs_space=observation_space(MEM))


def test_the_traced_step_of_a_memory_network_acts_as_the_eager_one():
    from marineformer.nn.traced import trace_step

    net = build_actor_critic(NetworkConfig(), MEM, seed=0)
    trace_step(net, MEM, num_envs=2, check_steps=8)  # TraceError unless it reproduces the eager step


def test_a_saved_memory_policy_records_its_env_and_loads_only_for_it(tmp_path: Path):
    from marineformer.policies.checkpoints import (
        env_layout,
        load_batch_policy,
        memory_env_config,
        write_checkpoint,
    )

    net = build_actor_critic(NetworkConfig(d_model=32, node_hidden=16), MEM, seed=1)
    config = {"network": net.cfg.to_dict(), **env_layout(MEM)}
    ckpt = write_checkpoint(tmp_path, 0, config, {"model.safetensors": net.state_dict()})
    recorded = json.loads((ckpt / "config.json").read_text())
    assert recorded["env"]["sensors"]["memory"] is True and set(MEMORY_KEYS) <= set(recorded["obs_shapes"])
    pol = load_batch_policy(ckpt, 2)  # the env of its own config
    assert pol.env_cfg.sensors.memory and pol.net.backbone.encoder.memory
    with pytest.raises(CheckpointError, match="trained with the memory features"):
        load_batch_policy(ckpt, 2, env_cfg=BASE)
    other = MEM.replace(sensors__memory_range=6.0).validate()
    with pytest.raises(CheckpointError, match="memory_range"):
        load_batch_policy(ckpt, 2, env_cfg=other)
    cfg = memory_env_config(BASE, ckpt)
    assert cfg == MEM
    assert memory_env_config(BASE, MODELS / "mf-dagger5") == BASE
    pol = load_batch_policy(ckpt, 1, env_cfg=cfg)
    env = MarineNavEnv(cfg)
    obs, _ = env.reset(options={"episode": 0})
    for _ in range(3):
        obs, *_ = env.step(pol.act({k: v[None] for k, v in obs.items()})[0])


def test_evaluate_builds_the_env_a_memory_checkpoint_was_trained_in(tmp_path: Path, monkeypatch):
    import marineformer.evaluation.episodes as episodes
    from marineformer.policies.checkpoints import env_layout, write_checkpoint

    net = build_actor_critic(NetworkConfig(d_model=32, node_hidden=16), MEM, seed=1)
    ckpt = write_checkpoint(
        tmp_path,
        0,
        {"network": net.cfg.to_dict(), **env_layout(MEM)},
        {"model.safetensors": net.state_dict()},
    )
    seen = {}

    def run(policy, cfg, scenes, num_envs=64, indices=None, on_start=None):
        seen["cfg"], seen["policy"] = cfg, policy
        return []

    monkeypatch.setattr(episodes, "run_episodes", run)
    episodes.evaluate("mf-dagger", "test-2", episodes=1, checkpoint=ckpt)
    assert seen["cfg"].sensors.memory and seen["policy"].env_cfg.sensors.memory
    episodes.evaluate("mf-dagger", "test-2", episodes=1, checkpoint=MODELS / "mf-dagger5")
    assert seen["cfg"] == BASE


def test_a_recipes_sensors_table_trains_a_memory_policy_that_loads_with_its_env(tmp_path: Path):
    """``--set sensors.memory=true`` (a recipe's [sensors] table): the run's env makes the memory
    features, its checkpoint records them, and the policy loads with that env and acts in it."""
    from marineformer.cli import main
    from marineformer.policies.checkpoints import load_batch_policy, read_checkpoint, resolve_checkpoint

    out = tmp_path / "run"
    argv = ["train", "--set", "sensors.memory=true", "--out", str(out), "--steps", "32", "--num-envs", "2"]
    argv += ["--n-steps", "16", "--n-epochs", "1", "--d-model", "16", "--node-hidden", "8", "--no-progress"]
    assert main(argv) == 0
    ck = read_checkpoint(resolve_checkpoint(out))
    assert ck.env_cfg.sensors.memory and set(MEMORY_KEYS) <= set(ck.config["obs_shapes"])
    pol = load_batch_policy(out, 2)
    env = MarineNavVectorEnv(pol.env_cfg, 2, seed=0)
    obs, _ = env.reset()
    assert pol.act(obs).shape == (2, 2)
    assert (
        main(["train", "--set", "sensors.memroy=true", "--out", str(tmp_path / "bad"), "--steps", "32"]) == 2
    )


def test_the_nodes_policy_keeps_the_maps_itself_and_acts_as_in_the_memory_env(tmp_path: Path):
    """Issue 53.4: the ROS node (and a bag's replay) builds observations without the memory features;
    ``make_node_policy`` wraps a memory checkpoint in MemoryPolicy, whose own maps give it the features,
    so it takes the same actions on the plain observations as the policy on the memory env's, episode
    after episode (its maps reset with the policy), and an unwrapped policy refuses them."""
    from marineformer.policies.checkpoints import env_layout, load_batch_policy, write_checkpoint
    from marineformer.policies.deployment import MemoryPolicy, make_node_policy

    net = build_actor_critic(NetworkConfig(d_model=32, node_hidden=16), MEM, seed=3)
    ckpt = write_checkpoint(
        tmp_path, 0, {"network": net.cfg.to_dict(), **env_layout(MEM)}, {"model.safetensors": net.state_dict()}
    )
    node, _, node_cfg = make_node_policy(str(ckpt), BASE)
    assert isinstance(node, MemoryPolicy) and node_cfg.sensors.memory
    ref = load_batch_policy(ckpt, 1, env_cfg=MEM)
    env = MarineNavEnv(MEM)
    for episode in (0, 1):
        obs, _ = env.reset(options={"episode": episode})
        node.reset(np.ones(1, bool))
        ref.reset(np.ones(1, bool))
        for _ in range(12):
            batch = {k: v[None] for k, v in obs.items()}
            plain = {k: v for k, v in batch.items() if k not in MEMORY_KEYS}
            a_ref, a_node = ref.act(batch), node.act(plain)
            np.testing.assert_array_equal(a_node, a_ref)
            obs, _, term, trunc, _ = env.step(a_ref[0])
            if term or trunc:
                break
    assert node.memory.current_maps[0].n > 0  # it fed its own maps
    with pytest.raises(Exception, match="mem_"):
        ref.act(plain)
    # traced (the node's default forward), it is still the memory policy: same actions up to rounding
    eager, _, _ = make_node_policy(str(ckpt), BASE)
    traced = make_node_policy(str(ckpt), BASE)[0].trace()
    assert isinstance(traced, MemoryPolicy) and traced.inner.traced
    obs, _ = env.reset(options={"episode": 0})
    for p in (eager, traced):
        p.reset(np.ones(1, bool))
    for _ in range(8):
        plain = {k: v[None] for k, v in obs.items() if k not in MEMORY_KEYS}
        a_eager, a_traced = eager.act(plain), traced.act(plain)
        np.testing.assert_allclose(a_traced, a_eager, atol=1e-4)
        obs, *_ = env.step(a_eager[0])
