"""Where the success rate goes: the numbers behind the README's "what limits it".

    python scripts/failure_analysis.py [--episodes 500] [--out results/failure-analysis.json]

1. *Exposure*: a USV that stays put at its start (action Δv = −0.1 every step, so
   it never moves under its own power) on the fixed test scenes, once with the
   scene's current and once with the current switched off: how often an
   above-water obstacle, which ignores the USV (SPEC §4), or the current alone
   brings about a collision within the 110 s.
2. *Current*: APF and every shipped policy on test-2 scenes with the spec's flow,
   with the vortex/source strengths the authors' code effectively uses
   ([3π, 6π], reference/PEERS.md) and with no vortices or sources, each split into
   success / static / dynamic collisions / timeouts. The policies were trained on
   the spec's flow only, so the other rows are out of distribution for them.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from marineformer.config import EnvConfig, env_config_for
from marineformer.evaluation import run_episodes, summarise
from marineformer.policies import make_policy
from marineformer.scenes import fixed_scene
from marineformer.vector_env import MarineNavVectorEnv
from marineformer.world import COLLISION, HIT_DYNAMIC, HIT_STATIC

ROOT = Path(__file__).resolve().parents[1]


def exposure(test_set: str, cfg: EnvConfig, episodes: int) -> dict[str, float]:
    scenes = iter([fixed_scene(test_set, k, cfg) for k in range(episodes)])
    env = MarineNavVectorEnv(cfg, num_envs=50, scene_source=lambda i: next(scenes, None))
    env.reset()
    hold = np.tile(np.array([-0.1, 0.0], np.float32), (env.num_envs, 1))
    n = hit_so = hit_ao = 0
    while env.live.any():
        _, _, term, trunc, info = env.step(hold)
        for i in np.flatnonzero(term | trunc):
            n += 1
            if info["outcome"][i] == COLLISION:
                hit_so += int(info["hit"][i] == HIT_STATIC)
                hit_ao += int(info["hit"][i] == HIT_DYNAMIC)
    return {"episodes": n, "collision_static_rate": hit_so / n, "collision_dynamic_rate": hit_ao / n}


def flow_variants(test_set: str) -> dict[str, EnvConfig]:
    base = env_config_for(test_set)
    return {
        "spec flow (strengths [5π, 10π])": base,
        "authors' strengths [3π, 6π]": base.replace(flow__strength_range=(3 * math.pi, 6 * math.pi)),
        "uniform stream only (no vortices / sources)": base.replace(flow__n_vortices=0, flow__n_sources=0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "failure-analysis.json")
    args = ap.parse_args()
    report: dict[str, object] = {"episodes": args.episodes, "exposure": {}, "flow": {}}

    print(
        "1. A USV that holds still at its start (no own motion), fraction of episodes ending in a collision"
    )
    print("| set | current | with a static obstacle | with a dynamic obstacle |")
    print("|---|---|---|---|")
    for ts in ("test-1", "test-2"):
        base = env_config_for(ts)
        calm = base.replace(flow__n_vortices=0, flow__n_sources=0, flow__uniform_speed=0.0)
        for label, cfg in (("spec", base), ("off", calm)):
            e = exposure(ts, cfg, args.episodes)
            report["exposure"][f"{ts} current {label}"] = e  # type: ignore[index]
            print(
                f"| {ts} | {label} | {e['collision_static_rate'] * 100:.1f} % | "
                f"{e['collision_dynamic_rate'] * 100:.1f} % |"
            )

    methods = [("APF", "apf", None)] + [
        (
            {"mf-ppo": "MF-PPO", "ppo-gru": "PPO+GRU"}.get(p.name, p.name),
            json.loads((p / "config.json").read_text())["method"],
            p,
        )
        for p in sorted((ROOT / "models").glob("*"))
        if (p / "config.json").exists()
    ]
    print()
    print(f"2. test-2 episodes 0..{args.episodes - 1} under other currents")
    print("| method | current | success | collision: static | collision: dynamic | timeout |")
    print("|---|---|---|---|---|---|")
    for label, method, ckpt in methods:
        for name, cfg in flow_variants("test-2").items():
            scenes = [fixed_scene("test-2", k, cfg) for k in range(args.episodes)]
            nb = min(64, len(scenes))
            s = summarise(run_episodes(make_policy(method, cfg, nb, ckpt), cfg, scenes, num_envs=nb))
            report["flow"][f"{label} / {name}"] = s  # type: ignore[index]
            print(
                f"| {label} | {name} | {s['success_rate'] * 100:.1f} % | {s['collision_static_rate'] * 100:.1f} % | "
                f"{s['collision_dynamic_rate'] * 100:.1f} % | {s['timeout_rate'] * 100:.1f} % |"
            )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
