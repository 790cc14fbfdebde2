"""The native vector env as a stable-baselines3 VecEnv (issue: usable by SB3)."""

from __future__ import annotations

import numpy as np
import pytest

from marineformer.baselines import APFPolicy
from marineformer.vector_env import MarineNavVectorEnv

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
    model.learn(256)
    assert model.num_timesteps >= 256
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 2)
