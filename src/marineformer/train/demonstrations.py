"""Demonstrations: episodes of the sensor-only MPC (:mod:`marineformer.baselines.mpc`) as prior data.

Collected on training seeds (``SeedSequence((seed, 0xDE40))``, disjoint from every test and
validation set) into a :class:`~marineformer.algos.replay.SequenceReplay`, and kept in a run
directory as ``demos.safetensors`` + ``demos.json`` so a resumed run reuses them. The off-policy
trainers draw a share of every batch from them; PPO's DAPG-style term clones them.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from safetensors.numpy import load_file as load_np
from safetensors.numpy import save_file as save_np

from marineformer.algos.common.distributions import unscale_action
from marineformer.algos.replay import SequenceReplay
from marineformer.config import EnvConfig
from marineformer.errors import CheckpointError
from marineformer.policies.checkpoints import atomic_write_text
from marineformer.spaces import obs_shapes

__all__ = ["collect_demonstrations", "save_demos", "load_demos", "run_demonstrations"]


def collect_demonstrations(
    env_cfg: EnvConfig, test_set: str, episodes: int, seed: int, num_envs: int = 16, progress: bool = True
) -> tuple[SequenceReplay, dict[str, Any]]:
    """``episodes`` episodes of the sensor-only MPC on training seeds (``(seed, "demos")``)."""
    from tqdm import tqdm

    from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams, MPCPolicy
    from marineformer.sim.vector_env import MarineNavVectorEnv

    env_seed = int(np.random.SeedSequence([seed, 0xDE40]).generate_state(1)[0])
    n = min(num_envs, episodes)
    env = MarineNavVectorEnv(env_cfg, n, test_set, env_seed)
    # the MPC as it was before the maps: the demonstrations of the shipped mf-ppo / mf-sac / mf-td3
    # recipes (issue 52 made the maps the MPC's default; these recipes reproduce their models)
    mpc = MPCPolicy(env_cfg, n, MPCParams(**MPC_BEFORE_MAPS))
    space = env.single_action_space
    assert isinstance(space, gym.spaces.Box)
    low, high = space.low, space.high
    replay = SequenceReplay(obs_shapes(env_cfg), 2, episodes * (env_cfg.world.max_steps + 1))
    obs, _ = env.reset(seed=env_seed)
    mpc.reset(np.ones(n, np.bool_))
    eps: list[dict[str, list[Any]]] = [{"obs": [], "a": [], "r": []} for _ in range(n)]
    done_eps, successes, steps = 0, 0, 0
    started = n  # episodes begun that count (every env's first); later ones only while more are needed
    counts = np.ones(n, np.bool_)
    t0 = time.perf_counter()
    bar = tqdm(
        total=episodes, unit="episode", desc="demonstrations (MPC)", disable=not progress, dynamic_ncols=True
    )
    try:
        while done_eps < episodes:
            act = mpc.act(obs)
            nxt, rew, term, trunc, info = env.step(act)
            u = unscale_action(act, low, high)
            steps += n
            ended = np.logical_or(term, trunc)
            for i in range(n):
                ep = eps[i]
                ep["obs"].append({k: v[i].copy() for k, v in obs.items()})
                ep["a"].append(u[i])
                ep["r"].append(float(rew[i]))
                if ended[i]:
                    ep["obs"].append({k: v[i].copy() for k, v in info["final_obs"].items()})
                    if counts[i]:
                        o = {k: np.stack([x[k] for x in ep["obs"]]) for k in ep["obs"][0]}
                        replay.add_episode(
                            o, np.stack(ep["a"]), np.asarray(ep["r"], np.float32), bool(term[i])
                        )
                        done_eps += 1
                        successes += int(info["outcome"][i]) == 1
                        bar.update(1)
                    eps[i] = {"obs": [], "a": [], "r": []}
                    counts[i] = started < episodes  # (not the first episodes to end: no bias to short ones)
                    started += int(counts[i])
            mpc.reset(ended)
            obs = nxt
    finally:
        bar.close()
    meta = {
        "planner": "mpc (marineformer.baselines.mpc, default MPCParams)",
        "episodes": done_eps,
        "transitions": replay.transitions,
        "success_rate": successes / max(done_eps, 1),
        "env_steps": steps,
        "seconds": time.perf_counter() - t0,
        "seed": [seed, "demos"],
    }
    return replay, meta


def save_demos(run_dir: Path, replay: SequenceReplay, meta: dict[str, Any]) -> None:
    tmp = run_dir / f".demos.safetensors.tmp-{os.getpid()}"
    save_np(replay.state(), str(tmp))
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, run_dir / "demos.safetensors")
    atomic_write_text(run_dir / "demos.json", json.dumps(meta, indent=2))


def load_demos(run_dir: Path, env_cfg: EnvConfig) -> tuple[SequenceReplay, dict[str, Any]] | None:
    f, m = run_dir / "demos.safetensors", run_dir / "demos.json"
    if not (f.is_file() and m.is_file()):
        return None
    try:
        data = load_np(str(f))
        meta = json.loads(m.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(
            f"{f}: the demonstrations are unreadable ({exc}); delete demos.* to collect them again"
        ) from exc
    size = int(data["counters"][1])
    replay = SequenceReplay(obs_shapes(env_cfg), 2, max(size, 2))
    replay.load_state(data)
    return replay, meta


def run_demonstrations(
    run_dir: Path, env_cfg: EnvConfig, test_set: str, episodes: int, seed: int, progress: bool = True
) -> tuple[SequenceReplay, dict[str, Any], bool]:
    """A run's demonstrations: those in ``run_dir`` (a resumed run), else ``episodes`` collected and
    saved there. Returns (replay, meta, whether they were collected now)."""
    loaded = load_demos(run_dir, env_cfg)
    if loaded is not None:
        return loaded[0], loaded[1], False
    replay, meta = collect_demonstrations(env_cfg, test_set, episodes, seed, progress=progress)
    save_demos(run_dir, replay, meta)
    return replay, meta, True
