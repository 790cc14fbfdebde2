"""SAC / TD3 on sequence replay: n-step targets by hand, the replay ring, truncation vs
termination on toys, each agent learning a small task, the CLI, resume and loading."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from marineformer.algos.aciqn import ACIQN
from marineformer.algos.offpolicy import OffPolicyConfig
from marineformer.algos.replay import SequenceReplay, n_step_targets
from marineformer.algos.sac import SAC
from marineformer.algos.td3 import TD3
from marineformer.errors import ConfigError
from marineformer.nn.marineformer import NetworkConfig

MLP = NetworkConfig(arch="mlp", mlp_hidden=[32, 32], norm_obs=False)


# ----------------------------------------------------------------------------- targets by hand
def test_n_step_targets_by_hand() -> None:
    """Two segments of 5 rows, γ = 0.5, n = 2. Column 0: an episode of 2 transitions that
    terminates (rows 0, 1; final row 2), then a new one (rows 3, 4). Column 1: 3 transitions
    truncated (rows 0-2, final row 3), then a new one starting at row 4."""
    r = np.array([[1, 1], [2, 2], [0, 4], [8, 0], [16, 32]], np.float32)
    term = np.zeros((5, 2), np.bool_)
    term[1, 0] = True
    has_next = np.ones((5, 2), np.bool_)
    has_next[2, 0] = False
    has_next[3, 1] = False
    ret, boot, disc = n_step_targets(r, term, has_next, 0.5, 2)
    # column 0: row 0: 1 + 0.5*2, terminated at row 1 -> no bootstrap; row 1: 2, terminal
    assert ret[:, 0].tolist() == [2.0, 2.0, 0.0]
    assert disc[0, 0] == 0.0 and disc[1, 0] == 0.0
    # column 1: row 0: 1 + 0.5*2, bootstrap row 2 with 0.25; row 1: 2 + 0.5*4, bootstrap row 3
    # (the truncated episode's final observation) with 0.25; row 2: 4, bootstrap row 3 with 0.5
    assert ret[:, 1].tolist() == [2.0, 4.0, 4.0]
    assert boot[:, 1].tolist() == [2, 3, 3]
    assert disc[:, 1].tolist() == [0.25, 0.25, 0.5]
    # n = 1 is the one-step target
    ret1, boot1, disc1 = n_step_targets(r, term, has_next, 0.5, 1)
    assert ret1[:, 1].tolist() == [1.0, 2.0, 4.0, 0.0] and boot1[:3, 1].tolist() == [1, 2, 3]
    assert disc1[3, 1] == 0.0  # a row without a transition (the final observation) is no target
    assert disc1[:, 0].tolist() == [0.5, 0.0, 0.0, 0.5]


def _episode(t: int, value: float) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    obs = {"x": np.full((t + 1, 1), value, np.float32)}
    return obs, np.zeros((t, 1), np.float32), np.full(t, value, np.float32)


def test_replay_ring_keeps_whole_episodes_and_cuts_overwritten_ones() -> None:
    rb = SequenceReplay({"x": (1,)}, 1, capacity=10)
    rb.add_episode(*_episode(3, 1.0), terminated=True)  # rows 0-3
    rb.add_episode(*_episode(4, 2.0), terminated=False)  # rows 4-8
    assert rb.size == 9 and len(rb) == 7 and rb.terminal[2] and not rb.has_next[3]
    rb.add_episode(*_episode(2, 3.0), terminated=False)  # does not fit at 9: wraps to rows 0-2
    assert rb.pos == 3 and rb.obs["x"][0, 0] == 3.0
    # row 3 (episode 1's final row) holds no transition; episode 2 (rows 4-8) is intact
    assert rb.starts[3] and not rb.has_next[3] and rb.has_next[4:8].all() and rb.starts[4]
    rb.add_episode(*_episode(2, 4.0), terminated=False)  # rows 3-5: cuts episode 2
    assert not rb.has_next[6:9].any(), "the rest of a partly overwritten episode must not train"
    segs = rb.sample(64, 0, 1, np.random.default_rng(0))
    # every trained row's next row belongs to the same episode (same stored value)
    trained = segs.train[0]
    assert trained.any()
    assert np.all(segs.obs["x"][0, trained, 0] == segs.obs["x"][1, trained, 0])
    with pytest.raises(ConfigError, match="does not match"):
        rb.add_episode({"x": np.zeros((2, 2), np.float32)}, np.zeros((1, 1), np.float32), np.zeros(1), False)


# ----------------------------------------------------------------------------- toy envs
class Chain(gym.Env):
    """Reward 1 every step; the observation is the step index / 4; ends after 4 steps by
    termination or by truncation. With γ = 0.5 the value of the last step is 1 after a
    termination and 2 (1 + γ · 2) when the episode is only cut off. Actions (``action_dim``-D)
    are ignored."""

    observation_space = gym.spaces.Box(0.0, 2.0, (1,), np.float32)

    def __init__(self, terminate: bool, action_dim: int = 1) -> None:
        self.action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
        self.terminate = terminate
        self.t = 0

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        self.t += 1
        end = self.t >= 4
        obs = np.array([self.t / 4], np.float32)
        return obs, 1.0, end and self.terminate, end and not self.terminate, {}


def _vec(make, n: int = 4) -> gym.vector.VectorEnv:  # noqa: ANN001
    return gym.vector.SyncVectorEnv(
        [make for _ in range(n)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )


@pytest.mark.parametrize("terminate, expected", [(True, 1.0), (False, 2.0)])
def test_critic_bootstraps_through_truncation_never_through_termination(
    terminate: bool, expected: float
) -> None:
    torch.manual_seed(0)
    cfg = OffPolicyConfig(
        algo="td3",
        gamma=0.5,
        batch=32,
        segment=4,
        learning_starts=64,
        rollout_steps=1,
        updates_per_rollout=4,
        reward_scale=1.0,
        critic_lr=5e-3,
        actor_lr=1e-4,
        tau=0.1,
    )
    agent = TD3(_vec(lambda: Chain(terminate)), cfg, MLP, seed=0)
    agent.learn(500)  # 1.01-1.05 / 1.97-2.00 over seeds 0-2 (1,200 steps at tau 0.05: 2.5x the time)
    with torch.no_grad():
        feat = agent.critic.backbone.sequence(torch.tensor([[[0.75]]]), torch.ones(1, 1, dtype=torch.bool))
        q1, _ = agent.critic.q(feat, torch.zeros(1, 1, 1))
    assert float(q1) == pytest.approx(expected, abs=0.25)


class Target(gym.Env):
    """One-step task: observation x ~ U(-0.8, 0.8), reward -(a - x)²; the best action is x."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.8, 0.8))
        return np.array([self.x], np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        r = -float((float(action[0]) - self.x) ** 2)
        return np.array([self.x], np.float32), r, True, False, {}


@pytest.mark.parametrize(
    "learner", [SAC, TD3, pytest.param(ACIQN, marks=pytest.mark.slow)]  # ACIQN 12-13 s: slow since issue 54
)
def test_each_agent_learns_a_small_task(learner: type) -> None:
    cfg = OffPolicyConfig(
        algo=learner.algo,
        gamma=0.9,
        batch=64,
        segment=1,
        learning_starts=256,
        rollout_steps=1,
        updates_per_rollout=2,
        reward_scale=1.0,
        actor_lr=3e-3,
        critic_lr=3e-3,
        tau=0.05,
        init_alpha=0.01,
        target_entropy=-3.0,
    )
    agent = learner(_vec(Target, 8), cfg, MLP, seed=0)
    agent.learn(3000)
    xs = torch.linspace(-0.7, 0.7, 8)[:, None]
    with torch.no_grad():
        feat = agent.actor.backbone.sequence(xs[:, None, :], torch.ones(8, 1, dtype=torch.bool))[:, 0]
        a = agent.deterministic(feat)[:, 0]
    assert float((a - xs[:, 0]).abs().max()) < 0.2, a


# ----------------------------------------------------------------------------- the marine run
TINY = """
[run]
algo = "{algo}"
steps = 192
num_envs = 2
checkpoint_every = 96
threads = 1
[offpolicy]
demo_episodes = 2
critic_pretrain_steps = 2
learning_starts = 64
batch = 2
segment = 4
rollout_steps = 8
[network]
d_model = 16
node_hidden = 8
"""


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marineformer", "train", *args, "--no-progress"],
        capture_output=True,
        text=True,
        timeout=600,
    )


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """``marineformer train ARGS --no-progress`` in this process (the function ``python -m marineformer``
    runs, without the start of a process: issue 54): its exit status and stderr."""
    from marineformer.cli import main

    code = main(["train", *args, "--no-progress"])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_train_recipe_resumes_and_loads_as_its_method(
    tmp_path: Path, algo: str, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(TINY.format(algo=algo))
    out = tmp_path / "run"
    code, err = _run(capsys, "--config", str(recipe), "--out", str(out))
    assert code == 0, err
    cfg = json.loads(
        (out / json.loads((out / "latest.json").read_text())["checkpoint"] / "config.json").read_text()
    )
    assert cfg["algo"] == algo and cfg["method"] == f"mf-{algo}" and cfg["num_timesteps"] == 192
    assert cfg["demonstrations"]["episodes"] == 2 and cfg["recipe"]["file"] == str(recipe)
    demos_before = (out / "demos.safetensors").stat().st_mtime_ns
    # an existing --out without --resume refuses and keeps the run
    code, err = _run(capsys, "--config", str(recipe), "--out", str(out))
    assert code == 2 and "--resume" in err and len(err.strip().splitlines()) == 1
    # --resume keeps the recorded recipe and extends it with --steps; the demonstrations are reused
    code, err = _run(capsys, "--resume", str(out), "--steps", "320")
    assert code == 0, err
    cfg2 = json.loads(
        (out / json.loads((out / "latest.json").read_text())["checkpoint"] / "config.json").read_text()
    )
    assert cfg2["num_timesteps"] == 320 and cfg2["n_updates"] > cfg["n_updates"]
    assert (out / "demos.safetensors").stat().st_mtime_ns == demos_before
    # the actor is a policy of its method
    from marineformer.config import env_config_for
    from marineformer.policies.registry import make_policy

    pol = make_policy(f"mf-{algo}", env_config_for("test-2"), 2, out)
    obs = {k: np.zeros((2, *v), np.float32) for k, v in cfg["obs_shapes"].items()}
    assert pol.act(obs).shape == (2, 2)


def test_recipe_errors_name_what_to_fix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The first through ``python -m marineformer`` (the process's exit status and stderr), the others
    in this process (the same function, issue 54)."""
    recipe = tmp_path / "bad.toml"
    recipe.write_text(TINY.format(algo="sac") + "\n[offpolicy.extra]\n")
    proc = _cli("--config", str(recipe), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    assert "unknown keys ['extra']" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    for args, message in [
        (["--config", str(tmp_path / "none.toml")], "does not exist"),
        (["--algo", "sac", "--set", "offpolicy.batch=0"], "offpolicy.batch=0 is out of range"),
        (["--algo", "sac", "--set", "offpolicy.batch=many"], "offpolicy.batch='many' should be an integer"),
        (["--algo", "sac", "--set", "batch=3"], "TABLE.KEY=VALUE"),
    ]:
        code, err = _run(capsys, *args, "--out", str(tmp_path / "o"))
        assert code == 2, err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_shipped_recipes_parse() -> None:
    from marineformer.algos.ppo import PPOConfig
    from marineformer.recipes import build_dataclass, load_recipe

    root = Path(__file__).resolve().parents[1] / "configs"
    recipes = sorted(p for p in root.rglob("*.toml") if "sweeps" not in p.parts)
    assert len(recipes) >= 14  # the MarineFormer recipes (one a distill recipe) and Lin et al.'s eight
    for path in recipes:
        r = load_recipe(path)
        if "forecaster" in r:  # configs/forecaster.toml: the MPC's traffic forecaster (marineformer forecaster)
            from marineformer.mapping.forecaster import ForecasterConfig
            from marineformer.train.forecaster import ForecasterTrainConfig

            build_dataclass(ForecasterConfig, "forecaster", r["forecaster"])
            build_dataclass(ForecasterTrainConfig, "train", r["train"])
            continue
        algo = r["run"].get("algo")
        if algo is None:  # a distill recipe (configs/mf-dagger.toml)
            from marineformer.train.cli import recipe_configs

            recipe_configs(r)
            continue
        NetworkConfig.from_dict(r.get("network", {}))
        if algo == "ppo":
            build_dataclass(PPOConfig, "ppo", r.get("ppo", {}))
        else:
            cfg = build_dataclass(OffPolicyConfig, "offpolicy", {**r.get("offpolicy", {}), "algo": algo})
            assert cfg.algo == algo
        if "init" in r["run"]:
            assert (root.parent / r["run"]["init"] / "config.json").is_file()


def test_sigkill_then_resume_continues_from_the_last_checkpoint(tmp_path: Path) -> None:
    import os
    import signal
    import time

    recipe = tmp_path / "tiny.toml"
    recipe.write_text(
        TINY.format(algo="sac")
        .replace("steps = 192", "steps = 100000000")
        .replace("checkpoint_every = 96", "checkpoint_every = 32")
    )
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "marineformer",
        "train",
        "--config",
        str(recipe),
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ))
    try:
        deadline = time.monotonic() + 180
        latest = out / "latest.json"
        while time.monotonic() < deadline and proc.poll() is None:
            if latest.exists():
                cfg = json.loads(
                    (out / json.loads(latest.read_text())["checkpoint"] / "config.json").read_text()
                )
                if cfg["num_timesteps"] >= 96:
                    break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    ckpt = out / json.loads((out / "latest.json").read_text())["checkpoint"]
    done = json.loads((ckpt / "config.json").read_text())["num_timesteps"]
    assert {p.name for p in ckpt.iterdir()} >= {"config.json", "model.safetensors", "train_state.safetensors"}
    more = _cli("--resume", str(out), "--steps", str(done + 64))
    assert more.returncode == 0, more.stderr
    assert json.loads(more.stdout.strip().splitlines()[-1])["num_timesteps"] == done + 64


def test_bad_settings_are_refused_naming_the_field() -> None:
    with pytest.raises(ConfigError, match="offpolicy.buffer_rows"):
        OffPolicyConfig(buffer_rows=100, batch=32, segment=16).validate()
    with pytest.raises(ConfigError, match="offpolicy.demo_share"):
        OffPolicyConfig(demo_share=1.5).validate()
    with pytest.raises(ConfigError, match="offpolicy.demo_share"):
        OffPolicyConfig(demo_share=-0.1).validate()


class Counter(gym.Env):
    """Observation (episode id, step): episodes of 3 to 6 steps, ending by termination or truncation."""

    observation_space = gym.spaces.Box(0.0, 1e6, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    next_id = 0

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        Counter.next_id += 1
        self.id, self.t = Counter.next_id, 0
        self.length = int(self.np_random.integers(3, 7))
        return np.array([self.id, 0.0], np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        self.t += 1
        end = self.t >= self.length
        return (
            np.array([self.id, self.t], np.float32),
            float(self.t),
            end and self.id % 2 == 0,
            end and self.id % 2 == 1,
            {},
        )


def test_replay_returns_the_windows_masks_and_context_the_env_produced() -> None:
    ctx, seg = 3, 5  # a transformer-like context of 3 rows, segments of 5 trained rows
    cfg = OffPolicyConfig(algo="td3", batch=16, segment=seg, learning_starts=10**9, rollout_steps=1)
    agent = TD3(_vec(Counter, 3), cfg, MLP, seed=0)
    agent.collect(60, random_actions=True)
    segs = agent.replay.sample(256, ctx, seg, np.random.default_rng(1))
    ep, t = segs.obs["x"][..., 0], segs.obs["x"][..., 1]
    w = ctx + seg + 1
    for b in range(256):
        for r in range(w):
            # an episode (or the window) starts exactly where the env's step counter is 0
            assert segs.starts[r, b] == (r == 0 or t[r, b] == 0)
            if segs.has_next[r, b]:
                assert segs.rewards[r, b] == t[r, b] + 1
            if segs.has_next[r, b] and r + 1 < w:
                # the next row is the env's next observation of the same episode (after the last
                # transition: its final observation); terminal only where the env terminated
                assert ep[r + 1, b] == ep[r, b] and t[r + 1, b] == t[r, b] + 1
                last = not segs.has_next[r + 1, b]
                assert segs.terminal[r, b] == (last and ep[r, b] % 2 == 0)
            if segs.train[r, b]:
                # a trained row: inside the segment part, and its whole context is in the window
                assert r < ctx + seg and segs.has_next[r, b]
                assert t[r, b] <= r or r >= ctx
            elif r < ctx + seg and segs.has_next[r, b]:
                assert r < ctx and t[r, b] > r  # context only: its episode began before the window


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_pendulum_reaches_sb3(algo: str) -> None:
    """Same budget (20,000 env steps, 4 envs, one gradient step per env step of each env, batch
    256 transitions, lr 1e-3, γ 0.98, τ 0.01: rl-zoo's Pendulum-v1 settings): our deterministic
    return is within a margin of stable-baselines3's, and both clearly learn."""
    import sys

    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise

    sys.path.insert(0, str(Path(__file__).parent))
    from test_ppo import _evaluate, pendulum_env

    steps, n_envs = 20_000, 4
    kw: dict = dict(learning_rate=1e-3, gamma=0.98, tau=0.01, batch_size=256, learning_starts=1000,
                    train_freq=1, gradient_steps=n_envs, policy_kwargs={"net_arch": [64, 64]}, device="cpu")  # fmt: skip
    if algo == "td3":
        kw["action_noise"] = NormalActionNoise(np.zeros(1), 0.1 * 2.0 * np.ones(1))  # 0.1 of our ±1 scale
        kw["policy_delay"] = 2
    sb3 = (SB3SAC if algo == "sac" else SB3TD3)(
        "MlpPolicy", make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0), seed=0, **kw
    )
    sb3.learn(steps)
    r_sb3 = _evaluate(lambda o: sb3.predict(o, deterministic=True)[0])

    cfg = OffPolicyConfig(algo=algo, gamma=0.98, tau=0.01, actor_lr=1e-3, critic_lr=1e-3, batch=16, segment=16,
                          learning_starts=1000, rollout_steps=1, updates_per_rollout=n_envs, reward_scale=1.0,
                          critic_hidden=64, buffer_rows=100_000, init_log_std=0.0)  # fmt: skip
    net = NetworkConfig(arch="mlp", mlp_hidden=[64, 64], norm_obs=False)
    ours = (SAC if algo == "sac" else TD3)(pendulum_env(n_envs), cfg, net, seed=0)
    ours.learn(steps)
    state = [ours.actor.backbone.initial_state(1)]

    def act(o: np.ndarray) -> np.ndarray:
        a, state[0] = ours.predict(o[None].astype(np.float32), torch.zeros(1, dtype=torch.bool), state[0])
        return a[0]

    r_ours = _evaluate(act)
    print(f"Pendulum-v1 {algo} deterministic return: ours {r_ours:.1f}, sb3 {r_sb3:.1f}")
    assert r_ours > -400, (r_ours, r_sb3)  # a random policy: about -1200
    assert r_ours >= r_sb3 - 150, (r_ours, r_sb3)
