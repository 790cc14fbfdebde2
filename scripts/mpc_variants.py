#!/usr/bin/env python3
"""The MPC and shield variants of docs/experiments.md (2026-12-18), on validation episodes.

    python scripts/mpc_variants.py --set val-2 --episodes 100 flow_model=grid
    python scripts/mpc_variants.py --set val-2 --episodes 100 sonar_radius=0.6
    python scripts/mpc_variants.py --set val-1 --episodes 500 --shield models/mf-dagger5 shield_margin=0.3
    python scripts/mpc_variants.py --set val-2 --episodes 500 --shield models/mf-dagger5 --handover
    python scripts/mpc_variants.py --set val-2 --episodes 100 --privileged
    python scripts/mpc_variants.py --set val-1 --episodes 500 --privileged --recipe configs/mf-dagger.toml

Each ``key=value`` overrides a field of ``MPCParams`` (values as Python literals), over its defaults
(the maps, since 2026-12-25) or, with ``--before-maps``, over the MPC before them (``MPC_BEFORE_MAPS``:
the base of every variant in docs/experiments.md up to 2026-12-25's "remember and predict"). Without
``--shield`` the MPC drives; with it the checkpoint drives under the MPC shield (``--handover``:
the MPC takes every step with an obstacle near, the check aside); ``--privileged`` plays the
sensor-level privileged planner (the ``sensor`` teacher of ``marineformer distill``) instead. Prints the summary that
``marineformer eval`` reports (episodes 0 .. N-1, 64 at a time). For validation sets only: the
test sets are evaluated once per shipped setting, with ``marineformer eval``.
"""

from __future__ import annotations

import argparse
import ast
import json

from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams, MPCPolicy, ShieldedPolicy
from marineformer.config import VALIDATION_SETS, env_config_for
from marineformer.evaluation.episodes import run_episodes, summarise, write_report
from marineformer.policies.checkpoints import load_batch_policy
from marineformer.sim.scenes import fixed_scene


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", default="val-2", choices=list(VALIDATION_SETS))
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--shield", default=None, help="a checkpoint to drive under the MPC shield")
    ap.add_argument("--handover", action="store_true", help="with --shield: the MPC drives whenever near")
    ap.add_argument("--privileged", action="store_true", help="the sensor-level privileged planner instead")
    ap.add_argument(
        "--recipe",
        default=None,
        help="with --privileged: the planner of this distill recipe's [oracle] table (e.g. configs/mf-dagger.toml) "
        "instead of the default sensor-level settings",
    )
    ap.add_argument("--out", default=None, help="write the report (every episode) here, for marineformer compare")
    ap.add_argument(
        "--before-maps", action="store_true", help="the overrides over the MPC before its maps (MPC_BEFORE_MAPS)"
    )
    ap.add_argument("overrides", nargs="*", help="MPCParams fields, key=value")
    args = ap.parse_args(argv)
    if args.handover and args.shield is None:
        ap.error("--handover needs --shield CHECKPOINT")
    kw = {}
    for item in args.overrides:
        key, _, value = item.partition("=")
        try:
            kw[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kw[key] = value  # a bare word: a string such as grid
    params = MPCParams(**((MPC_BEFORE_MAPS if args.before_maps else {}) | kw))
    cfg = env_config_for(args.set)
    scenes = [fixed_scene(args.set, k, cfg) for k in range(args.episodes)]
    n = min(64, args.episodes)
    if args.privileged:
        from marineformer.algos.distill import teacher_oracle
        from marineformer.baselines.oracle import OraclePlanner

        # the sensor teacher with the planning settings of the shipped student's labels, or a recipe's
        oc = teacher_oracle({"teacher": "sensor", "clearance": 0.6, "smoothness": 1.0, "warm_start": False})
        if args.recipe is not None:
            from marineformer.recipes import load_recipe
            from marineformer.train.cli import recipe_configs

            oc = recipe_configs(load_recipe(args.recipe))[1].oracle
        planner = OraclePlanner(cfg, oc)
        summary = summarise([planner.run(sc, k) for k, sc in enumerate(scenes)])
        print(
            json.dumps(
                {
                    "set": args.set,
                    "episodes": args.episodes,
                    "privileged": True,
                    "recipe": args.recipe,
                    "summary": summary,
                }
            )
        )
        return 0
    if args.shield is None:
        policy = MPCPolicy(cfg, n, params)
    else:
        policy = ShieldedPolicy(load_batch_policy(args.shield, n, cfg), cfg, n, params)
        if args.handover:
            policy.mpc.collides = lambda *a, **k: True  # type: ignore[method-assign]
    results = run_episodes(policy, cfg, scenes, num_envs=64)
    summary = summarise(results)
    head = {"set": args.set, "episodes": args.episodes, "shield": args.shield, "handover": args.handover,
            "before_maps": args.before_maps, "overrides": kw, "summary": summary}  # fmt: skip
    print(json.dumps(head))
    if args.out:  # a report `marineformer compare` reads (paired by episode index)
        # "precision" as `marineformer eval` records it for the MPC (which plans in float64 whatever it says)
        report = head | {"method": "mpc", "test_set": args.set, "start": 0, "precision": "float32", "episodes": results}
        write_report(args.out, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
