"""Training CLI: tiny end-to-end run, kill + resume, determinism, and checkpoint refusal."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from marineformer.algos import PPOConfig
from marineformer.config import env_config_for
from marineformer.errors import CheckpointError, ConfigError
from marineformer.policies.checkpoints import load_batch_policy, load_policy
from marineformer.policies.registry import make_policy
from marineformer.train.ppo import train

torch.set_num_threads(1)

TINY = PPOConfig(n_steps=16, n_epochs=2)


def tiny_run(out: Path, arch: str = "marineformer", steps: int = 256, seed: int = 0, **kw):
    return train(
        out,
        arch=arch,
        steps=steps,
        seed=seed,
        num_envs=4,
        checkpoint_every=10**9,
        ppo_cfg=TINY,
        progress=False,
        **kw,
    )


def latest_config(run: Path) -> dict:
    rel = json.loads((run / "latest.json").read_text())["checkpoint"]
    return json.loads((run / rel / "config.json").read_text())


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    tiny_run(out, steps=256)
    return out


def test_tiny_end_to_end_then_load_and_act(trained_run: Path) -> None:
    cfg = latest_config(trained_run)
    assert cfg["num_timesteps"] == 256 and cfg["method"] == "mf-ppo"
    assert (trained_run / "tb").is_dir() and any((trained_run / "tb").iterdir())
    from marineformer.sim.vector_env import MarineNavVectorEnv

    env = MarineNavVectorEnv(num_envs=1, seed=11)
    obs, _ = env.reset(seed=11)
    policy = load_policy(trained_run)
    policy.reset()
    for _ in range(6):
        a = policy.act({k: v[0] for k, v in obs.items()})
        assert a.shape == (2,) and np.all(np.abs(a) <= 0.1 + 1e-7)
        obs, *_ = env.step(a[None])
    # the registered method gives the same actions for the same observations
    batch = make_policy("mf-ppo", env.cfg, 1, trained_run)
    policy.reset()
    np.testing.assert_allclose(batch.act(obs), policy.act({k: v[0] for k, v in obs.items()})[None], atol=1e-6)
    from marineformer.policies.methods import untrained_policy

    untrained = untrained_policy("gru", env.cfg, 2)
    two = {k: np.repeat(v, 2, 0) for k, v in obs.items()}
    assert untrained.act(two).shape == (2, 2)


def test_same_seed_same_first_update(tmp_path: Path) -> None:
    weights = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        tiny_run(tmp_path / name, arch="gru", steps=10**6, seed=seed, max_updates=1)
        rel = json.loads((tmp_path / name / "latest.json").read_text())["checkpoint"]
        weights.append(load_file(str(tmp_path / name / rel / "model.safetensors")))
    a, b, c = weights
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_kill_and_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "marineformer.cli",
        "train",
        "--arch",
        "mlp",
        "--steps",
        "100000000",
        "--num-envs",
        "4",
        "--rollout-steps",
        "16",
        "--checkpoint-every",
        "64",
        "--seed",
        "3",
        "--threads",
        "1",
        "--no-progress",
        "--out",
        str(out),
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "latest.json").exists() and latest_config(out)["num_timesteps"] >= 128:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # no half-written checkpoint is visible; the pointer names a complete one
    steps_done = latest_config(out)["num_timesteps"]
    assert steps_done >= 128 and steps_done % 64 == 0
    ckpt = out / json.loads((out / "latest.json").read_text())["checkpoint"]
    assert {p.name for p in ckpt.iterdir()} >= {"config.json", "model.safetensors", "optimizer.safetensors"}
    saved = load_file(str(ckpt / "model.safetensors"))

    ppo = train(out, steps=steps_done + 128, resume=out, progress=False)
    assert ppo.num_timesteps == steps_done + 128  # continued from the checkpoint, not from 0
    assert ppo.n_updates == steps_done // 64 + 2
    assert ppo.policy.cfg.arch == "mlp" and ppo.num_envs == 4
    assert latest_config(out)["num_timesteps"] == steps_done + 128
    # it did start from the saved weights: the resumed run's weights moved away from them
    assert any(not torch.equal(saved[k], v) for k, v in ppo.policy.state_dict().items())


# ----------------------------------------------------------------------------- refusal


def _copy_ckpt(run: Path, dst: Path) -> Path:
    import shutil

    rel = json.loads((run / "latest.json").read_text())["checkpoint"]
    shutil.copytree(run / rel, dst)
    return dst


def test_refuses_mismatched_shapes(trained_run: Path, tmp_path: Path) -> None:
    ckpt = _copy_ckpt(trained_run, tmp_path / "ck")
    tensors = load_file(str(ckpt / "model.safetensors"))
    key = "actor_mean.weight"
    tensors[key] = torch.zeros(2, 32)
    save_file(tensors, str(ckpt / "model.safetensors"))
    with pytest.raises(CheckpointError, match=r"actor_mean\.weight.*\(2, 32\).*\(2, 64\)"):
        load_policy(ckpt)


def test_refuses_mismatched_config(trained_run: Path, tmp_path: Path) -> None:
    ckpt = _copy_ckpt(trained_run, tmp_path / "ck")
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["network"]["d_model"] = 32  # weights are d = 64
    (ckpt / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="shape"):
        load_policy(ckpt)
    cfg["network"]["d_model"] = 64
    cfg["network"]["arch"] = "gru"  # other tensor names
    (ckpt / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="missing tensors"):
        load_policy(ckpt)
    cfg["network"] = {"arch": "marineformer", "widht": 64}
    (ckpt / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="widht"):
        load_policy(ckpt)
    cfg["format"] = "something-else"
    (ckpt / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="format"):
        load_policy(ckpt)


def test_refuses_other_env_layout_arch_or_path(trained_run: Path, tmp_path: Path) -> None:
    other = env_config_for("test-2").replace(sensors__n_beams=7)
    with pytest.raises(CheckpointError, match=r"'so' has shape \(7, 2\).*\(11, 2\)"):
        load_batch_policy(trained_run, env_cfg=other)
    with pytest.raises(CheckpointError, match="ppo-gru = gru"):
        make_policy("ppo-gru", env_config_for("test-2"), 1, trained_run)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="neither a checkpoint"):
        load_policy(tmp_path / "empty")


def test_cli_ppo_options_are_checked(trained_run: Path, tmp_path: Path, capsys) -> None:
    from marineformer.cli import main

    # a resumed run keeps its checkpoint's hyperparameters
    assert main(["train", "--resume", str(trained_run), "--steps", "10", "--gamma", "0.9"]) == 2
    assert "keeps its checkpoint's PPO settings" in capsys.readouterr().err
    # out-of-range values are refused before any training
    assert main(["train", "--out", str(tmp_path / "r"), "--steps", "10", "--gamma", "1.5"]) == 2
    assert "ppo.gamma=1.5 is out of range" in capsys.readouterr().err
    assert not (tmp_path / "r" / "checkpoints").exists()
    assert main(["train", "--out", str(tmp_path / "r"), "--steps", "10", "--node-heads", "3"]) == 2
    assert "node_heads=3 is invalid" in capsys.readouterr().err
    assert not (tmp_path / "r" / "checkpoints").exists()


def test_ppo_and_network_options_are_generated_from_their_dataclasses(tmp_path: Path) -> None:
    """One option per PPOConfig field (the old short forms too), its help the field's comment and its
    default the dataclass's; a given option reaches the run's recorded config."""
    import argparse
    import dataclasses

    from marineformer.cli import build_parser, main
    from marineformer.nn.config import NetworkConfig
    from marineformer.recipes import field_docs
    from marineformer.train.cli import NODE_OPTIONS

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    by_dest = {a.dest: a for a in sub.choices["train"]._actions}
    docs = field_docs(PPOConfig)
    for f in dataclasses.fields(PPOConfig):
        action = by_dest[f"ppo.{f.name}"]
        assert "--" + f.name.replace("_", "-") in action.option_strings
        assert f"default {getattr(PPOConfig(), f.name)}" in action.help, action.help
        assert docs[f.name] in action.help
    assert {"--lr", "--rollout-steps", "--critic-warmup"} <= set(sub.choices["train"]._option_string_actions)
    for name in NODE_OPTIONS:
        assert f"default {getattr(NetworkConfig(), name)}" in by_dest[name].help
    out = tmp_path / "r"
    args = ["train", "--arch", "mlp", "--out", str(out), "--steps", "32", "--num-envs", "2", "--threads", "1"]
    assert main([*args, "--rollout-steps", "16", "--vf-coef", "0.7", "--no-anneal-lr", "--no-progress"]) == 0
    ppo = latest_config(out)["ppo"]
    assert (ppo["n_steps"], ppo["vf_coef"], ppo["anneal_lr"]) == (16, 0.7, False)


def test_field_docs_read_the_comment_on_a_fields_line_or_above_it() -> None:
    from marineformer.recipes import field_docs

    @dataclasses.dataclass
    class Toy:
        a: int = 1  # the first
        # the second, told
        # over two lines
        b: float = 2.0
        c: str = ""

    assert field_docs(Toy) == {"a": "the first", "b": "the second, told over two lines"}


def _endless_run(out: Path, checkpoint_every: int, sigint: signal.Handlers) -> subprocess.Popen[str]:
    """A tiny MLP PPO run with a total it never reaches, started with SIGINT set to ``sigint``."""
    cmd = [sys.executable, "-m", "marineformer", "train", "--arch", "mlp", "--steps", "100000000",
           "--num-envs", "4", "--rollout-steps", "16", "--checkpoint-every", str(checkpoint_every),
           "--threads", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    return subprocess.Popen(
        cmd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, sigint),
    )


def _signal_when(proc: subprocess.Popen, sig: int, ready: Callable[[], None]) -> str:
    """``ready()``, then ``sig`` to the run; its stderr. The run never outlives the test."""
    try:
        ready()
        proc.send_signal(sig)
        return proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_ctrl_c_saves_a_checkpoint_and_resume_keeps_the_recorded_total(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _endless_run(out, checkpoint_every=64, sigint=signal.SIG_DFL)  # as a terminal starts it

    err = _signal_when(proc, signal.SIGINT, lambda: _first_checkpoint(proc, out))
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted: saved" in lines[0] and f"--resume {out}" in lines[0], err
    cfg = latest_config(out)
    assert cfg["steps"] == 100_000_000 and cfg["num_timesteps"] % 64 == 0 and cfg["num_timesteps"] > 0
    # --resume without --steps keeps the recorded total: its linear lr schedule is unchanged
    from marineformer.cli import main

    ns = __import__("argparse").Namespace
    from marineformer.train import cli

    seen: dict = {}
    real = cli.train
    try:
        cli.train = lambda out, **kw: seen.update(kw) or ns(num_timesteps=0, n_updates=0)  # type: ignore[assignment]
        assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    finally:
        cli.train = real  # type: ignore[assignment]
    assert seen["steps"] == 100_000_000


def test_a_recipe_sets_the_reward_terms_and_the_network(tmp_path: Path) -> None:
    """An ablation is a recipe with [reward] / [network] values (configs/sweeps/ablations.toml)."""
    from marineformer.cli import main

    recipe = tmp_path / "r.toml"
    recipe.write_text(
        '[run]\nalgo = "ppo"\narch = "marineformer"\nsteps = 64\nnum_envs = 2\nthreads = 1\n'
        "[ppo]\nn_steps = 32\nn_epochs = 1\n[network]\nd_model = 16\nnode_hidden = 8\n"
    )
    out = tmp_path / "run"
    args = [
        "train",
        "--config",
        str(recipe),
        "--set",
        "reward.use_ao=false",
        "--set",
        "network.no_align=true",
    ]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    cfg = latest_config(out)
    assert cfg["env"]["reward"]["use_ao"] is False and cfg["env"]["reward"]["use_so"] is True
    assert cfg["network"]["no_align"] is True and cfg["network"]["d_model"] == 16
    assert cfg["ppo"]["n_steps"] == 32 and cfg["steps"] == 64
    assert main([*args, "--set", "reward.use_xx=false", "--out", str(tmp_path / "x"), "--no-progress"]) == 2


def test_behaviour_cloning_from_a_bag_is_a_core_algorithm(tmp_path: Path) -> None:
    """algos.bc fits a network to a bag's recorded commands and saves it with the trainers'
    checkpoint layer, without building an env or a PPO learner (trainer_node mode:=bags uses it)."""
    from marineformer.contract.bags import episode_sequences
    from marineformer.train.bags import behaviour_clone

    bag = Path(__file__).resolve().parents[1] / "bags" / "demo"
    ckpt = behaviour_clone([bag], tmp_path / "bc", arch="mlp", epochs=120)
    assert (tmp_path / "bc" / "latest.json").is_file() and ckpt.is_dir()
    policy = load_policy(tmp_path / "bc")
    errs, scale = [], []
    for seq in episode_sequences(bag):
        policy.reset()
        for t in range(len(seq["actions"])):
            errs.append(np.abs(policy.act({k: v[t] for k, v in seq["obs"].items()}) - seq["actions"][t]))
            scale.append(np.abs(seq["actions"][t]))
    assert np.mean(errs) < 0.5 * np.mean(scale)  # much closer to the recorded commands than a zero command


def test_the_mpc_labels_a_recorded_episode_as_it_drove_it(tmp_path: Path) -> None:
    """mpc_labels (trainer_node labels:=mpc) of an episode the MPC drove gives back its commands: the
    MPC sees the recorded observations in order and is told each recorded command, as it was live."""
    from marineformer.algos.bc import mpc_labels
    from marineformer.baselines.mpc import MPCPolicy
    from marineformer.config import env_config_for
    from marineformer.sim.vector_env import MarineNavVectorEnv
    from marineformer.train.bags import behaviour_clone

    cfg = env_config_for("val-2")
    env, mpc = MarineNavVectorEnv(cfg, 1, seed=11), MPCPolicy(cfg, 1)
    obs, _ = env.reset(seed=11)
    seen, acts = [], []
    for _ in range(60):
        seen.append(obs)
        acts.append(mpc.act(obs)[0])
        obs, _, term, trunc, _ = env.step(acts[-1][None])
        if term[0] or trunc[0]:
            break
    rec = {k: np.concatenate([o[k] for o in seen]) for k in seen[0]}
    labels = mpc_labels(rec, np.stack(acts), cfg)
    v = rec["ego"][:, 6]
    effective = np.stack(acts).astype(np.float64)
    effective[:, 0] = np.clip(v + effective[:, 0], 0.0, cfg.world.max_steer_speed) - v
    np.testing.assert_allclose(labels, effective, atol=1e-6)
    bag = Path(__file__).resolve().parents[1] / "bags" / "demo"
    behaviour_clone([bag], tmp_path / "bc", arch="mlp", epochs=1, labels="mpc")
    conf = json.loads(
        (
            tmp_path
            / "bc"
            / json.loads((tmp_path / "bc" / "latest.json").read_text())["checkpoint"]
            / "config.json"
        ).read_text()
    )
    assert conf["labels"] == "mpc" and conf["source"] == "mpc-labelled bags"
    with pytest.raises(ConfigError, match="labels='oracle' is invalid: allowed recorded, mpc"):
        behaviour_clone([bag], tmp_path / "bc2", labels="oracle")


def _first_checkpoint(proc: subprocess.Popen, out: Path) -> None:
    """Until the run has saved its first checkpoint (it is training), or ended, or 120 s."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not (out / "latest.json").exists():
        time.sleep(0.2)
    time.sleep(0.5)


def test_sigterm_stops_a_run_like_ctrl_c(tmp_path: Path) -> None:
    """`kill PID` (SIGTERM) saves a checkpoint and ends with one line, also for a run started in the
    background, where SIGINT is ignored."""
    out = tmp_path / "run"
    proc = _endless_run(out, checkpoint_every=64, sigint=signal.SIG_IGN)  # as `cmd &` starts it

    def training() -> None:  # a fixed sleep was too short on a loaded machine (no step yet)
        _first_checkpoint(proc, out)
        assert proc.poll() is None
        first[0] = latest_config(out)["num_timesteps"]

    first = [0]
    err = _signal_when(proc, signal.SIGTERM, training)
    assert proc.returncode == 130, err
    assert "interrupted: saved" in err.strip().splitlines()[-1], err
    assert latest_config(out)["num_timesteps"] >= first[0] > 0
