"""The native vector env as a stable-baselines3 VecEnv (issue: usable by SB3)."""

from __future__ import annotations

import numpy as np
import pytest

from marineformer.baselines import APFPolicy
from marineformer.sim.vector_env import MarineNavVectorEnv

sb3 = pytest.importorskip("stable_baselines3")


def test_sb3_vecenv_contract_and_terminal_observation():
    from stable_baselines3.common.env_checker import check_env  # noqa: F401  (import works)

    from marineformer.sb3 import SB3VecEnv

    native = MarineNavVectorEnv(num_envs=4, seed=3)
    venv = SB3VecEnv(native)
    venv.seed(3)
    obs = venv.reset()
    assert set(obs) == {"ego", "so", "ao", "ao_mask", "cf"} and obs["ego"].shape == (4, 9)
    apf = APFPolicy(native.cfg, 4)
    seen = 0
    for _ in range(400):
        obs, rew, done, infos = venv.step(apf.act(obs))
        assert rew.shape == (4,) and done.shape == (4,)
        for i in np.flatnonzero(done):
            term = infos[i]["terminal_observation"]
            assert set(term) == set(obs) and term["ego"].shape == (9,)
            assert not np.array_equal(term["ego"], obs["ego"][i])  # obs is already the next episode's
            assert "episode" in infos[i] and "is_success" in infos[i]
            seen += 1
        if seen >= 2:
            break
    assert seen >= 2


def test_sb3_ppo_trains_on_the_native_vector_env():
    from stable_baselines3 import PPO

    from marineformer.sb3 import SB3VecEnv

    venv = SB3VecEnv(MarineNavVectorEnv(num_envs=4, seed=0))
    model = PPO("MultiInputPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))  # no empty SB3-<time> folder in /tmp
    model.learn(256)
    assert model.num_timesteps >= 256
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 2)


def _load_bench_train():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "train.py"
    spec = importlib.util.spec_from_file_location("bench_train", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow  # issue 54: 7.6 s; the SB3 PPO branch and adapters stay; -m slow runs it
def test_bench_train_sac_branch_reports_positive_rates(tmp_path, monkeypatch):
    """bench/train.py --algo sac on a tiny budget: both learners train, the JSON has every rate."""
    import json
    import sys

    import torch

    bench = _load_bench_train()
    out = tmp_path / "bench-train-sac.json"
    argv = ["train.py", "--algo", "sac", "--steps", "2048", "--num-envs", "16", "--threads", "1"]
    argv += ["--learning-starts", "512", "--batch", "4", "--segment", "8", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    threads = torch.get_num_threads()
    try:
        bench.main()
    finally:
        torch.set_num_threads(threads)
    result = json.loads(out.read_text())
    assert {
        "machine",
        "env",
        "algo",
        "num_envs",
        "offpolicy",
        "env_random_sps",
        "ours",
        "sb3",
        "ratio",
    } <= set(result)
    assert result["algo"] == "sac" and result["num_envs"] == 16
    assert {"processor", "cpus", "torch", "torch_threads"} <= set(result["machine"])
    assert result["sb3"]["settings"]["batch_size"] == 4 * 8
    for learner in ("ours", "sb3"):
        r = result[learner]
        assert r["steps"] == 2048 and r["gradient_steps"] > 0
        assert r["trained_samples"] == r["gradient_steps"] * 4 * 8
        for key in bench.RATIO_KEYS:
            assert r[key] > 0, (learner, key)
    assert result["ours"]["num_parameters"] == result["sb3"]["num_parameters"]  # the same networks
    for key in bench.RATIO_KEYS:
        assert result["ratio"][key] > 0
