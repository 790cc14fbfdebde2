"""Evaluation metrics, batching independence, the eval / plot CLIs, and the baselines."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from marineformer.baselines import APFPolicy, ORCAPolicy
from marineformer.cli import main
from marineformer.config import env_config_for
from marineformer.evaluation.episodes import (
    evaluate,
    mcnemar_exact_p,
    paired_comparison,
    summarise,
    wilson_interval,
)
from marineformer.sim.env import MarineNavEnv


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(81, 100)
    assert lo == pytest.approx(0.7222, abs=1e-4) and hi == pytest.approx(0.8749, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_summary_rates_sum_to_one_and_pl_over_successes():
    eps = [
        {"outcome": "success", "path_length": 10.0, "time": 5.0},
        {"outcome": "success", "path_length": 30.0, "time": 15.0},
        {"outcome": "collision", "path_length": 99.0, "time": 1.0, "hit": "dynamic"},
        {"outcome": "timeout", "path_length": 500.0, "time": 110.0},
    ]
    s = summarise(eps)
    assert s["success_rate"] + s["collision_rate"] + s["timeout_rate"] == pytest.approx(1.0)
    assert s["collision_dynamic_rate"] == 0.25 and s["collision_static_rate"] == 0.0
    assert s["path_length"] == 20.0 and s["time_to_goal"] == 10.0


def test_every_collision_says_what_it_hit():
    r = evaluate("apf", "test-2", episodes=40, start=0)
    coll = [e for e in r["episodes"] if e["outcome"] == "collision"]
    assert coll, "APF collides in some of the first 40 test-2 scenes"
    assert all(e["hit"] in ("static", "dynamic") for e in coll)
    assert not any("hit" in e for e in r["episodes"] if e["outcome"] != "collision")
    s = r["summary"]
    assert s["collision_static_rate"] + s["collision_dynamic_rate"] == pytest.approx(s["collision_rate"])


def test_outcomes_do_not_depend_on_batching():
    a = evaluate("apf", "test-1", episodes=12, start=30, num_envs=1)
    b = evaluate("apf", "test-1", episodes=12, start=30, num_envs=5)
    assert [e["index"] for e in a["episodes"]] == list(range(30, 42))
    assert a["episodes"] == b["episodes"]


def test_batched_eval_matches_scalar_env():
    cfg = env_config_for("test-2")
    rep = evaluate("apf", "test-2", episodes=4, start=100, num_envs=4)
    for ep in rep["episodes"]:
        env = MarineNavEnv(cfg, test_set="test-2")
        pol = APFPolicy(cfg, 1)
        obs, _ = env.reset(options={"episode": ep["index"]})
        while True:
            obs, _, term, trunc, info = env.step(pol.act({k: v[None] for k, v in obs.items()})[0])
            if term or trunc:
                break
        assert info["outcome"] == ep["outcome"] and info["steps"] == ep["steps"]
        assert info["path_length"] == pytest.approx(ep["path_length"], abs=1e-9)


def test_eval_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert (
        main(["eval", "--method", "orca", "--test-set", "test-1", "--episodes", "6", "--out", str(out)]) == 0
    )
    table = capsys.readouterr().out
    assert "orca" in table and "SR 95% CI" in table
    rep = json.loads(out.read_text())
    assert rep["summary"]["episodes"] == 6 and len(rep["episodes"]) == 6
    assert {"index", "outcome", "path_length", "steps"} <= set(rep["episodes"][0])


def test_eval_cli_rejects_bad_input(capsys):
    assert main(["eval", "--method", "nope", "--test-set", "test-1", "--episodes", "2"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["eval", "--method", "apf", "--test-set", "test-1", "--episodes", "2", "--start", "499"]) == 2
    assert "out of range" in capsys.readouterr().err


def test_mcnemar_exact_p_by_hand():
    # 1 vs 4 discordant: P(X <= 1 | Bin(5, 1/2)) = 6/32, two-sided 12/32
    assert mcnemar_exact_p(1, 4) == pytest.approx(12 / 32)
    assert mcnemar_exact_p(4, 1) == mcnemar_exact_p(1, 4)
    assert mcnemar_exact_p(0, 6) == pytest.approx(2 / 64)
    assert mcnemar_exact_p(0, 0) == 1.0 and mcnemar_exact_p(3, 3) == 1.0
    with pytest.raises(ValueError):
        mcnemar_exact_p(-1, 2)


def _report(test_set, outcomes, start=0):
    eps = [{"index": start + i, "outcome": o} for i, o in enumerate(outcomes)]
    return {"method": "x", "test_set": test_set, "episodes": eps}


def test_paired_comparison_counts_each_episode_once():
    a = _report("test-1", ["success", "success", "collision", "timeout", "success"])
    b = _report("test-1", ["success", "collision", "success", "success", "success"])
    # episodes are matched by index, not by position in the list
    b["episodes"].reverse()
    c = paired_comparison(a, b)
    assert (c["both"], c["only_a"], c["only_b"], c["neither"]) == (2, 1, 2, 0)
    assert c["success_rate_a"] == pytest.approx(0.6) and c["success_rate_b"] == pytest.approx(0.8)
    assert c["mcnemar_p"] == pytest.approx(mcnemar_exact_p(1, 2))


def test_compare_cli_and_its_refusals(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_report("test-2", ["success"] * 6 + ["collision"] * 4)))
    b.write_text(json.dumps(_report("test-2", ["collision"] * 6 + ["success"] * 4)))
    assert main(["compare", str(a), str(b), "--json"]) == 0
    out = capsys.readouterr().out
    assert "only A 6, only B 4" in out
    assert json.loads(out.strip().splitlines()[-1])["mcnemar_p"] == pytest.approx(mcnemar_exact_p(6, 4))
    other_set = tmp_path / "c.json"
    other_set.write_text(json.dumps(_report("test-1", ["success"] * 10)))
    assert main(["compare", str(a), str(other_set)]) == 2
    assert "different test sets" in capsys.readouterr().err
    shifted = tmp_path / "d.json"
    shifted.write_text(json.dumps(_report("test-2", ["success"] * 10, start=5)))
    assert main(["compare", str(a), str(shifted)]) == 2
    assert "same --start and --episodes" in capsys.readouterr().err
    bad = tmp_path / "e.json"
    bad.write_text("{not json")
    assert main(["compare", str(bad), str(a)]) == 2
    assert "not a JSON eval report" in capsys.readouterr().err
    assert main(["compare", str(tmp_path / "missing.json"), str(a)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_plot_episode_png(tmp_path):
    png = tmp_path / "e.png"
    assert (
        main(["plot-episode", "--method", "apf", "--test-set", "test-1", "--episode", "0", "--out", str(png)])
        == 0
    )
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_plot_episode_refuses_other_formats_before_the_episode_runs(tmp_path, capsys, monkeypatch):
    from types import SimpleNamespace

    from marineformer.evaluation import plots

    ran = []
    rec = SimpleNamespace(outcome="success", path_length=1.0)
    monkeypatch.setattr(plots, "record_episode", lambda *a, **k: ran.append(a) or rec)
    monkeypatch.setattr(plots, "animate_episode", lambda rec, out: ran.append(out) or out)
    base = ["plot-episode", "--method", "apf", "--test-set", "test-1", "--episode", "0", "--out"]
    for out, hint in (("e.jpg", "e.png"), ("e", "e.png"), ("e.pdf", "e.png")):
        assert main([*base, str(tmp_path / out)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert ".png or .gif" in err and f"--out {tmp_path / hint}" in err
    assert main([*base, str(tmp_path / "e.png"), "--gif"]) == 2  # --gif writes an animation
    assert f"give --out {tmp_path / 'e.gif'}" in capsys.readouterr().err
    assert ran == []  # refused before any episode ran
    assert main([*base, str(tmp_path / "e.GIF")]) == 0  # the suffix alone asks for the animation
    assert ran[-1] == str(tmp_path / "e.GIF")


def test_plot_episode_has_a_legend_entry_per_kind_of_thing_and_a_current_speed_colour_bar():
    import matplotlib.pyplot as plt

    from marineformer.evaluation.plots import collision_label, draw_episode, record_episode

    rec = record_episode("apf", "test-1", 0)
    st = rec.env.world_state()
    assert len(st["so_pos"]) > 0 and rec.ao.shape[1] > 0  # the episode has both kinds of obstacle
    fig = draw_episode(rec)
    try:
        main_ax, *others = fig.axes
        labels = [t.get_text() for t in main_ax.get_legend().get_texts()]
        tol = rec.env.cfg.world.goal_tolerance
        assert sorted(labels) == sorted(
            [
                "start",
                "goal",
                f"goal tolerance ({tol:g} m)",
                "static obstacle",
                "dynamic obstacle track",
                "dynamic obstacle (at the end)",
                "USV path",
                *([collision_label(rec.hit)] if rec.outcome == "collision" else []),  # the red X
            ]
        )  # one entry each, however many obstacles were drawn
        (bar,) = [a for a in others if a.get_label() == "<colorbar>"]
        assert bar.get_ylabel() == "current speed (m/s)"
        lo, hi = bar.get_ylim()
        assert 0 <= lo < hi <= 4.0  # the streamlines' speeds, clipped at 4 m/s
    finally:
        plt.close(fig)


def test_eval_table_aligns_long_names_and_explains_its_columns():
    from marineformer.evaluation.episodes import format_table

    eps = [
        {"outcome": "success", "path_length": 12.5, "time": 30.0},
        {"outcome": "collision", "path_length": 3.0, "time": 4.0, "hit": "static"},
        {"outcome": "timeout", "path_length": 40.0, "time": 110.0},
    ]
    reports = [
        {"method": m, "test_set": t, "summary": summarise(eps)}
        for m, t in (("apf", "test-1"), ("mf-dagger", "density-25-10"), ("gru-dagger-shield", "val-2"))
    ]
    lines = format_table(reports).splitlines()
    head, rule, rows, key = lines[0], lines[1], lines[2:5], " ".join(lines[5:])
    assert len({len(x) for x in (head, rule, *rows)}) == 1  # every row as wide as the header
    for col in ("set", "N", "SR 95% CI", "PL (m)", "T (s)"):
        at = head.index(col)
        if col == "set":  # left-aligned: each row's set name starts under the header's
            assert [r[at:].split()[0] for r in rows] == ["test-1", "density-25-10", "val-2"]
        else:  # right-aligned: each value ends under the header's end
            end = at + len(col)
            assert all(r[end - 1] != " " and (end == len(r) or r[end] == " ") for r in rows), col
    assert rows[1].split()[:3] == ["mf-dagger", "density-25-10", "3"]
    assert rows[0].split()[-2:] == ["12.50", "30.00"]  # PL and T of the one success only
    for part in (
        "N episodes",
        "SR success rate",
        "SR 95% CI its Wilson interval",
        "coll collision rate",
        "c-so hit a static and c-ao a dynamic obstacle",
        "tout timeout rate",
        "rates in % of N",
        "PL (m) mean path length and T (s) mean time to goal, both over the successful episodes",
    ):
        assert part in key, part


def _single_obstacle_obs(cfg, rel_x, heading=0.0):
    """A USV at the origin heading along +x, goal 15 m ahead, one dynamic obstacle rel_x ahead."""
    obs = {k: np.zeros((1, *s.shape), np.float32) for k, s in MarineNavEnv(cfg).observation_space.items()}
    obs["ego"][0] = [
        0,
        0,
        2 * math.cos(heading),
        2 * math.sin(heading),
        15,
        0,
        2.0,
        math.cos(heading),
        math.sin(heading),
    ]
    obs["so"][0, :, 0] = cfg.sensors.sonar_range
    obs["ao"][0, 0, :2] = [rel_x, 0.05]
    obs["ao"][0, 0, -1] = 0.3
    obs["ao_mask"][0, 0] = 1.0
    return obs


@pytest.mark.parametrize("policy_cls", [APFPolicy, ORCAPolicy])
def test_baselines_turn_away_from_an_obstacle_ahead(policy_cls):
    cfg = env_config_for("test-2")
    pol = policy_cls(cfg, 1)
    free = _single_obstacle_obs(cfg, 100.0)
    free["ao_mask"][:] = 0
    a_free = pol.act(free)[0]
    assert abs(a_free[1]) < 1e-6  # straight at the goal
    a = pol.act(_single_obstacle_obs(cfg, 1.5))[0]
    assert a[1] < -0.01  # obstacle slightly to the left: turn right
    assert np.all(np.abs(a) <= 0.1 + 1e-7)


@pytest.mark.slow  # issue 54: 11 s; tests/test_models.py's shipped float64 rollouts stay; -m slow runs it
def test_float64_policy_follows_float32_and_gives_the_same_rollouts_with_narrower_cpu_kernels(tmp_path):
    import os
    import subprocess
    import sys

    import torch

    from marineformer.errors import ConfigError
    from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
    from marineformer.policies.checkpoints import MarineBatchPolicy
    from marineformer.sim.vector_env import MarineNavVectorEnv

    cfg = env_config_for("test-2")
    obs, _ = MarineNavVectorEnv(cfg, 4, seed=3).reset(seed=3)
    pols = {
        p: MarineBatchPolicy(build_actor_critic(NetworkConfig(), cfg, seed=0), cfg, 4, precision=p)
        for p in ("float32", "float64")
    }
    assert all(t.dtype == torch.float64 for t in pols["float64"].net.parameters())
    for _ in range(3):  # the streaming memory too
        a32, a64 = (pols[p].act(obs) for p in pols)
        assert a64.dtype == np.float32 and np.abs(a64 - a32).max() < 1e-5
    with pytest.raises(ConfigError, match="precision='float16' is invalid: allowed float32, float64"):
        pols["float32"].set_precision("float16")
    with pytest.raises(ConfigError, match="--precision 'half' is invalid"):
        evaluate("apf", "test-1", episodes=1, precision="half")
    # the same episodes with torch's kernels held to scalar code: float64 gives identical rollouts
    # (of a saved network: an untrained one's initial weights are drawn by those kernels too). Six
    # episodes (16 before issue 54: 45 s on the shared 2-core machine, most of it scalar kernels)
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "models" / "mf-dagger5"
    runs = []
    for env in (
        {},
        {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "COMPATIBLE", "ONEDNN_MAX_CPU_ISA": "SSE41"},
    ):
        out = tmp_path / f"eval-{len(runs)}.json"
        cmd = [sys.executable, "-m", "marineformer.cli", "eval", "--method", "mf-dagger", "--checkpoint",
               str(shipped), "--test-set", "test-2", "--episodes", "6", "--precision", "float64", "--out",
               str(out)]  # fmt: skip
        subprocess.run(cmd, check=True, env={**os.environ, **env}, capture_output=True)
        rep = json.loads(out.read_text())
        assert rep["precision"] == "float64"
        runs.append([(e["outcome"], e["steps"], e["path_length"]) for e in rep["episodes"]])
    assert runs[0] == runs[1]


def test_a_learned_method_alone_is_its_shipped_policy_or_refused() -> None:
    """eval --method mf-ppo without --checkpoint is the shipped MF-PPO (never an untrained network)."""
    from marineformer.errors import CheckpointError

    alone = evaluate("mf-ppo", "test-2", episodes=4, num_envs=4)
    shipped = evaluate("mf-ppo", "test-2", episodes=4, num_envs=4, checkpoint="models/mf-ppo")
    assert alone["checkpoint"] == "models/mf-ppo"
    key = [(e["outcome"], e["steps"]) for e in alone["episodes"]]
    assert key == [(e["outcome"], e["steps"]) for e in shipped["episodes"]]
    with pytest.raises(CheckpointError, match="'mlp-ppo' has no shipped policy"):
        evaluate("mlp-ppo", "test-2", episodes=1)


def test_node_policy_specs_resolve_or_are_refused() -> None:
    from marineformer.errors import CheckpointError, ConfigError
    from marineformer.policies.deployment import make_node_policy

    cfg = env_config_for("test-2")
    assert make_node_policy("mf-ppo", cfg)[1] == "checkpoint models/mf-ppo"
    assert make_node_policy("default", cfg)[1] == make_node_policy("", cfg)[1]
    assert make_node_policy("mpc", cfg)[1] == "mpc"
    with pytest.raises(CheckpointError, match="no policy directory at '/nonexistent'"):
        make_node_policy("/nonexistent", cfg)
    with pytest.raises(ConfigError, match="unknown method 'bogus'"):
        make_node_policy("bogus", cfg)


def test_outputs_are_checked_before_the_work_starts(tmp_path, capsys) -> None:
    """eval refuses a directory or an unwritable --out before it runs (it used to die after finishing)."""
    assert (
        main(["eval", "--method", "apf", "--test-set", "val-1", "--episodes", "1", "--out", str(tmp_path)])
        == 2
    )
    assert "is a directory" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("x")
    assert (
        main(
            [
                "eval",
                "--method",
                "apf",
                "--test-set",
                "val-1",
                "--episodes",
                "1",
                "--out",
                str(blocked / "r.json"),
            ]
        )
        == 2
    )
    assert "not a writable directory" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["train", "distill"])
def test_a_new_run_refuses_an_existing_run_directory(tmp_path, capsys, command: str) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "latest.json").write_text("{}")
    assert main([command, "--out", str(run)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == ["latest.json"]  # nothing overwritten or pruned


def test_version() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0


def test_compare_warns_when_the_reports_differ_in_how_they_were_made(tmp_path, capsys) -> None:
    a = evaluate("apf", "val-1", episodes=2)
    b = evaluate("apf", "val-1", episodes=2, shield="mpc")
    for name, rep in (("a", a), ("b", b)):
        (tmp_path / f"{name}.json").write_text(json.dumps(rep))
    assert main(["compare", str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    err = capsys.readouterr().err
    assert "differ in shield" in err and "precision" not in err
    assert main(["compare", str(tmp_path / "a.json"), str(tmp_path / "a.json")]) == 0
    assert "warning" not in capsys.readouterr().err


def test_act_on_a_malformed_observation_names_the_field() -> None:
    from marineformer import load_policy
    from marineformer.errors import ObservationError

    policy = load_policy("models/mf-ppo")
    env = MarineNavEnv(test_set="val-2")
    obs, _ = env.reset(seed=1)
    policy.reset()
    assert policy.act(obs).shape == (2,)
    with pytest.raises(ObservationError, match=r"observation\['ego'\] has shape \(1, 3\), expected \(1, 9\)"):
        policy.act({**obs, "ego": np.zeros(3, np.float32)})
    with pytest.raises(ObservationError, match="lacks 'cf'"):
        policy.act({k: v for k, v in obs.items() if k != "cf"})
    with pytest.raises(ObservationError, match=r"observation\['so'\] holds NaN"):
        policy.act({**obs, "so": np.full_like(obs["so"], np.nan)})


def _apf_episodes(test_set: str = "test-2") -> tuple[tuple[int, str], int]:
    """Of apf's first 12 episodes of ``test_set``: the shortest collision (index, what it hit), the
    shortest success (index)."""
    eps = evaluate("apf", test_set, episodes=12, start=0)["episodes"]
    coll = sorted((e["steps"], e["index"], e["hit"]) for e in eps if e["outcome"] == "collision")
    ok = sorted((e["steps"], e["index"]) for e in eps if e["outcome"] == "success")
    assert coll and ok, "apf needs a collision and a success among the first 12 episodes"
    return coll[0][1:], ok[0][1]


def _collision_marks(ax) -> list:
    return [ln for ln in ax.get_lines() if ln.get_marker() == "X"]


def test_plot_episode_marks_where_and_with_what_the_usv_collided():
    import matplotlib.pyplot as plt

    from marineformer.evaluation.plots import draw_episode, record_episode

    (k, hit), _ = _apf_episodes()
    rec = record_episode("apf", "test-2", k)
    assert rec.outcome == "collision" and rec.hit == hit in ("static", "dynamic")
    fig = draw_episode(rec)
    try:
        ax = fig.axes[0]
        (mark,) = _collision_marks(ax)
        assert mark.get_label() == f"collision with a {hit} obstacle"
        np.testing.assert_allclose(np.ravel(mark.get_xydata()), rec.usv[-1])  # at the USV's last position
        assert f"collision with a {hit} obstacle" in [t.get_text() for t in ax.get_legend().get_texts()]
        assert "collision" in ax.get_title()
    finally:
        plt.close(fig)


def test_draw_episodes_makes_one_panel_per_episode_under_one_flow_colour_bar():
    import matplotlib.pyplot as plt

    from marineformer.errors import ConfigError
    from marineformer.evaluation.plots import EpisodeRecord, draw_episodes, record_episode
    from marineformer.sim.render import Layout

    (k, hit), ok = _apf_episodes()
    recs = [record_episode("apf", "test-2", k), record_episode("apf", "test-2", ok)]
    bare = recs[0]  # the same episode known only from a layout (as a bag of training scenes is)
    recs.append(
        EpisodeRecord(
            None,
            bare.usv,
            np.zeros((len(bare.usv), 0, 2)),
            "collision",
            bare.path_length,
            "",
            "test-2",
            k,
            layout=Layout(np.array([[0.0, 0.0, 1.0]]), bare.usv[0], None, 0.6),
            cfg=bare.env.cfg,
            note="from the bag alone",
        )
    )
    fig = draw_episodes(recs, title="apf")
    try:
        panels = [a for a in fig.axes if a.get_label() != "<colorbar>"]
        bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
        assert len(panels) == 3 and len(bars) == 1
        assert bars[0].get_ylabel() == "current speed (m/s)"
        assert [len(_collision_marks(a)) for a in panels] == [1, 0, 1]
        assert [len(a.collections) > 0 for a in panels] == [True, True, False]  # no flow without a scene
        assert panels[2].get_title().endswith("\nfrom the bag alone")
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert f"collision with a {hit} obstacle" in labels
        assert "collision (what it hit was not recorded)" in labels  # hit=None: the kind is not known
        assert len(labels) == len(set(labels))  # one legend for the figure, each entry once
    finally:
        plt.close(fig)
    fig = draw_episodes(recs[:2] * 3, rows=2)  # six panels in two rows (the demo's figure)
    try:
        panels = [a for a in fig.axes if a.get_label() != "<colorbar>"]
        grid = {(a.get_subplotspec().rowspan.start, a.get_subplotspec().colspan.start) for a in panels}
        assert len(panels) == 6 and grid == {(r, c) for r in range(2) for c in range(3)}
    finally:
        plt.close(fig)
    with pytest.raises(ConfigError, match=r"rows=3 for 2 episodes: give 1\.\.2"):
        draw_episodes(recs[:2], rows=3)


def test_the_evaluation_cost_bench_times_the_default_policy_the_shield_and_the_mpc_on_one_set(tmp_path):
    """bench/eval_cost.py on two episodes: every run's seconds and success rate, and the ratios of them."""
    import subprocess
    import sys
    from pathlib import Path

    from marineformer.policies.catalog import DEFAULT_POLICY

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "bench-eval.json"
    cmd = [
        sys.executable,
        str(root / "bench" / "eval_cost.py"),
        "--sets",
        "val-1",
        "--episodes",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True)
    b = json.loads(out.read_text())
    assert b["policy"] == f"models/{DEFAULT_POLICY}" and b["episodes"] == 2
    row = b["val-1"]
    assert set(row) == {"default", "default+shield-mpc", "mpc", "ratio", "shield_ratio"}
    assert all(row[k]["wall_seconds"] > 0 and 0 <= row[k]["success_rate"] <= 1 for k in ("default", "mpc"))
    assert math.isclose(row["ratio"], row["mpc"]["wall_seconds"] / row["default"]["wall_seconds"])
    assert math.isclose(
        row["shield_ratio"], row["mpc"]["wall_seconds"] / row["default+shield-mpc"]["wall_seconds"]
    )
    assert "val-1, 2 episodes:" in proc.stdout
