"""trainer_node in both modes: behaviour cloning from a bag, and PPO with the simulator in the loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import ros_helpers as rh

import marineformer
from marineformer.contract.bags import episode_sequences
from marineformer.sim.env import MarineNavEnv

DEMO_BAG = rh.REPO / "bags" / "demo"


def _run(ros_install: Path, ros_env: dict[str, str], params: dict[str, object], log: Path) -> str:
    proc = rh.start_node(ros_install, "marine_nav", "trainer_node", ros_env, params, log=log)
    try:
        code = proc.wait(240)
    finally:
        rh.stop(proc)
    text = log.read_text()
    assert code == 0, text[-3000:]
    assert "trainer_node: wrote" in text, text[-3000:]
    return text


@pytest.mark.slow  # issue 54: bags mode stays in the default tier with labels:=mpc
def test_trainer_node_bags_mode_clones_the_recorded_commands(ros_install, ros_env, tmp_path):
    out = tmp_path / "bc"
    params = {"mode": "bags", "bags": str(DEMO_BAG), "epochs": 120, "arch": "mlp", "out": str(out)}
    _run(ros_install, ros_env, params, tmp_path / "bc.log")
    policy = marineformer.load_policy(out)
    errs, scale = [], []
    for seq in episode_sequences(DEMO_BAG):
        policy.reset()
        for t in range(len(seq["actions"])):
            a = policy.act({k: v[t] for k, v in seq["obs"].items()})
            errs.append(np.abs(a - seq["actions"][t]))
            scale.append(np.abs(seq["actions"][t]))
    # the clone reproduces the recorded APF commands much better than a zero command does
    assert np.mean(errs) < 0.5 * np.mean(scale)


def test_trainer_node_bags_mode_can_fit_the_mpcs_labels_of_the_recorded_observations(
    ros_install, ros_env, tmp_path
):
    import json

    out = tmp_path / "mpc-bc"
    params = {
        "mode": "bags",
        "bags": str(DEMO_BAG),
        "epochs": 2,
        "arch": "mlp",
        "out": str(out),
        "labels": "mpc",
    }
    _run(ros_install, ros_env, params, tmp_path / "mpc-bc.log")
    ckpt = out / json.loads((out / "latest.json").read_text())["checkpoint"]
    assert json.loads((ckpt / "config.json").read_text())["labels"] == "mpc"
    marineformer.load_policy(out)


def test_trainer_node_sim_mode_writes_a_loadable_policy(ros_install, ros_env, tmp_path):
    out = tmp_path / "sim"
    params = {"mode": "sim", "steps": 1024, "num_envs": 8, "arch": "mlp", "out": str(out)}
    _run(ros_install, ros_env, params, tmp_path / "sim.log")
    assert (out / "latest.json").is_file()
    policy = marineformer.load_policy(out)
    a = policy.act(MarineNavEnv().reset(seed=0)[0])
    assert a.shape == (2,) and np.all(np.abs(a) <= 0.1 + 1e-6)
