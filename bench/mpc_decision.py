#!/usr/bin/env python3
"""The MPC's decision time at batch 1 on one core: today's model against the maps and forecasts.

    python bench/mpc_decision.py [--set val-2] [--episodes 20] [--rounds 3] [--variant KEY=VALUE ...] [--out FILE.json]

Each MPC drives the set's first ``--episodes`` episodes one at a time (batch 1, one torch thread,
numba single-threaded), its ``act`` timed on every step: its maps and forecasts are updated inside
``act``, so the time is the whole decision. The baseline is the MPC as it was before the maps
(``MPC_BEFORE_MAPS``: ``flow_model="fit"``, ``static_model="sonar"``, ``forecast="cv"``), measured in the same run;
the variant defaults to the MPC's current defaults. Prints p50 / p99 / max (ms) of each and the
ratios (target: the variant's p99 <= 5 ms). The two take turns, ``--rounds`` times each, and each
one's figures pool its rounds (a shared machine's slow spell then falls on both). Prints one JSON
object.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def _time(params, set_name: str, episodes: int) -> list[float]:
    from marineformer.baselines.mpc import MPCPolicy
    from marineformer.config import env_config_for
    from marineformer.sim.scenes import fixed_scene
    from marineformer.sim.vector_env import MarineNavVectorEnv

    cfg = env_config_for(set_name)
    times: list[float] = []
    for run, k in enumerate([0, *range(episodes)]):  # episode 0 first untimed (numba compiles its kernels)
        scenes = iter([fixed_scene(set_name, k, cfg)])
        env = MarineNavVectorEnv(cfg, num_envs=1, scene_source=lambda i, s=scenes: next(s, None))
        obs, _ = env.reset()
        pol = MPCPolicy(cfg, 1, params)
        pol.reset(np.ones(1, bool))
        warm = run == 0
        while env.live.any():
            t0 = time.perf_counter()
            a = pol.act(obs)
            if not warm:
                times.append(time.perf_counter() - t0)
            obs, _, term, trunc, _ = env.step(a)
            if (term | trunc).any():
                break
    return times


def _summary(times: list[float]) -> dict[str, float]:
    x = np.asarray(times) * 1e3
    return {
        "p50_ms": float(np.percentile(x, 50)),
        "p99_ms": float(np.percentile(x, 99)),
        "max_ms": float(x.max()),
        "steps": int(x.size),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", default="val-2")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3, help="turns of each, pooled")
    ap.add_argument(
        "--variant", nargs="*", default=[], help="MPCParams fields, key=value (default: the defaults)"
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams
    from marineformer.policies.deployment import mpc_params

    base = MPCParams(**MPC_BEFORE_MAPS)
    variant = mpc_params(",".join(args.variant)) or MPCParams()
    pooled: dict[str, list[float]] = {"baseline": [], "variant": []}
    for _ in range(max(args.rounds, 1)):
        pooled["baseline"] += _time(base, args.set, args.episodes)
        pooled["variant"] += _time(variant, args.set, args.episodes)
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {platform.python_version()}",
        "set": args.set,
        "episodes": args.episodes,
        "rounds": args.rounds,
        "baseline": {"params": "MPC_BEFORE_MAPS"} | _summary(pooled["baseline"]),
        "variant": {"params": " ".join(args.variant) or "the defaults"} | _summary(pooled["variant"]),
    }
    res["ratio_p50"] = res["variant"]["p50_ms"] / res["baseline"]["p50_ms"]
    res["ratio_p99"] = res["variant"]["p99_ms"] / res["baseline"]["p99_ms"]
    res["target"] = {"variant_p99_ms": 5.0, "met": res["variant"]["p99_ms"] <= 5.0}
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
