"""Issue 53.4, with real nodes: a policy trained with the memory features (``sensors.memory``) runs in
policy_node, which keeps the maps itself (the node's observation has none), and acts as the core does.

Every node runs from this session's colcon install in its own process group, with loopback-only
discovery and this run's ROS_DOMAIN_ID (conftest); each is stopped by signalling its group.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import ros_helpers as rh

sys.path.insert(0, str(rh.REPO / "scripts"))


def _memory_checkpoint(out: Path) -> Path:
    """An untrained small MarineFormer on the memory features' observation (its actions depend on them)."""
    from marineformer.config import env_config_for
    from marineformer.nn.config import NetworkConfig
    from marineformer.nn.marineformer import build_actor_critic
    from marineformer.policies.checkpoints import env_layout, write_checkpoint

    cfg = env_config_for("val-1").replace(sensors__memory=True).validate()
    net = build_actor_critic(NetworkConfig(d_model=32, node_hidden=16), cfg, seed=5)
    return write_checkpoint(
        out, 0, {"network": net.cfg.to_dict(), **env_layout(cfg)}, {"model.safetensors": net.state_dict()}
    )


@pytest.mark.slow  # issue 54: 17 s; tests/test_memory_features.py checks the node's MemoryPolicy against the memory env in the default tier; -m slow runs it
def test_a_memory_policy_runs_in_the_node_as_in_the_core_and_bag_eval_replays_it(
    ros_install: Path, domain_id: int, tmp_path: Path
) -> None:
    """run_episodes --check: the node's episodes of a memory checkpoint (its maps its own, fed from the
    messages) end as the core's in the memory env; bag-eval's open-loop replay through the same policy
    gives the recorded commands exactly."""
    import run_episodes

    from marineformer.evaluation.bag_eval import evaluate_bag

    ckpt = str(_memory_checkpoint(tmp_path / "mem"))
    bag = tmp_path / "bag"
    report = run_episodes.run("val-1", 3, 1, ckpt, bag, tmp_path / "logs", install=ros_install, timeout=240.0)
    assert report["errors"] == []
    want, got = run_episodes.check_against_eval(report, "val-1", 3, 1, ckpt)
    assert got == want and len(got) == 1
    replay = evaluate_bag(bag, policy=ckpt)["replay"]["summary"]
    assert replay["compared_steps"] > 20 and replay["identical_fraction"] == 1.0
