"""Do a policy's evaluation numbers depend on the CPU kernels torch picks? (README, Reproducibility)

    python scripts/kernel_check.py [--checkpoint models/mf-dagger5] [--method mf-dagger]
        [--test-set test-2] [--episodes 500] [--out results/kernel-check.json]

Runs ``marineformer eval`` in a fresh process per setting, once with the CPU's own kernels and
then with torch's ATen, MKL and oneDNN held to narrower instruction sets (``ATEN_CPU_CAPABILITY``,
``MKL_CBWR``, ``ONEDNN_MAX_CPU_ISA``), which stands in for running on an older CPU, each with the
network in float32 (as trained and shipped) and in float64 (``--precision float64``). Prints, per
setting, the success rate and the total steps of the 500 episodes (equal totals: most likely the
same rollouts), and whether all settings of one precision gave the same episode outcomes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# what each setting tells torch's kernel libraries (empty: the CPU's own)
SETTINGS = {
    "this CPU's kernels": {},
    "ATen AVX2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "ATen, MKL and oneDNN AVX2": {
        "ATEN_CPU_CAPABILITY": "avx2",
        "MKL_CBWR": "AVX2",
        "ONEDNN_MAX_CPU_ISA": "AVX2",
    },
    "ATen scalar, MKL compatible, oneDNN SSE4.1": {
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_CBWR": "COMPATIBLE",
        "ONEDNN_MAX_CPU_ISA": "SSE41",
    },
}


def _eval(args: argparse.Namespace, env: dict[str, str], precision: str, out: Path) -> dict:
    cmd = [sys.executable, "-m", "marineformer.cli", "eval", "--method", args.method, "--checkpoint",
           str(args.checkpoint), "--test-set", args.test_set, "--episodes", str(args.episodes),
           "--precision", precision, "--out", str(out)]  # fmt: skip
    subprocess.run(cmd, check=True, env={**os.environ, **env}, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=Path, default=ROOT / "models" / "mf-dagger5")
    ap.add_argument("--method", default="mf-dagger")
    ap.add_argument("--test-set", default="test-2")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "kernel-check.json")
    args = ap.parse_args()
    rows, outcomes = [], {}
    print(f"{args.method} {args.checkpoint.name} on {args.test_set}, episodes 0..{args.episodes - 1}")
    print("| network | kernels | success | steps in all |")
    print("|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for precision in ("float32", "float64"):
            for name, env in SETTINGS.items():
                rep = _eval(args, env, precision, Path(tmp) / "eval.json")
                eps = rep["episodes"]
                row = {"precision": precision, "kernels": name, "env": env,
                       "success_rate": rep["summary"]["success_rate"],
                       "steps": int(sum(e["steps"] for e in eps))}  # fmt: skip
                rows.append(row)
                outcomes.setdefault(precision, []).append([(e["outcome"], e["steps"]) for e in eps])
                print(f"| {precision} | {name} | {row['success_rate'] * 100:.1f} % | {row['steps']} |")
    same = {p: all(o == runs[0] for o in runs) for p, runs in outcomes.items()}
    for p, s in same.items():
        print(
            f"{p}: every setting gave {'the same' if s else 'NOT the same'} outcome and length in every episode"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report = {"checkpoint": str(args.checkpoint.relative_to(ROOT)) if args.checkpoint.is_relative_to(ROOT)
              else str(args.checkpoint), "method": args.method, "test_set": args.test_set,
              "episodes": args.episodes, "rows": rows, "same_episodes": same}  # fmt: skip
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
