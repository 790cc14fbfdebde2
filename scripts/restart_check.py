"""What ReTRy's restarts (``distill.restart_steps``) do on a run's own collection chunks.

    python scripts/restart_check.py --run RUN --round R --chunks N [--first C] [--restart-steps K] [--out FILE]

Reruns chunks C .. C+N-1 of round R of RUN's collection (its scenes and seeds follow from the run's
seed, R and the chunk: ``marineformer.algos.labelling``) with the student that drove that round (RUN's
checkpoint ``round-{R-1}``) and its teacher, once without restarts and once restarting each collision
after more than K steps from the state K steps before it (K: RUN's latest ``restart_steps``, or
the option). Prints the outcomes of the original episodes and of the restarts, and the labelled steps of
each, as JSON (``originals_unchanged``: whether the original episodes ended as without restarts; the
student's batched float32 forward can differ a little with the slots' make-up, which restarts change,
and move an episode's outcome). It drives and labels on this process, one chunk at a time; nothing is
written but ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from marineformer.algos.distill import DistillConfig
from marineformer.algos.labelling import ChunkSpec, run_chunk
from marineformer.config import EnvConfig
from marineformer.errors import CheckpointError
from marineformer.evaluation.episodes import write_report
from marineformer.nn.marineformer import NetworkConfig
from marineformer.policies.checkpoints import read_checkpoint


def check(run: Path, rnd: int, first: int, chunks: int, k: int | None) -> dict:
    if rnd < 1:
        raise CheckpointError(f"--round {rnd}: round 0's teacher drives, it has no restarts; give a round >= 1")
    ckpt = read_checkpoint(run / "checkpoints" / f"round-{rnd - 1:04d}")
    src = ckpt.config
    if src.get("algo") != "distill":
        raise CheckpointError(f"{run} is not a `marineformer distill` run")
    env_cfg = EnvConfig.from_dict(src["env"])
    net_cfg = NetworkConfig.from_dict(src["network"])
    dcfg = DistillConfig.from_dict(src["distill"])
    if k is None:  # the run's own: its latest checkpoint's (a run branched with --restart-steps took it later)
        k = DistillConfig.from_dict(read_checkpoint(run).config["distill"]).restart_steps
    if k < 1 or dcfg.chunk_episodes < 1:
        raise CheckpointError(
            f"{run}: give --restart-steps K >= 1 (the run's is {k}) on a run collected in "
            f"chunks (its chunk_episodes is {dcfg.chunk_episodes})"
        )
    plain_cfg = dataclasses.replace(dcfg, restart_steps=0, agree_threshold=0.0)
    retry_cfg = dataclasses.replace(plain_cfg, restart_steps=k)
    seed = int(src["seed"])
    plain: dict[str, int] = {}
    retry: dict[str, int] = {}
    labels = {"plain": 0, "with_restarts": 0}
    t0 = time.perf_counter()
    for c in range(first, first + chunks):
        spec = ChunkSpec(rnd, c, dcfg.chunk_episodes, teacher_drives=False)
        a = run_chunk(env_cfg, plain_cfg, net_cfg, ckpt.model, seed, spec)
        b = run_chunk(env_cfg, retry_cfg, net_cfg, ckpt.model, seed, spec)
        for tally, res in ((plain, a), (retry, b)):
            for key, v in res.outcomes.items():
                tally[key] = tally.get(key, 0) + int(v)
        labels["plain"] += a.size
        labels["with_restarts"] += b.size
    n_re = retry.get("restarts", 0)
    return {
        "run": str(run),
        "round": rnd,
        "chunks": [first, first + chunks - 1],
        "episodes": chunks * dcfg.chunk_episodes,
        "restart_steps": k,
        "plain": plain,
        "with_restarts": retry,
        "originals_unchanged": {o: retry.get(o, 0) for o in ("success", "collision", "timeout")} == plain,
        "restart_success_rate": retry.get("restart_successes", 0) / max(1, n_re),
        "labels": labels,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, required=True, help="a `marineformer distill` run directory")
    p.add_argument("--round", type=int, required=True, help="the round whose chunks are rerun (>= 1)")
    p.add_argument("--chunks", type=int, required=True, help="how many chunks")
    p.add_argument("--first", type=int, default=0, help="the first chunk (default 0)")
    p.add_argument("--restart-steps", type=int, default=None, help="K (default: the run's restart_steps)")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here (default: stdout only)")
    args = p.parse_args()
    try:
        res = check(args.run, args.round, args.first, args.chunks, args.restart_steps)
    except (CheckpointError, OSError) as exc:
        sys.exit(f"restart_check: {exc}")
    print(json.dumps(res, indent=1))
    if args.out is not None:
        write_report(args.out, res)


if __name__ == "__main__":
    main()
