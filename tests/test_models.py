"""Every policy shipped under models/ loads and reproduces the evaluation it ships with."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from marineformer import load_policy
from marineformer.env import MarineNavEnv
from marineformer.evaluation import cpu_name, evaluate

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = sorted(p for p in MODELS.glob("*") if (p / "config.json").exists())
FILES = (
    "config.json",
    "model.safetensors",
    "eval-test-1.json",
    "eval-test-2.json",
    "training_curve.png",
    "report.json",
    "reference-float64.json",
    "README.md",
)


def test_the_readme_policies_are_shipped():
    assert {p.name for p in SHIPPED} >= {"mf-ppo", "ppo-gru", "mf-dagger5", "mf-sac", "mf-td3"}


@pytest.mark.parametrize("model", SHIPPED, ids=lambda p: p.name)
def test_shipped_files_and_budget(model: Path):
    for f in FILES:
        assert (model / f).is_file(), f"{model.name}: {f} missing"
    assert not list(model.glob("*.pt")) and not list(model.glob("*.pkl")), "no pickles in models/"
    rep = json.loads((model / "report.json").read_text())
    cfg = json.loads((model / "config.json").read_text())
    init_steps = (cfg.get("init") or {}).get("env_steps", 0)  # a run started from distilled weights
    demo_steps = (cfg.get("demonstrations") or {}).get("env_steps", 0)  # the MPC's episodes it learnt from
    own_steps = cfg["env_steps"] if cfg.get("algo") == "distill" else cfg["num_timesteps"]
    assert rep["env_steps"] == own_steps + init_steps + demo_steps and rep["wall_clock_hours"] > 0
    assert sum(st["env_steps"] for st in rep.get("stages", [])) in (0, rep["env_steps"])
    for ts in ("test-1", "test-2"):
        ev = json.loads((model / f"eval-{ts}.json").read_text())
        assert ev["summary"] == rep["evaluation"][ts] and ev["summary"]["episodes"] == 500


@pytest.mark.parametrize("model", SHIPPED, ids=lambda p: p.name)
def test_shipped_evaluation_reproduces(model: Path):
    """The first 40 test-2 episodes end as the shipped report says.

    On the CPU model that made the report they match step for step (2 of 40 may differ:
    another machine's matmul kernels of the same model can still round differently and tip a
    chaotic episode). On another CPU model (an AMD EPYC against the Intel Xeon the reports
    were made on: 4-5 of 40 differ), rounding tips more of them, so there the test asks that
    most episodes end alike and that the success count stays within 3 of the report's.
    """
    cfg = json.loads((model / "config.json").read_text())
    shipped = json.loads((model / "eval-test-2.json").read_text())["episodes"][:40]
    rerun = evaluate(cfg["method"], "test-2", episodes=40, checkpoint=model)["episodes"]
    same = sum((a["outcome"], a["steps"]) == (b["outcome"], b["steps"]) for a, b in zip(rerun, shipped))
    made_on = json.loads((model / "report.json").read_text()).get("machine", {}).get("cpu")
    if made_on == cpu_name():
        assert same >= 38, f"{model.name}: only {same} of 40 episodes end as in eval-test-2.json"
    else:
        wins = [sum(e["outcome"] == "success" for e in eps) for eps in (rerun, shipped)]
        assert same >= 30, f"{model.name}: only {same} of 40 episodes end as in eval-test-2.json"
        assert abs(wins[0] - wins[1]) <= 3, (
            f"{model.name}: {wins[0]} successes of 40 against {wins[1]} shipped"
        )


@pytest.mark.parametrize("model", SHIPPED, ids=lambda p: p.name)
def test_shipped_float64_rollouts_reproduce_on_any_cpu(model: Path):
    """In float64 the first test-2 episodes end exactly as the shipped reference says, whatever the CPU.

    (``scripts/ship_policy.py`` writes reference-float64.json; float64 keeps the kernels' rounding
    differences below the float32 actions' rounding, so no episode may differ.)
    """
    ref = json.loads((model / "reference-float64.json").read_text())
    assert ref["precision"] == "float64" and ref["test_set"] == "test-2" and ref["start"] == 0
    n = len(ref["episodes"])
    assert n >= 16, f"{model.name}: reference-float64.json holds only {n} episodes"
    cfg = json.loads((model / "config.json").read_text())
    rerun = evaluate(cfg["method"], "test-2", episodes=n, checkpoint=model, precision="float64")["episodes"]
    for a, b in zip(rerun, ref["episodes"]):
        assert (a["index"], a["outcome"], a["steps"]) == (b["index"], b["outcome"], b["steps"]), (
            f"{model.name}: episode {b['index']} ended {a['outcome']} after {a['steps']} steps in float64, "
            f"not {b['outcome']} after {b['steps']} as in reference-float64.json (made on {ref['machine']['cpu']})"
        )
        assert a["path_length"] == pytest.approx(b["path_length"], rel=1e-9)
        assert a["return"] == pytest.approx(b["return"], rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("model", SHIPPED, ids=lambda p: p.name)
def test_load_policy_acts_in_the_scalar_env(model: Path):
    pol = load_policy(model)
    env = MarineNavEnv(test_set="test-2")
    obs, _ = env.reset(options={"episode": 7})
    pol.reset()
    for _ in range(20):
        a = pol.act(obs)
        assert a.shape == (2,) and np.all(np.abs(a) <= 0.1 + 1e-6)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break


@pytest.mark.parametrize("model", SHIPPED, ids=lambda p: p.name)
def test_each_shipped_policy_names_a_recipe_that_builds_its_recorded_settings(model: Path):
    """``models/NAME/README.md``'s Reproduce command: its recipe sets what the policy's run recorded
    (network, the algorithm's table, test set, seed, envs, steps). The distill recipe of the default
    student is checked in tests/test_distill.py."""
    from marineformer.algos.offpolicy import OffPolicyConfig
    from marineformer.algos.ppo import PPOConfig
    from marineformer.nn.config import NetworkConfig
    from marineformer.recipes import build_dataclass, load_recipe

    rep = json.loads((model / "report.json").read_text())
    cfg = json.loads((model / "config.json").read_text())
    path = MODELS.parent / rep["recipe"]
    recipe = load_recipe(path)
    run = recipe["run"]
    if cfg["algo"] == "distill":
        assert run.get("algo") is None and path.name == "mf-dagger.toml"
        return
    arch = run.get("arch", recipe.get("network", {}).get("arch", "marineformer"))
    assert run["algo"] == cfg["algo"] and arch == cfg["network"]["arch"]
    assert (run.get("test_set", "test-2"), run.get("seed", 0)) == (cfg["test_set"], cfg["seed"])
    if "num_envs" in run:
        assert run["num_envs"] == cfg["num_envs"]
    assert run["steps"] >= cfg["num_timesteps"]  # a longer recipe: the card's --set run.steps=N cuts it
    net = NetworkConfig.from_dict({**recipe.get("network", {}), "arch": cfg["network"]["arch"]})
    if "init" in run:  # a run from a checkpoint's weights takes its network
        net = NetworkConfig.from_dict(
            json.loads((MODELS.parent / run["init"] / "config.json").read_text())["network"]
        )
    if cfg["algo"] in ("dqn", "iqn"):  # the value learners give the network their own head (algos/value.py)
        net = dataclasses.replace(net, q_head=cfg["algo"])
    assert net == NetworkConfig.from_dict(cfg["network"])
    if cfg["algo"] == "ppo":
        assert build_dataclass(PPOConfig, "ppo", recipe.get("ppo", {})) == PPOConfig.from_dict(cfg["ppo"])
    else:
        want = OffPolicyConfig.from_dict(cfg["offpolicy"])
        got = build_dataclass(
            OffPolicyConfig, "offpolicy", {**recipe.get("offpolicy", {}), "algo": run["algo"]}
        )
        assert got == want
    if "init" in run:
        assert Path(run["init"]).name == Path(cfg["init"]["checkpoint"]).name
