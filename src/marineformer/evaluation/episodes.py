"""Evaluation on the fixed test sets (docs/spec.md §7) and the ``marineformer eval`` CLI.

Episodes ``start .. start+episodes-1`` of a test set run batched through the
vector env: each slot takes the next episode as soon as its previous one ends.
Outcomes do not depend on the batching because every slot is independent and
every method acts deterministically.

Metrics (docs/spec.md §7): success, collision and timeout rates (summing to 1) with a
95 % Wilson interval on the success rate; path length PL = mean over successful
episodes of Σ‖p_{t+1} − p_t‖ (m); mean time to goal over successes (s). The
collision rate is also split by what was hit (``c-so`` static, ``c-ao`` dynamic
obstacles), which tells avoidance failures of the two sensors apart.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from marineformer.config import EVAL_SETS, EnvConfig, env_config_for
from marineformer.devices import cpu_name
from marineformer.errors import ConfigError
from marineformer.policies.deployment import SHIELDS, display_path, with_shield
from marineformer.policies.registry import available_methods, make_policy
from marineformer.protocols import BatchPolicy
from marineformer.sim.scenes import TEST_SET_SIZE, Scene, fixed_scene
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.sim.world import HIT_NAMES, OUTCOME_NAMES

__all__ = [
    "write_report",
    "cpu_name",
    "evaluate",
    "run_episodes",
    "summarise",
    "wilson_interval",
    "mcnemar_exact_p",
    "paired_comparison",
    "format_table",
    "TABLE_KEY",
    "check_output_file",
    "register_cli",
]


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar test: the binomial test of the discordant pairs against 1/2.

    ``only_a`` episodes only A solves, ``only_b`` only B solves; the p-value of "A and B succeed
    equally often" on these paired episodes (1.0 when no episode is discordant).
    """
    if only_a < 0 or only_b < 0:
        raise ValueError("discordant counts must be >= 0")
    n = only_a + only_b
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def _load_report(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        report = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(
            f"{path}: no such file (give the JSON that `marineformer eval --out` wrote)"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(
            f"{path}: not a JSON eval report ({exc}); rerun `marineformer eval --out`"
        ) from None
    if (
        not isinstance(report, dict)
        or not isinstance(report.get("episodes"), list)
        or "test_set" not in report
    ):
        raise ConfigError(f"{path}: not an eval report (needs 'test_set' and per-episode 'episodes')")
    for e in report["episodes"]:
        if not isinstance(e, dict) or "index" not in e or "outcome" not in e:
            raise ConfigError(
                f"{path}: an episode record lacks 'index' or 'outcome'; rerun `marineformer eval --out`"
            )
    return report


def paired_comparison(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Compare two eval reports of the same episodes, episode by episode.

    Both must cover the same test set and the same episode indices (a paired design: the same
    scenes, so only the discordant episodes carry information). Returns each success rate, the
    counts of episodes both / only A / only B / neither solve, and the exact McNemar p-value.
    """
    if a["test_set"] != b["test_set"]:
        raise ConfigError(
            f"the reports are of different test sets ({a['test_set']} and {b['test_set']}): compare the same set"
        )
    sa = {int(e["index"]): e["outcome"] == "success" for e in a["episodes"]}
    sb = {int(e["index"]): e["outcome"] == "success" for e in b["episodes"]}
    if sa.keys() != sb.keys():
        raise ConfigError(
            f"the reports cover different episodes ({len(sa)} and {len(sb)}, {len(sa.keys() ^ sb.keys())} "
            "not in both): evaluate both with the same --start and --episodes"
        )
    both = sum(sa[k] and sb[k] for k in sa)
    only_a = sum(sa[k] and not sb[k] for k in sa)
    only_b = sum(sb[k] and not sa[k] for k in sa)
    n = len(sa)
    return {
        "test_set": a["test_set"],
        "episodes": n,
        "success_rate_a": (both + only_a) / n if n else 0.0,
        "success_rate_b": (both + only_b) / n if n else 0.0,
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "neither": n - both - only_a - only_b,
        "mcnemar_p": mcnemar_exact_p(only_a, only_b),
    }


def run_episodes(
    policy: BatchPolicy,
    cfg: EnvConfig,
    scenes: list[Scene],
    num_envs: int = 64,
    indices: list[int] | None = None,
    on_start: Callable[[MarineNavVectorEnv, int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every scene to its end with ``policy``; one result dict per scene, in order.

    ``on_start(env, slot, index)``, if given, is called whenever a slot has loaded a scene, before
    the policy acts on it (for policies that also read the simulator, such as a privileged planner).
    """
    indices = list(range(len(scenes))) if indices is None else indices
    n_slots = max(1, min(num_envs, len(scenes)))
    queue = iter(range(len(scenes)))
    assigned: list[int | None] = [None] * n_slots

    def source(i: int) -> Scene | None:
        k = next(queue, None)
        assigned[i] = k
        return None if k is None else scenes[k]

    env = MarineNavVectorEnv(cfg, num_envs=n_slots, scene_source=source)
    obs, _ = env.reset()
    policy.reset(np.ones(n_slots, np.bool_))
    if on_start is not None:
        for slot, first in enumerate(assigned):
            if first is not None:
                on_start(env, slot, indices[first])
    results: list[dict[str, Any] | None] = [None] * len(scenes)
    dt = cfg.world.dt
    while env.live.any():
        running = list(assigned)
        obs, reward, term, trunc, info = env.step(policy.act(obs))
        done = term | trunc
        if not done.any():
            continue
        for i in np.flatnonzero(done):
            k = running[i]
            assert k is not None
            steps = int(info["episode_length"][i])
            results[k] = {
                "index": indices[k],
                "outcome": OUTCOME_NAMES[int(info["outcome"][i])],
                "path_length": float(info["path_length"][i]),
                "steps": steps,
                "time": steps * dt,
                "return": float(info["episode_return"][i]),
            }
            hit = HIT_NAMES[int(info["hit"][i])]
            if hit is not None:
                results[k]["hit"] = hit  # type: ignore[index]
            extra = getattr(policy, "episode_info", None)  # e.g. a shield's activity in this episode
            if extra is not None:
                results[k].update(extra(int(i)))  # type: ignore[union-attr]
            if on_start is not None and env.live[i]:
                nxt = assigned[i]
                assert nxt is not None
                on_start(env, int(i), indices[nxt])
        policy.reset(done)
    return [r for r in results if r is not None]


def summarise(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(episodes)
    outcomes = [e["outcome"] for e in episodes]
    succ = [e for e in episodes if e["outcome"] == "success"]
    lo, hi = wilson_interval(len(succ), n)
    return {
        "episodes": n,
        "success_rate": len(succ) / n if n else 0.0,
        "success_ci95": [lo, hi],
        "collision_rate": outcomes.count("collision") / n if n else 0.0,
        "timeout_rate": outcomes.count("timeout") / n if n else 0.0,
        # the collision rate split by what was hit (episodes without a "hit" record count as neither)
        "collision_static_rate": sum(e.get("hit") == "static" for e in episodes) / n if n else 0.0,
        "collision_dynamic_rate": sum(e.get("hit") == "dynamic" for e in episodes) / n if n else 0.0,
        "path_length": float(np.mean([e["path_length"] for e in succ])) if succ else None,
        "time_to_goal": float(np.mean([e["time"] for e in succ])) if succ else None,
    } | _shield_summary(episodes)


def _shield_summary(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """A shielded run's share of steps the shield checked and acted on, and its time per step."""
    if not episodes or "shield_steps" not in episodes[0]:
        return {}
    steps = sum(e["steps"] for e in episodes)
    return {
        "shield_near_share": sum(e["shield_near_steps"] for e in episodes) / steps,
        "shield_share": sum(e["shield_steps"] for e in episodes) / steps,
        "shield_ms_per_step": 1e3 * sum(e["shield_seconds"] for e in episodes) / steps,
    }


def evaluate(
    method: str,
    test_set: str,
    episodes: int = TEST_SET_SIZE,
    start: int = 0,
    checkpoint: str | Path | None = None,
    num_envs: int = 64,
    precision: str = "float32",
    shield: str | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Evaluate ``method`` on episodes ``start..start+episodes-1`` of ``test_set``.

    ``device`` (:func:`marineformer.devices.resolve_device`: auto, cpu, cuda) runs a learned
    method's network there; the world stays on the CPU.

    ``precision`` "float64" runs a learned method's network in float64 (the baselines compute in
    numpy float64 anyway): the same rollouts whichever CPU kernels torch picks. ``shield`` "mpc"
    lets the sensor-only MPC check the method's actions near obstacles
    (:class:`marineformer.baselines.mpc.ShieldedPolicy`).
    """
    cfg = env_config_for(test_set)
    if episodes < 1 or start < 0 or start + episodes > TEST_SET_SIZE:
        raise ConfigError(
            f"--start {start} --episodes {episodes} is out of range: the set has episodes 0..{TEST_SET_SIZE - 1}"
        )
    idx = list(range(start, start + episodes))
    scenes = [fixed_scene(test_set, k, cfg) for k in idx]
    from marineformer.policies.checkpoints import PRECISIONS, MarineBatchPolicy

    if precision not in PRECISIONS:
        raise ConfigError(f"--precision {precision!r} is invalid: allowed {', '.join(PRECISIONS)}")
    n_slots = min(num_envs, episodes)
    from marineformer.policies.catalog import METHOD_ARCH, SHIPPED, shipped_checkpoint

    if checkpoint is None and method in SHIPPED:  # a learned method alone: its shipped policy, or refused
        checkpoint = display_path(shipped_checkpoint(method))
    if checkpoint is not None and method in METHOD_ARCH:  # the env makes the memory features of its training
        from marineformer.policies.checkpoints import memory_env_config

        cfg = memory_env_config(cfg, checkpoint)
    from marineformer.devices import resolve_device

    dev = resolve_device(device, "--device")
    policy: BatchPolicy = make_policy(method, cfg, n_slots, checkpoint)
    if isinstance(policy, MarineBatchPolicy):
        policy.set_precision(precision)
        if dev.type != "cpu":
            policy.set_device(dev)
    policy = with_shield(policy, shield, cfg, n_slots)
    t0 = time.perf_counter()
    results = run_episodes(policy, cfg, scenes, num_envs=num_envs, indices=idx)
    wall = time.perf_counter() - t0
    return {
        "method": method,
        "test_set": test_set,
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "start": start,
        "precision": precision,
        "shield": shield,
        "device": str(dev),
        "summary": summarise(results),
        "wall_seconds": wall,
        "episodes": results,
    }


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


# what format_table's columns hold (printed under the table)
TABLE_KEY = (
    "N episodes; SR success rate, SR 95% CI its Wilson interval; coll collision rate, of which c-so hit a",
    "static and c-ao a dynamic obstacle; tout timeout rate (the step limit reached without goal or collision);",
    "rates in % of N. PL (m) mean path length and T (s) mean time to goal, both over the successful episodes",
)


def format_table(reports: list[dict[str, Any]]) -> str:
    """One row per report (method, set, outcome rates, path length, time to goal), then :data:`TABLE_KEY`."""
    wm = max([10, *(len(str(r["method"])) for r in reports)])
    ws = max([7, *(len(str(r["test_set"])) for r in reports)])
    head = f"{'method':<{wm}} {'set':<{ws}} {'N':>4} {'SR':>6} {'SR 95% CI':>15} {'coll':>6} {'c-so':>6} {'c-ao':>6} {'tout':>6} {'PL (m)':>8} {'T (s)':>7}"
    lines = [head, "-" * len(head)]
    for r in reports:
        s = r["summary"]
        ci = f"[{s['success_ci95'][0] * 100:.1f}, {s['success_ci95'][1] * 100:.1f}]"
        lines.append(
            f"{r['method']:<{wm}} {r['test_set']:<{ws}} {s['episodes']:>4} {s['success_rate'] * 100:>5.1f}% {ci:>15} "
            f"{s['collision_rate'] * 100:>5.1f}% {s.get('collision_static_rate', math.nan) * 100:>5.1f}% "
            f"{s.get('collision_dynamic_rate', math.nan) * 100:>5.1f}% {s['timeout_rate'] * 100:>5.1f}% "
            f"{_fmt(s['path_length'], '8.2f')} {_fmt(s['time_to_goal'], '7.2f')}"
        )
    return "\n".join([*lines, *TABLE_KEY])


def check_output_file(out: str | Path | None, option: str = "--out") -> None:
    """Refuse an output path before the work starts: a directory, or a place that cannot be written."""
    if out is None:
        return
    path = Path(out)
    if path.is_dir():
        raise ConfigError(f"{option} {path} is a directory: give a file name (e.g. {path / 'report.json'})")
    parent = path.parent if str(path.parent) else Path(".")
    probe = parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise ConfigError(f"{option} {path}: {probe} is not a writable directory; choose another path")
    if path.exists() and not os.access(path, os.W_OK):
        raise ConfigError(f"{option} {path} is not writable; choose another path")


def _cmd_eval(args: argparse.Namespace) -> int:
    check_output_file(args.out)  # before the episodes, so that no finished evaluation is lost
    report = evaluate(
        args.method, args.test_set, args.episodes, args.start, args.checkpoint, args.num_envs, args.precision,
        args.shield, args.device,
    )  # fmt: skip
    print(format_table([report]))
    sm = report["summary"]
    if "shield_share" in sm:
        print(
            f"shield: checked {sm['shield_near_share'] * 100:.1f} % of the steps, replaced the action on "
            f"{sm['shield_share'] * 100:.1f} %, {sm['shield_ms_per_step']:.2f} ms per step"
        )
    print(f"({report['wall_seconds']:.1f} s)")
    if args.out:
        write_report(args.out, report)
    return 0


def write_report(path: Path | str, report: dict[str, Any]) -> None:
    """Write an eval or bag-eval report as JSON (its folder made), and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    print(f"wrote {out}")


def comparison_warnings(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What differs between two reports besides the policy: their precision, shield or machine."""
    out = []
    for key, what in (("precision", "arithmetic (--precision)"), ("shield", "shield (--shield)")):
        if a.get(key, None) != b.get(key, None):
            out.append(f"the reports differ in {what}: A {a.get(key)!r}, B {b.get(key)!r}")
    if (
        a.get("checkpoint") is not None
        and a.get("checkpoint") == b.get("checkpoint")
        and a["method"] == b["method"]
    ):
        out.append(f"both reports are of the same policy ({a['checkpoint']})")
    return out


def _cmd_compare(args: argparse.Namespace) -> int:
    a, b = _load_report(args.a), _load_report(args.b)
    c = paired_comparison(a, b)
    for w in comparison_warnings(a, b):
        print(f"marineformer compare: warning: {w}", file=sys.stderr)
    print(
        f"{c['test_set']}, {c['episodes']} paired episodes: A {c['success_rate_a'] * 100:.1f} %, "
        f"B {c['success_rate_b'] * 100:.1f} %\n"
        f"  both solve {c['both']}, only A {c['only_a']}, only B {c['only_b']}, neither {c['neither']}\n"
        f"  exact McNemar p = {c['mcnemar_p']:.3g} (two-sided)"
    )
    print(f"  A: {args.a}\n  B: {args.b}")
    if args.json:
        print(json.dumps(c))
    return 0


def register_cli(sub: Any) -> None:
    c = sub.add_parser(
        "compare", help="paired comparison of two eval reports of the same episodes (exact McNemar test)"
    )
    c.add_argument("a", help="eval JSON (marineformer eval --out) of policy A")
    c.add_argument("b", help="eval JSON of policy B, same test set and episodes")
    c.add_argument("--json", action="store_true", help="also print the comparison as one JSON line")
    c.set_defaults(func=_cmd_compare)
    p = sub.add_parser("eval", help="evaluate a method on a fixed test set")
    p.add_argument("--method", required=True, help=f"one of {available_methods()}")
    p.add_argument("--test-set", required=True, choices=list(EVAL_SETS))
    p.add_argument("--episodes", type=int, default=TEST_SET_SIZE)
    p.add_argument("--start", type=int, default=0)
    p.add_argument(
        "--checkpoint",
        default=None,
        help="policy directory for learned methods (default: the method's shipped policy under models/, "
        "if it has one)",
    )
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--out", default=None, help="write the JSON report here")
    p.add_argument(
        "--precision",
        choices=("float32", "float64"),
        default="float32",
        help="a learned method's arithmetic (default float32, as trained and shipped; its rollouts differ a "
        "little between CPUs whose torch kernels differ: float64 gives the same rollouts on all of them)",
    )
    p.add_argument(
        "--shield",
        choices=[s for s in SHIELDS if s],
        default=None,
        help="a safety shield around the method: 'mpc' checks its action near obstacles with the sensor-only "
        "MPC's model and replaces it when the held action collides (default: none)",
    )
    p.add_argument(
        "--device",
        default="cpu",
        help="where a learned method's network runs: cpu, cuda, cuda:N or auto (CUDA when torch sees one); "
        "the simulator stays on the CPU (default cpu)",
    )
    p.set_defaults(func=_cmd_eval)
