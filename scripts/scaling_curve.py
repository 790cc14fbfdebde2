#!/usr/bin/env python3
"""The compute-scaling curve of the DAgger students: validation SR against labels × fit steps.

    python scripts/scaling_curve.py --run runs/mf-dagger-long [--run RUN ...] [--fit-series DIR ...] \
        [--model models/mf-dagger5] --out docs/scaling.png

Every finished round of each run (``RUN/checkpoints/round-NNNN``), each checkpoint of a
``--fit-series`` directory (checkpoints copied aside from inside a fit, ``round-NNNN-step-SSSSSSS``:
a run keeps only its latest) and each ``--model`` is a point:
its labelled steps so far (``labels`` of its config) and the gradient steps of all its fits so far
(the rounds' ``grad_steps`` in its ``history``), against its success rate on 500 episodes of val-1
and of val-2 (``marineformer.evaluation.episodes.evaluate``; validation sets only, never a test set). Each
evaluation is kept under ``results/val/scaling/<run>/`` and reused, so a later call evaluates only
the new rounds. Writes the figure and ``results/val/scaling/curve.json`` (every point).

What the curve extrapolates to: for each run with at least three rounds, a straight line in
log10(compute) through the later half of its rounds, at least three (the trend where it stands
now, least squares) on each validation set, the compute at which that line reaches ``--target``
(the sensor-only MPC's 500-episode report on that set, ``results/val/mpc-<set>.json``, by
default), and that as a multiple of the run's last round. Written to
``results/val/scaling/trend.json``, drawn dotted on the figure. A fit series has none: its checkpoints sit at different points of one learning-rate schedule.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from marineformer.evaluation.episodes import evaluate
from marineformer.policies.deployment import display_path

ROOT = Path(__file__).resolve().parents[1]

SETS = ("val-1", "val-2")
CACHE = ROOT / "results" / "val" / "scaling"
TARGET_REPORT = ROOT / "results" / "val" / "mpc-{}.json"


def compute(p: dict) -> int:
    return max(1, p["labels"] * p["fit_steps"])


def trend(mine: list[dict], vs: str, target: float) -> dict:
    """A least-squares line of SR against log10(compute) through the later half of one run's points
    (sorted by compute; at least three), and where it reaches `target` (``None`` when its slope is
    not positive)."""
    import numpy as np

    later = mine[min(len(mine) // 2, len(mine) - 3) :]  # at least three points
    x = np.log10([compute(p) for p in later])
    y = np.array([p[vs] for p in later])
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (slope * x + intercept)
    # the slope's standard error (n - 2 degrees of freedom): 500-episode rates scatter by about 2 points
    se = (
        math.sqrt(float(resid @ resid) / (len(x) - 2) / float(((x - x.mean()) ** 2).sum()))
        if len(x) > 2
        else math.nan
    )
    out = {
        "set": vs,
        "fit_on": [p["checkpoint"] for p in later],
        "points_per_decade": round(100 * float(slope), 2),
        "points_per_decade_se": round(100 * se, 2),
        "intercept": float(intercept),
        "target": target,
        "last_compute": compute(mine[-1]),
        "reaches_target_at": None,
        "times_last": None,
    }
    if slope > 0:
        at = 10 ** ((target - intercept) / slope)
        out["reaches_target_at"] = float(f"{at:.3g}")
        out["times_last"] = float(f"{at / compute(mine[-1]):.3g}")
    return out


def budget(config: dict) -> tuple[int, int]:
    """(labelled steps, gradient steps of every fit so far) of a distill checkpoint's config: a
    checkpoint inside a fit (``round-NNNN-step-SSSSSSS``) counts that fit's steps so far."""
    steps = sum(int(h.get("grad_steps", 0)) for h in config.get("history", []))
    steps += int((config.get("fit_progress") or {}).get("step", 0))
    return int(config.get("labels", config.get("env_steps", 0))), steps


def point(name: str, ckpt: Path, episodes: int, cache: Path = CACHE) -> dict:
    config = json.loads((ckpt / "config.json").read_text())
    labels, steps = budget(config)
    sr = {}
    for vs in SETS:
        cached = cache / name / f"{ckpt.name}-{vs}.json"
        if cached.is_file():
            rep = json.loads(cached.read_text())
        else:
            rep = evaluate(config["method"], vs, episodes=episodes, checkpoint=display_path(ckpt))
            rep.pop("episodes")
            rep["checkpoint"] = f"{name}/{ckpt.name}"  # no path of this machine in a kept report
            cached.parent.mkdir(parents=True, exist_ok=True)
            cached.write_text(json.dumps(rep, indent=1))
        sr[vs] = rep["summary"]["success_rate"]
    return {"run": name, "checkpoint": ckpt.name, "labels": labels, "fit_steps": steps, **sr}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, action="append", default=[], help="a distill run directory")
    ap.add_argument("--model", type=Path, action="append", default=[], help="a shipped distill student")
    ap.add_argument(
        "--fit-series",
        type=Path,
        action="append",
        default=[],
        help="a directory of checkpoints copied from inside a run's fits: one series, named as the directory",
    )
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "scaling.png")
    ap.add_argument(
        "--cache", type=Path, default=CACHE, help="where the evaluations are kept (default %(default)s)"
    )
    ap.add_argument(
        "--target",
        type=float,
        nargs=2,
        metavar=("VAL1", "VAL2"),
        help="success rates (0-1) the trend is extrapolated to (default: the MPC's val-1 / val-2 reports)",
    )
    args = ap.parse_args(argv)
    if args.target is not None:
        if not all(0.0 < t <= 1.0 for t in args.target):
            ap.error(
                f"--target {args.target[0]} {args.target[1]}: give success rates in (0, 1], e.g. 0.892 0.86"
            )
        targets = dict(zip(SETS, args.target, strict=True))
    else:
        targets = {
            vs: json.loads(Path(str(TARGET_REPORT).format(vs)).read_text())["summary"]["success_rate"]
            for vs in SETS
        }
    points = []
    for run in args.run:
        rounds = sorted(p for p in (run / "checkpoints").glob("round-[0-9][0-9][0-9][0-9]") if p.is_dir())
        if not rounds:
            print(f"scaling_curve: {run} has no finished round yet", file=sys.stderr)
        points += [point(run.name, ckpt, args.episodes, args.cache) for ckpt in rounds]
    for series in args.fit_series:
        if not series.is_dir():
            ap.error(f"--fit-series {series}: no such directory (give one holding copied checkpoints)")
        kept = sorted(p for p in series.iterdir() if (p / "config.json").is_file())
        if not kept:
            print(f"scaling_curve: {series} holds no checkpoint", file=sys.stderr)
        points += [point(series.name, ckpt, args.episodes, args.cache) for ckpt in kept]
    points += [point(m.name, m, args.episodes, args.cache) for m in args.model]
    if not points:
        print("scaling_curve: no point: give --run, --fit-series or --model", file=sys.stderr)
        return 2
    args.cache.mkdir(parents=True, exist_ok=True)
    (args.cache / "curve.json").write_text(json.dumps(points, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(7.5, 4.8), dpi=110)
    ax.set_prop_cycle(color=plt.get_cmap("tab20").colors)  # 20 colours: a run and its sets stay apart
    trends = {}
    in_fit = {series.name for series in args.fit_series}
    for name in dict.fromkeys(p["run"] for p in points):
        mine = sorted((p for p in points if p["run"] == name), key=compute)
        x = [compute(p) for p in mine]
        for vs, style in zip(SETS, ("-o", "--s"), strict=True):
            (line,) = ax.plot(x, [100 * p[vs] for p in mine], style, label=f"{name} {vs}")
            if len(mine) < 3 or name in in_fit:  # a fit's checkpoints sit at points of one lr schedule
                continue
            t = trend(mine, vs, targets[vs])
            trends.setdefault(name, []).append(t)
            xs = [x[len(x) - len(t["fit_on"])]]  # the first point the line was fitted on
            xs.append(min(t["reaches_target_at"] or math.inf, x[-1] * 100))  # at most two decades on
            ys = [t["points_per_decade"] * math.log10(v) + 100 * t["intercept"] for v in xs]
            ax.plot(xs, ys, ":", color=line.get_color(), linewidth=1)
    for vs, style in zip(SETS, ("-", "--"), strict=True):
        ax.axhline(100 * targets[vs], color="grey", linestyle=style, linewidth=0.8)
        ax.annotate(
            f"target {vs} {100 * targets[vs]:.1f} %",
            (0.01, 100 * targets[vs]),
            xycoords=("axes fraction", "data"),
            fontsize=7,
            color="grey",
            va="bottom",
        )
    (args.cache / "trend.json").write_text(json.dumps(trends, indent=1))
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # decades only: no crowded labels
    ax.set_xlabel("labelled steps × gradient steps of the fits")
    ax.set_ylabel("validation success rate (%), 500 episodes")
    ax.set_title("DAgger students: validation SR against compute")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, bbox_inches="tight")
    for p in points:
        print(
            f"{p['run']} {p['checkpoint']}: {p['labels']:,} labels, {p['fit_steps']:,} fit steps: "
            f"val-1 {100 * p['val-1']:.1f} %, val-2 {100 * p['val-2']:.1f} %"
        )
    for name, ts in trends.items():
        for t in ts:
            where = (
                f"reaches {100 * t['target']:.1f} % at {t['reaches_target_at']:.3g} ({t['times_last']:.3g}x the last round)"
                if t["reaches_target_at"]
                else "does not rise"
            )
            print(
                f"{name} {t['set']} trend over {t['fit_on'][0]}..{t['fit_on'][-1]}: "
                f"{t['points_per_decade']:+.2f} ± {t['points_per_decade_se']:.2f} points per decade of compute; {where}"
            )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
