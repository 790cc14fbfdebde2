#!/usr/bin/env python3
"""Run N lock-step episodes over ROS 2: sim_node + policy_node + recorder_node, then bag-eval.

    python scripts/run_episodes.py --test-set test-2 --start 0 --episodes 3 --policy apf \
        --bag bags/run-apf --out bags/run-apf.json --plot bags/run-apf.png

Starts the recorder, the policy node and the simulator (lock-step, ends itself
after the last episode) as separate processes, each in its own process group,
DDS discovery on loopback and one ROS_DOMAIN_ID; stops the others by signalling
their groups; then evaluates the bag (:mod:`marineformer.evaluation.bag_eval`) and prints
its per-episode outcomes, which equal the core's for the same episodes driven
by the same policy (``--check`` drives them and compares: exact on this machine
in float32, on any machine with ``--precision float64``), writes the JSON
report and a trajectory plot. Without ``--bag`` the bag goes to a new folder of the system's
temporary directory (``$TMPDIR/marineformer-runs/run-<time>``, never the repository), printed at the
start and at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import rosnodes  # noqa: E402

from marineformer.contract.bags import bag_episodes, read_bag  # noqa: E402
from marineformer.evaluation.bag_eval import evaluate_bag, format_episodes  # noqa: E402

__all__ = ["run", "check_against_eval", "bag_figure", "plot_bag", "default_bag", "main"]


def default_bag() -> Path:
    """Where a run's bag goes without ``--bag``: a new folder of the system's temporary directory, so a
    run leaves nothing in the repository (issue 55.6)."""
    return Path(tempfile.gettempdir()) / "marineformer-runs" / f"run-{time.strftime('%Y%m%d-%H%M%S')}"


def run(
    test_set: str,
    start: int,
    episodes: int,
    policy: str,
    bag: Path,
    logs: Path,
    install: Path | None = None,
    timeout: float = 600.0,
    step_timeout: float = 2.0,
    shield: str = "",
    namespace: str = "",
    precision: str = "float32",
    mpc: str = "",
    node_params: dict[str, object] | None = None,
) -> dict:
    """Run the episodes, record ``bag``; returns the bag evaluation report (``shield``: the policy
    node's ``shield`` parameter, "" for none; ``namespace``: every node's ``-r __ns:=…``, "" for /usv;
    ``precision``: the node's, float32 or float64; ``mpc``: its ``mpc_params``, "" for the MPC's
    defaults; ``node_params``: more of the policy node's parameters)."""
    install = install if install is not None else rosnodes.default_install()
    env = rosnodes.node_env(install, rosnodes.domain_id())
    logs.mkdir(parents=True, exist_ok=True)
    bag.parent.mkdir(parents=True, exist_ok=True)
    procs = []
    try:
        rec = rosnodes.start(
            "marine_nav",
            "recorder_node",
            {"output": bag.resolve(), "lock_step": True},
            env,
            install,
            logs / "recorder.log",
            namespace=namespace,
        )
        procs.append(rec)
        pol = rosnodes.start(
            "marine_nav",
            "policy_node",
            {
                "model": policy,
                "shield": shield,
                "test_set": test_set,
                "lock_step": True,
                "precision": precision,
                "mpc_params": mpc,
                **(node_params or {}),
            },
            env,
            install,
            logs / "policy.log",
            namespace=namespace,
        )
        procs.append(pol)
        sim = rosnodes.start(
            "marine_sim",
            "sim_node",
            {
                "test_set": test_set,
                "episode_start": start,
                "episode_count": episodes,
                "lock_step": True,
                "wait_for_subscribers": 2,
                "shutdown_when_done": True,
                "step_timeout": step_timeout,
            },
            env,
            install,
            logs / "sim.log",
            namespace=namespace,
        )
        procs.append(sim)
        t0 = time.monotonic()
        while sim.poll() is None:
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"the episodes did not finish within {timeout} s: see {logs}/*.log")
            for p, name in ((rec, "recorder"), (pol, "policy")):
                if p.poll() is not None:
                    raise RuntimeError(f"{name}_node exited with {p.returncode}: see {logs}/{name}.log")
            time.sleep(0.1)
        if sim.returncode != 0:
            raise RuntimeError(f"sim_node exited with {sim.returncode}: see {logs}/sim.log")
    finally:
        for p in reversed(procs):
            rosnodes.stop(p)
    return evaluate_bag(bag)


def check_against_eval(
    report: dict,
    test_set: str,
    start: int,
    episodes: int,
    policy: str,
    shield: str = "",
    precision: str = "float32",
    traced: bool = True,
    mpc: str = "",
) -> tuple[list[tuple[int, str, int]], list[tuple[int, str, int]]]:
    """(index, outcome, steps) of the core evaluation of the same episodes and of the bag ``report``.

    Like with like: the core episodes are driven by the policy the node acted with
    (:func:`marineformer.policies.deployment.node_policy`: the same resolution, precision, traced forward,
    shield and ``mpc_params``, ``mpc``), at batch 1 on one torch thread, as the node acts. So a float32 check is exact on this
    machine whatever its kernels (``marineformer eval``, at batch 64 on every core with the eager
    forward, rounds the last bits of a learned action otherwise and can end an episode otherwise);
    a float64 check (``--precision float64``) equals ``marineformer eval --precision float64`` on
    every CPU.
    """
    import torch

    from marineformer.config import env_config_for
    from marineformer.evaluation.episodes import run_episodes
    from marineformer.policies.deployment import node_policy
    from marineformer.sim.scenes import fixed_scene

    made = node_policy(
        policy, env_config_for(test_set), traced=traced, precision=precision, shield=shield, mpc=mpc
    )
    idx = list(range(start, start + episodes))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the node's default (its `threads` parameter)
    try:
        scenes = [fixed_scene(test_set, k, made.cfg) for k in idx]
        ref = run_episodes(made.policy, made.cfg, scenes, num_envs=1, indices=idx)
    finally:
        torch.set_num_threads(threads)
    want = [(e["index"], e["outcome"], e["steps"]) for e in ref]
    got = [(e["index"], e["outcome"], e["steps"]) for e in report["episodes"]]
    return want, got


def _bag_policy(contents: Any) -> str:
    """What the policy node says it ran (its /diagnostics "inference" status), or "" when it did not say."""
    for _, arr in reversed(contents.messages.get("/diagnostics", [])):
        for st in arr.status:
            if st.name.endswith(": inference") and ": " in st.message:
                return str(st.message).rsplit(": ", 1)[0]
    return ""


def _bag_record(ep: Any, statics: list[tuple[float, float, float]]) -> Any:
    """The :class:`marineformer.evaluation.plots.EpisodeRecord` of one bag episode.

    A fixed-set episode (seed -1) is rebuilt in the core env: its current, static obstacles, start
    and goal, and the dynamic obstacles' tracks (they ignore the USV: a function of the scene); the
    USV path is the bag's odometry. A training scene (seed >= 0), or a fixed one whose start is not
    where the odometry starts, is drawn from the bag alone: path, start, goal and the static
    obstacles of its markers.
    """
    import numpy as np

    from marineformer.baselines.oracle import obstacle_trajectories
    from marineformer.config import env_config_for
    from marineformer.evaluation.plots import EpisodeRecord
    from marineformer.sim.env import MarineNavEnv
    from marineformer.sim.render import Layout

    test_set = str(ep.start.get("test_set", "test-2"))
    k, seed = int(ep.start["episode"]), int(ep.start.get("seed", -1))
    cfg = env_config_for(test_set)
    steps = int(ep.end.get("steps", 0))
    usv = np.array(
        [
            (m["odom"].pose.pose.position.x, m["odom"].pose.pose.position.y)
            for _, m in sorted(ep.steps.items())
            if "odom" in m
        ],
        dtype=np.float64,
    ).reshape(-1, 2)
    common = {
        "usv": usv,
        "outcome": str(ep.end.get("outcome", "timeout")),
        "path_length": float(ep.end.get("path_length", 0.0)),
        "method": "",
        "test_set": test_set,
        "episode": k,
        "hit": ep.end.get("hit"),  # absent in bags recorded before sim_node reported it
    }
    note = f"training scene (seed {seed}): from the bag alone, no current or moving obstacles"
    if seed < 0:
        env = MarineNavEnv(cfg, test_set=test_set)
        env.reset(options={"episode": k})
        assert env.scene is not None
        if len(usv) == 0 or np.allclose(usv[0], env.scene.start, atol=1e-3):
            ao = obstacle_trajectories(cfg, env.scene)[: steps + 1, : env.scene.n_dynamic]
            return EpisodeRecord(env, ao=ao, **common)
        note = "the bag's start is not the set's episode: from the bag alone, no current or moving obstacles"
    goal = None if ep.goal is None else np.array([ep.goal.pose.position.x, ep.goal.pose.position.y])
    layout = Layout(
        np.array(statics, dtype=np.float64).reshape(-1, 3),
        usv[0] if len(usv) else None,
        goal,
        cfg.world.goal_tolerance,
    )
    return EpisodeRecord(None, ao=np.zeros((len(usv), 0, 2)), layout=layout, cfg=cfg, note=note, **common)


def bag_figure(bag: Path, policy: str | None = None, rows: int | None = None) -> Any:
    """The figure :func:`plot_bag` saves: one panel per complete episode of ``bag``, each drawn as
    ``marineformer plot-episode`` draws a core episode (:func:`marineformer.evaluation.plots.draw_episodes`);
    ``policy`` names the policy in the title (default: what the bag's policy node reported); ``rows``:
    the panels' rows (default: three panels a row)."""
    from marineformer.contract.bags import BagError
    from marineformer.evaluation.plots import draw_episodes

    contents = read_bag(bag)
    episodes, ns = bag_episodes(contents)
    if not episodes:
        raise BagError(f"{bag} holds no complete episode to plot")
    statics: dict[int, list[tuple[float, float, float]]] = {}  # episode start stamp -> circles
    for _, arr in contents.messages.get(f"{ns}/markers", []):
        for m in arr.markers:
            if m.ns == "static_obstacles":
                stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                statics.setdefault(stamp, []).append((m.pose.position.x, m.pose.position.y, 0.5 * m.scale.x))
    policy = _bag_policy(contents) if policy is None else policy
    recs = [_bag_record(ep, statics.get(int(ep.start["stamp_ns"]), [])) for ep in episodes]
    return draw_episodes(recs, title=f"{bag.name}: {policy}" if policy else bag.name, rows=rows)


def plot_bag(bag: Path, png: Path, policy: str | None = None, rows: int | None = None) -> Path:
    """One panel per complete episode of a bag (:func:`bag_figure`), saved as ``png``."""
    import matplotlib.pyplot as plt

    fig = bag_figure(bag, policy, rows)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--test-set", default="test-2")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument(
        "--policy",
        default="",
        help="checkpoint dir, method, or default (default: the default policy, models/mf-dagger-long, else apf)",
    )
    ap.add_argument(
        "--bag",
        type=Path,
        default=None,
        help="bag directory to create (default: $TMPDIR/marineformer-runs/run-<time>, printed)",
    )
    ap.add_argument("--out", type=Path, default=None, help="bag evaluation JSON (default <bag>.json)")
    ap.add_argument("--plot", type=Path, default=None, help="trajectory PNG (default <bag>.png)")
    ap.add_argument("--install", type=Path, default=None, help="colcon install tree (default ./install)")
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--shield", default="", help="the policy node's safety shield: mpc (default: none)")
    ap.add_argument("--namespace", default="", help="every node's namespace (-r __ns:=…; default /usv)")
    ap.add_argument(
        "--mpc-params",
        default="",
        help="the policy node's mpc_params: MPCParams overrides for --policy mpc and --shield mpc, e.g. "
        "flow_model=map,static_model=map,forecast=learned (default: the MPC's defaults)",
    )
    ap.add_argument(
        "--precision",
        choices=("float32", "float64"),
        default="float32",
        help="the policy node's arithmetic (float64: the same episodes as marineformer eval --precision "
        "float64 on any CPU; default float32)",
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="also drive the same episodes in the core with the node's policy (its forward, precision and "
        "shield, batch 1, one thread) and compare outcomes",
    )
    args = ap.parse_args(argv)
    bag = args.bag or default_bag()
    print(f"recording to {bag} (node logs in {bag.parent / f'{bag.name}.logs'})", flush=True)
    report = run(
        args.test_set,
        args.start,
        args.episodes,
        args.policy,
        bag,
        bag.parent / f"{bag.name}.logs",
        args.install,
        args.timeout,
        shield=args.shield,
        namespace=args.namespace,
        precision=args.precision,
        mpc=args.mpc_params,
    )
    print(format_episodes(report["episodes"]))
    s = report["summary"]
    print(
        f"SR {s['success_rate'] * 100:.1f}%  collision {s['collision_rate'] * 100:.1f}%  "
        f"timeout {s['timeout_rate'] * 100:.1f}%  PL {s['path_length']}"
    )
    out = args.out or bag.parent / f"{bag.name}.json"
    out.write_text(json.dumps(report, indent=1))
    png = plot_bag(bag, args.plot or bag.parent / f"{bag.name}.png")
    print(f"bag {bag}\nreport {out}\nplot {png}")
    for err in report["errors"]:
        print(f"error: {err}", file=sys.stderr)
    if args.check:
        want, got = check_against_eval(
            report,
            args.test_set,
            args.start,
            args.episodes,
            args.policy,
            args.shield,
            args.precision,
            mpc=args.mpc_params,
        )
        print("the core episodes agree" if want == got else f"MISMATCH: core {want} vs ROS {got}")
        return 0 if want == got else 1
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
