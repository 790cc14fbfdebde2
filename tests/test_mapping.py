"""The maps of the water and the traffic forecasts (marineformer.mapping), from sensed data alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marineformer.config import env_config_for
from marineformer.errors import ConfigError
from marineformer.mapping.current import CurrentMap, CurrentMapParams
from marineformer.mapping.statics import StaticMap, StaticMapParams
from marineformer.mapping.tracks import TrackTable, forecast_cv, forecast_orca
from marineformer.sim.flow import flow_at
from marineformer.sim.sensors import flow_grid, sonar_scan

CFG = env_config_for("val-1")


def _grid(field: tuple, x: float, y: float, th: float) -> np.ndarray:
    out = np.empty((8, 8, 2))
    flow_grid(x, y, th, *field, CFG.flow.core_radius**2, 8, 5.0, out)
    return out.astype(np.float32)


FIELD = (
    np.array([0.8, 0.4]),
    np.array([[4.0, 3.0], [-6.0, -2.0]]),
    np.array([20.0, -25.0]),
    np.array([[0.0, -7.0]]),
    np.array([18.0]),
)


def _drive(cm: CurrentMap, steps: int) -> None:
    for t in range(steps):  # a straight pass along y = 0, heading +x
        cm.observe(-12.0 + 0.5 * t, 0.0, 1.0, 0.0, _grid(FIELD, -12.0 + 0.5 * t, 0.0, 0.0))


def test_the_current_map_recovers_a_field_it_has_driven_through() -> None:
    cm = CurrentMap(CFG)
    _drive(cm, 48)
    assert cm.trusted and 1 <= cm.n_singularities <= CurrentMapParams().max_singularities
    pts = np.stack([np.linspace(-10, 10, 41), np.zeros(41) + 1.0], 1)  # inside the swath it sensed
    true = flow_at(pts, *FIELD, CFG.flow.core_radius)
    err = np.linalg.norm(cm.query(pts) - true, axis=1)
    assert float(np.sqrt((err**2).mean())) < 0.05
    # far better than the mean stream alone
    base = np.linalg.norm(true - true.mean(0), axis=1)
    assert err.mean() < 0.1 * base.mean()
    assert cm.supported(pts).all() and not cm.supported(np.array([[0.0, 15.0]])).any()


def test_the_current_map_drops_bad_samples_and_resets() -> None:
    cm = CurrentMap(CFG)
    g = _grid(FIELD, 0.0, 0.0, 0.0)
    g[0, 0] = np.nan
    g[1, 1] = 500.0
    assert cm.add_grid(0.0, 0.0, 1.0, 0.0, g) == 62
    assert cm.rejected == 2
    assert cm.add_grid(float("nan"), 0.0, 1.0, 0.0, g) == 0  # a NaN pose: the whole grid
    cm.update()
    assert np.isfinite(cm.query(np.zeros((1, 2)))).all()
    cm.reset()
    assert cm.n == 0 and cm.n_singularities == 0 and not cm.trusted and cm.rejected == 0


def test_current_map_params_are_checked() -> None:
    with pytest.raises(ConfigError, match="accept_gain"):
        CurrentMapParams(accept_gain=1.5)
    with pytest.raises(ConfigError, match="cell"):
        CurrentMapParams(cell=0.0)


def _scan(so_pos: np.ndarray, so_r: np.ndarray, x: float, y: float, th: float) -> np.ndarray:
    out = np.empty((11, 2))
    sonar_scan(x, y, th, so_pos, so_r, so_pos.shape[0], 11, math.pi, 5.0, out)
    return out.astype(np.float32)


def test_the_static_map_fits_a_circle_and_keeps_it() -> None:
    so_pos, so_r = np.array([[0.0, 3.0]]), np.array([1.3])
    sm = StaticMap(CFG)
    for t in range(24):  # passing below the obstacle, heading +x, the sonar sweeping it
        x = -6.0 + 0.5 * t
        sm.observe(x, 0.0, math.cos(0.6), math.sin(0.6), _scan(so_pos, so_r, x, 0.0, 0.6))
    assert sm.n_fitted == 1 and sm.n_clusters == 1
    cen, rad = sm.discs()
    assert cen.shape == (1, 2)
    assert np.hypot(*(cen[0] - so_pos[0])) < 0.1 and abs(rad[0] - 1.3) < 0.1
    for t in range(30):  # driving away: nothing seen, the disc stays
        sm.observe(10.0 + t, 0.0, 1.0, 0.0, _scan(so_pos, so_r, 10.0 + t, 0.0, 0.0))
    assert sm.discs()[0].shape == (1, 2)


def test_the_static_map_refuses_bad_scans() -> None:
    sm = StaticMap(CFG)
    bad = np.full((11, 2), np.nan, np.float32)
    assert sm.add_scan(0.0, 0.0, 1.0, 0.0, bad) == 0
    far = np.zeros((11, 2), np.float32)
    far[:, 0] = 9.0  # past the sonar's 5 m
    assert sm.add_scan(0.0, 0.0, 1.0, 0.0, far) == 0
    assert sm.rejected == 2 and sm.discs()[0].shape == (0, 2)
    with pytest.raises(ConfigError, match="point_radius"):
        StaticMapParams(point_radius=0.0)


def test_tracks_keep_their_identity_through_a_gap() -> None:
    tt = TrackTable(CFG)
    dt = CFG.world.dt
    a = np.array([0.0, 0.0])
    b = np.array([3.0, 0.0])
    va, vb = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    first = None
    for t in range(20):
        pa, pb = a + va * dt * t, b + vb * dt * t
        if 5 <= t < 9:  # a is not reported for four steps
            ids = tt.update(t, pb[None], vb[None], np.array([0.3]))
            assert ids[0] == first[0]  # b keeps its id
            continue
        ids = tt.update(t, np.stack([pb, pa]), np.stack([vb, va]), np.full(2, 0.3))  # order changes freely
        if first is None:
            first = ids.copy()
        assert ids.tolist() == first.tolist()
    assert tt.reacquired == 1 and tt.n_ids == 2
    h = tt.history(int(first[1]))
    assert np.isnan(h[-15:-11, 0]).all() and np.isfinite(h[-1]).all()
    ids = tt.update(20, np.array([[np.nan, 0.0]]), np.zeros((1, 2)), np.array([0.3]))
    assert ids.tolist() == [-1] and tt.rejected == 1


def test_forecasts_constant_velocity_and_orca() -> None:
    pos = np.array([[0.0, 0.0], [4.0, 0.05]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    cv = forecast_cv(pos, vel, 20, CFG.world.dt)
    assert cv.shape == (21, 2, 2)
    assert np.allclose(cv[20, 0], [5.0, 0.0])
    orca = forecast_orca(CFG, pos, vel, np.full(2, 0.3), np.ones(2), vel, np.zeros((0, 2)), np.zeros(0), 20)
    assert orca.shape == (21, 2, 2)
    gap = np.hypot(*(orca[:, 0] - orca[:, 1]).T)
    assert gap.min() >= 0.6 - 1e-6  # head-on at constant velocity they would meet; ORCA keeps them apart
    assert np.hypot(*(cv[:, 0] - cv[:, 1]).T).min() < 0.1
    assert forecast_orca(
        CFG,
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        np.zeros(0),
        np.zeros(0),
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        np.zeros(0),
        5,
    ).shape == (6, 0, 2)


def test_the_mpc_with_the_maps_drives_and_forgets_them_at_a_reset() -> None:
    from marineformer.baselines.mpc import MPCParams, MPCPolicy
    from marineformer.sim.scenes import fixed_scene
    from marineformer.sim.vector_env import MarineNavVectorEnv

    cfg = env_config_for("val-1")
    scenes = iter([fixed_scene("val-1", 0, cfg)])
    env = MarineNavVectorEnv(cfg, num_envs=1, scene_source=lambda i: next(scenes, None))
    obs, _ = env.reset()
    pol = MPCPolicy(cfg, 1, MPCParams(flow_model="map", static_model="map", forecast="orca"))
    pol.reset(np.ones(1, bool))
    for _ in range(30):
        a = pol.act(obs)
        assert np.isfinite(a).all() and (np.abs(a) <= 0.1 + 1e-6).all()
        obs, *_ = env.step(a)
    assert pol.current_maps is not None and pol.current_maps[0].n > 0 and pol.track_tables is not None
    assert pol.static_maps is not None
    pol.reset(np.ones(1, bool))  # a new episode: nothing carried over
    assert pol.current_maps[0].n == 0 and pol.static_maps[0].n == 0 and pol.track_tables[0].n_ids == 0


def test_mpc_memory_options_are_checked() -> None:
    from marineformer.baselines.mpc import MPCParams

    for kw, word in ((dict(static_model="lidar"), "static_model"), (dict(forecast="kalman"), "forecast")):
        with pytest.raises(ConfigError, match=f"MPCParams.{word}="):
            MPCParams(**kw)


def test_the_forecaster_round_trips_and_refuses_a_wrong_directory(tmp_path) -> None:
    import torch

    from marineformer.mapping.forecaster import (
        ForecasterConfig,
        ForecastNet,
        load_forecaster,
        save_forecaster,
    )

    torch.manual_seed(0)
    net = ForecastNet(ForecasterConfig(hidden=16).validate())
    save_forecaster(net, tmp_path / "f", {"note": "test"})
    fc = load_forecaster(tmp_path / "f")
    tt = TrackTable(CFG)
    pos, vel = np.array([[1.0, 2.0], [3.0, 2.5]]), np.array([[0.5, 0.0], [0.0, -1.0]])
    ids = tt.update(0, pos, vel, np.full(2, 0.3))
    out = fc.forecast(tt, ids, pos, vel, np.full(2, 0.3), 60, CFG.world.dt)
    assert out.shape == (61, 2, 2) and np.allclose(out[0], pos)
    # the same numbers as the network it was saved from
    again = load_forecaster(tmp_path / "f").forecast(tt, ids, pos, vel, np.full(2, 0.3), 60, CFG.world.dt)
    assert np.array_equal(out, again)
    with pytest.raises(ConfigError, match="no forecaster here"):
        load_forecaster(tmp_path / "missing")
    (tmp_path / "f" / "config.json").write_text('{"kind": "policy"}')
    with pytest.raises(ConfigError, match="not a forecaster"):
        load_forecaster(tmp_path / "f")


def test_the_shipped_forecaster_beats_constant_velocity_on_its_held_out_episodes() -> None:
    import json
    from pathlib import Path

    meta = json.loads(
        (Path(__file__).resolve().parents[1] / "models" / "forecaster" / "config.json").read_text()
    )
    assert meta["held_out_loss_m"] < meta["constant_velocity_loss_m"]
