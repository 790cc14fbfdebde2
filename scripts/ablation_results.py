"""Collect a finished ablation sweep (configs/sweeps/ablations*.toml) into results/ablations/.

    python scripts/ablation_results.py --sweep runs/ablations [--out results/ablations]

Copies each finished trial's eval reports (``<variant>-seed<S>/eval-<set>.json``) and the sweep's
table (``sweep-<name>.json``), the full method's trained policy (its final checkpoint's ``config.json`` and
``model.safetensors``: ``marineformer eval --method mf-ppo --checkpoint results/ablations/full-seed0``), and
writes the paired comparison of every variant with the full method
of the same seed on each set (``compare-<variant>-seed<S>-<set>.json``: ``marineformer compare``'s
numbers, the exact McNemar test over the same episodes). ``python scripts/make_tables.py --no-eval``
then renders Table II from them. A trial without ``done.json`` is left out and named.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

from marineformer.evaluation.episodes import paired_comparison
from marineformer.policies.checkpoints import resolve_checkpoint

ROOT = Path(__file__).resolve().parents[1]
FULL = "full"  # the variant every other is compared with
WEIGHTS = ("config.json", "model.safetensors")  # what a policy directory holds (as models/<name>/)
_TRIAL = re.compile(r"^(?P<variant>[\w.-]+)-seed(?P<seed>\d+)$")


def collect(sweep: Path, out: Path) -> list[str]:
    """Copy ``sweep``'s finished trials into ``out`` and write the comparisons; the trials copied."""
    if not (sweep / "sweep.json").is_file():
        raise SystemExit(f"{sweep} holds no sweep.json: give the --out of a marineformer sweep")
    out.mkdir(parents=True, exist_ok=True)
    shutil.copy2(sweep / "sweep.json", out / f"sweep-{sweep.name}.json")
    done: dict[tuple[str, int], Path] = {}
    for trial in sorted(p for p in sweep.iterdir() if p.is_dir() and _TRIAL.match(p.name)):
        if not (trial / "done.json").is_file():
            print(f"{trial.name}: not finished (no done.json), left out")
            continue
        m = _TRIAL.match(trial.name)
        assert m is not None
        dest = out / trial.name
        dest.mkdir(exist_ok=True)
        for f in [trial / "done.json", *sorted(trial.glob("eval-*.json"))]:
            shutil.copy2(f, dest / f.name)
        if m["variant"] == FULL:  # the full method's trained policy: its weights and config, no optimizer
            ckpt = resolve_checkpoint(trial)
            for f in WEIGHTS:
                shutil.copy2(ckpt / f, dest / f)
        done[(m["variant"], int(m["seed"]))] = dest
    for (variant, seed), dest in sorted(done.items()):
        full = done.get((FULL, seed))
        if variant == FULL or full is None:
            continue
        for report in sorted(dest.glob("eval-*.json")):
            other = full / report.name
            if not other.is_file():
                continue
            c = paired_comparison(json.loads(other.read_text()), json.loads(report.read_text()))
            c |= {"a": f"{FULL}-seed{seed}", "b": f"{variant}-seed{seed}"}
            name = f"compare-{variant}-seed{seed}-{report.stem.removeprefix('eval-')}.json"
            (out / name).write_text(json.dumps(c, indent=1) + "\n")
    return [d.name for d in done.values()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", type=Path, required=True, help="the sweep's --out directory")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "ablations")
    args = ap.parse_args()
    trials = collect(args.sweep, args.out)
    print(f"{len(trials)} finished trials in {args.out}: {', '.join(trials)}")


if __name__ == "__main__":
    main()
