"""Issue 52.6, with real nodes: the policy node's map topics, recorded, reset per episode and per restarted
simulator, and the MPC with the maps reproduced over ROS (run_episodes --check, bag-eval's replay).

Every node runs from this session's colcon install in its own process group, with loopback-only
discovery and this run's ROS_DOMAIN_ID (conftest); each is stopped by signalling its group.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import ros_helpers as rh

sys.path.insert(0, str(rh.REPO / "scripts"))

MAPS_MPC = "flow_model=map,static_model=map,forecast=learned"


def _sim(ros_install: Path, env: dict[str, str], log: Path, start: int, count: int):  # noqa: ANN202
    """A lock-step test-2 simulator for episodes start .. start + count - 1 (its process)."""
    params = {
        "test_set": "test-2",
        "episode_start": start,
        "episode_count": count,
        "lock_step": True,
        "wait_for_subscribers": 2,
        "shutdown_when_done": True,
        "step_timeout": 2.0,
    }
    return rh.start_node(ros_install, "marine_sim", "sim_node", env, params, log=log)


def _run_sim(ros_install: Path, env: dict[str, str], log: Path, start: int, count: int) -> None:
    sim = _sim(ros_install, env, log, start, count)
    try:
        assert sim.wait(180) == 0, log.read_text()[-2000:]
    finally:
        rh.stop(sim)


def _crash_sim_once_its_map_shows(ros_install: Path, env: dict[str, str], log: Path, episode: int) -> None:
    """A simulator killed outright (no end or done event) mid-episode, once the policy node's static map
    of it shows a disc."""
    import os
    import signal
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from visualization_msgs.msg import MarkerArray

    from marine_msgs_py import qos
    from marineformer.contract import topics

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("map_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    shown: list[int] = []
    node.create_subscription(
        MarkerArray,
        topics.topic(topics.STATIC_MAP),
        lambda m: shown.append(len(m.markers) - 1),
        qos.MARKER_QOS,
    )
    sim = _sim(ros_install, env, log, episode, 1)
    try:
        end = time.monotonic() + 120
        while not any(shown) and time.monotonic() < end and sim.poll() is None:
            ex.spin_once(timeout_sec=0.02)
        assert any(shown) and sim.poll() is None, log.read_text()[-2000:]
        os.killpg(sim.pid, signal.SIGKILL)
        sim.wait(10)
    finally:
        rh.stop(sim)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_maps_are_published_recorded_and_start_afresh_each_episode_and_restarted_simulator(
    ros_install: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    """apf (no maps of its own: the node keeps them) over test-2 episodes 2 and 3 of one simulator, then
    episode 47 of a second one killed mid-episode, then episode 7 of a third (each restart starts its
    clock again at 1 s; after the kill only the episode start says that the world changed). The pose-jump
    reset is switched off (pose_jump 1000 m) so that the episode topic alone resets the maps. Each
    episode's static map holds only that episode's obstacles (a map carried over from another episode
    would put discs where that one's were), each forecast starts at an obstacle tracked at its step,
    every marker is in map, and the bag with the three new topics still evaluates."""
    from marine_msgs_py.markers import decode_markers
    from marine_nav.node_maps import ARROW_REACH
    from visualization_msgs.msg import Marker

    from marineformer.config import env_config_for
    from marineformer.contract import codecs, topics
    from marineformer.contract.bags import read_bag
    from marineformer.evaluation.bag_eval import evaluate_bag
    from marineformer.sim.scenes import fixed_scene

    bag = tmp_path / "bag"
    rec = rh.start_node(
        ros_install, "marine_nav", "recorder_node", ros_env, {"output": bag, "lock_step": True},
        log=tmp_path / "recorder.log",
    )  # fmt: skip
    params = {"model": "apf", "test_set": "test-2", "lock_step": True, "map_rate": 20.0, "pose_jump": 1000.0}
    pol = rh.start_node(
        ros_install, "marine_nav", "policy_node", ros_env, params, log=tmp_path / "policy.log"
    )
    try:
        _run_sim(ros_install, ros_env, tmp_path / "sim-a.log", 2, 2)
        _crash_sim_once_its_map_shows(ros_install, ros_env, tmp_path / "sim-b.log", 47)
        _run_sim(ros_install, ros_env, tmp_path / "sim-c.log", 7, 1)
    finally:
        assert rh.stop(pol) in (0, -2, 130), (tmp_path / "policy.log").read_text()[-2000:]
        rh.stop(rec)

    contents = read_bag(bag)
    ns = "/usv"
    for name in topics.MAP_TOPICS:
        assert contents.types[f"{ns}/{name}"] == "visualization_msgs/msg/MarkerArray"
    events = [(t, codecs.decode_episode(m)) for t, m in contents.messages[f"{ns}/episode"]]
    starts = [(t, e) for t, e in events if e["event"] == "start"]
    assert [e["episode"] for _, e in starts] == [2, 3, 47, 7]
    assert {e["episode"] for _, e in events if e["event"] == "end"} == {2, 3, 7}  # 47's simulator was killed
    # the simulators: a start whose stamp is not past the last one's begins another (its clock restarted)
    runs = [0] + [
        i for i in range(1, len(starts)) if starts[i][1]["stamp_ns"] <= starts[i - 1][1]["stamp_ns"]
    ]
    assert runs == [0, 2, 3]
    run_from = [starts[i][0] for i in runs]  # log time of each simulator's first event

    def run_of(t_log: int) -> int:
        return max(r for r, t0 in enumerate(run_from) if t0 <= t_log)

    def episode_of(t_log: int, stamp: int) -> int:
        r = run_of(t_log)
        mine = [e for i, (_, e) in enumerate(starts) if run_of(starts[i][0]) == r]
        return [e["episode"] for e in mine if e["stamp_ns"] <= stamp][-1]

    def by_step(name: str) -> dict[tuple[int, int], object]:
        return {
            (run_of(t), codecs.stamp_to_ns(m.header.stamp)): m for t, m in contents.messages[f"{ns}/{name}"]
        }

    odom, obstacles = by_step("odom"), by_step("obstacles")
    cfg = env_config_for("test-2")
    scenes = {k: fixed_scene("test-2", k, cfg) for k in (2, 3, 47, 7)}
    seen_discs: dict[int, int] = dict.fromkeys(scenes, 0)
    for t, msg in contents.messages[f"{ns}/{topics.STATIC_MAP}"]:
        assert msg.markers[0].action == Marker.DELETEALL
        assert {m.header.frame_id for m in msg.markers} == {"map"}
        discs = decode_markers(msg).get("static_map", [])
        if not discs:
            continue
        k = episode_of(t, codecs.stamp_to_ns(msg.markers[-1].header.stamp))
        sc = scenes[k]
        for d in discs:
            gap = np.hypot(*(sc.so_pos - d["position"][:2]).T) - sc.so_radius - d["scale"][0] / 2
            assert gap.min() <= 0.1, (k, d["position"], "a disc of another episode's map")
        seen_discs[k] += len(discs)
    # the check above is not empty: the maps of episodes on each side of a reset showed discs. Not of all
    # four: the map goes out at map_rate off the step path, and a lock-step episode on a loaded machine
    # can end before a publication falls after its first sonar return (episode 2 once, on two workers)
    assert sum(n > 0 for n in seen_discs.values()) >= 3, seen_discs
    n_forecasts = 0
    for t, msg in contents.messages[f"{ns}/{topics.FORECASTS}"]:
        strips = decode_markers(msg).get("forecasts", [])
        key = (run_of(t), codecs.stamp_to_ns(msg.markers[-1].header.stamp))
        if not strips:
            continue
        od = codecs.decode_odom(odom[key])
        _, rows, _, _ = codecs.decode_obstacles(obstacles[key], 5)
        c, s = np.cos(od.theta), np.sin(od.theta)
        world = od.position + rows[:, 0:2].astype(np.float64) @ np.array([[c, s], [-s, c]])
        for strip in strips:
            assert np.hypot(*(world - strip["points"][0, :2]).T).min() < 1e-3, (key, "a forecast of no track")
        n_forecasts += len(strips)
    assert n_forecasts > 0
    for t, msg in contents.messages[f"{ns}/{topics.CURRENT_MAP}"]:
        arrows = decode_markers(msg).get("current_map", [])
        if arrows:
            usv = codecs.decode_odom(
                odom[(run_of(t), codecs.stamp_to_ns(msg.markers[-1].header.stamp))]
            ).position
            assert max(np.hypot(*(a["points"][0, :2] - usv)) for a in arrows) <= ARROW_REACH + 1e-6
    report = evaluate_bag(bag)  # bag readers that know nothing of the maps: unchanged
    assert report["errors"] == [] and [e["index"] for e in report["episodes"]] == [2, 3, 7]
    diag = [
        st
        for _, arr in contents.messages["/diagnostics"]
        for st in arr.status
        if st.name == "policy_node: maps"
    ]
    values = {kv.key: kv.value for kv in diag[-1].values}
    assert values["pose_jumps"] == "0" and int(values["map_resets"]) >= 4


@pytest.mark.slow  # issue 54: 12 s; the MPC's default is its maps, so test_ros_nodes.py's lock-step MPC case reproduces it in the default tier; -m slow runs it
def test_lockstep_mpc_with_maps_reproduces_the_core_and_bag_eval_replays_it(
    ros_install: Path, domain_id: int, tmp_path: Path
) -> None:
    """model:=mpc with mpc_params (the maps and the learned forecasts) over ROS: run_episodes --check's
    comparison with the same MPC in the core holds, bag-eval's open-loop replay through it gives the
    recorded commands exactly, the bag holds the MPC's own forecasts, and the simulator's odometry never
    reads as a pose jump."""
    import run_episodes
    from marine_msgs_py.markers import decode_markers

    from marineformer.contract.bags import episode_sequences, read_bag
    from marineformer.evaluation.bag_eval import evaluate_bag

    bag = tmp_path / "bag"
    report = run_episodes.run(
        "val-1", 4, 2, "mpc", bag, tmp_path / "logs", install=ros_install, timeout=240.0, mpc=MAPS_MPC
    )
    assert report["errors"] == []
    want, got = run_episodes.check_against_eval(report, "val-1", 4, 2, "mpc", mpc=MAPS_MPC)
    assert got == want and len(got) == 2
    replay = evaluate_bag(bag, policy="mpc", mpc=MAPS_MPC)["replay"]["summary"]
    assert replay["compared_steps"] > 50 and replay["identical_fraction"] == 1.0
    contents = read_bag(bag)
    # the forecasts topic is recorded; whether a 2 Hz marker job fell on a step with a tracked obstacle
    # depends on the machine's speed (a loaded one gave none), so its strips are not counted here
    assert contents.messages["/usv/forecasts"]
    for _, m in contents.messages["/usv/forecasts"]:
        decode_markers(m)  # every recorded message decodes
    assert len(episode_sequences(bag)) == 2
    maps = [
        st
        for _, arr in contents.messages["/diagnostics"]
        for st in arr.status
        if st.name == "policy_node: maps"
    ]
    values = {kv.key: kv.value for kv in maps[-1].values}
    assert values["current_source"] == "model" and values["forecasts_source"] == "model"
    assert (
        values["pose_jumps"] == "0"
    )  # the simulator's odometry keeps within pose_jump (1 m) of its prediction
