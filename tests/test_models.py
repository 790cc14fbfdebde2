"""Every policy shipped under models/ loads and reproduces the evaluation it ships with."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from marineformer import load_policy
from marineformer.evaluation.episodes import evaluate
from marineformer.sim.env import MarineNavEnv

MODELS = Path(__file__).resolve().parents[1] / "models"
SHIPPED = sorted(
    p
    for p in MODELS.glob("*")
    if (p / "config.json").exists()
    # models/forecaster is the MPC's traffic forecaster, not a policy (tests/test_mapping.py)
    and json.loads((p / "config.json").read_text()).get("kind") != "forecaster"
)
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
    assert {p.name for p in SHIPPED} >= {
        "mf-ppo",
        "ppo-gru",
        "mf-dagger5",
        "mf-dagger-long",
        "mf-sac",
        "mf-td3",
    }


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


def binomial_band(p: float, n: int, alpha: float = 1e-3) -> tuple[int, int]:
    """The central ``1 - alpha`` band [lo, hi] of Binomial(n, p): P(X < lo) and P(X > hi) are each <= alpha / 2."""
    pmf = [math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1)]
    lo = 0
    while lo < n and sum(pmf[: lo + 1]) <= alpha / 2:
        lo += 1
    hi = n
    while hi > 0 and sum(pmf[hi:]) <= alpha / 2:
        hi -= 1
    return lo, hi


def test_binomial_band_holds_its_level():
    lo, hi = binomial_band(0.75, 40)
    inside = sum(math.comb(40, k) * 0.75**k * 0.25 ** (40 - k) for k in range(lo, hi + 1))
    below = sum(math.comb(40, k) * 0.75**k * 0.25 ** (40 - k) for k in range(lo))
    assert inside >= 1 - 1e-3 and below <= 5e-4 and (lo, hi) == (20, 38)
    assert binomial_band(1.0, 40) == (40, 40) and binomial_band(0.0, 40) == (0, 0)


@pytest.mark.parametrize("model", SHIPPED, ids=lambda p: p.name)
def test_shipped_float32_evaluation_is_the_shipped_policy(model: Path):
    """The first 40 test-2 episodes, in float32, succeed as often as the shipped 500 did.

    Float32 rollouts are not exact across CPUs: matmul kernels differ between CPU generations
    (even under one model name) and a rounding difference tips a chaotic episode. So this check
    is statistical, on any CPU: the rerun's success count must lie in the central 99.9 % band of
    Binomial(40, p), p the shipped test-2 success rate, which holds even if every episode were
    re-drawn. A wrong, untrained or mis-loaded network falls outside it. The exact check is
    float64's (``test_shipped_float64_rollouts_reproduce_on_any_cpu``).
    """
    cfg = json.loads((model / "config.json").read_text())
    p = json.loads((model / "eval-test-2.json").read_text())["summary"]["success_rate"]
    rerun = evaluate(cfg["method"], "test-2", episodes=40, checkpoint=model)["episodes"]
    wins = sum(e["outcome"] == "success" for e in rerun)
    lo, hi = binomial_band(p, 40)
    assert lo <= wins <= hi, (
        f"{model.name}: {wins} of 40 float32 episodes succeed; shipped success rate {p:.3f} "
        f"puts 99.9 % of 40-episode counts in [{lo}, {hi}]"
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
    (network, the algorithm's table, test set, seed, envs, steps). The distill recipes of the
    students are checked in tests/test_distill.py."""
    from marineformer.algos.offpolicy import OffPolicyConfig
    from marineformer.algos.ppo import PPOConfig
    from marineformer.nn.config import NetworkConfig
    from marineformer.recipes import build_dataclass, load_recipe

    rep = json.loads((model / "report.json").read_text())
    cfg = json.loads((model / "config.json").read_text())
    path = MODELS.parent / rep["recipe"]
    recipe = load_recipe(path)
    run = recipe["run"]
    if cfg["algo"] == "distill":  # checked in tests/test_distill.py
        assert run.get("algo") is None and path.name in ("mf-dagger.toml", "mf-dagger-long.toml")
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
