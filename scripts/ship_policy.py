"""Ship a trained policy under models/: weights + config, its evaluation, its training curve.

    python scripts/ship_policy.py --run runs/mf-ppo --name mf-ppo
    python scripts/ship_policy.py --name mf-ppo --reference-only

Copies the run's latest checkpoint's ``config.json`` and ``model.safetensors`` (not
the optimizer state) to ``models/<name>/``, evaluates it with ``marineformer eval``
on both test sets (500 episodes each, deterministic actions) into
``models/<name>/eval-test-{1,2}.json``, runs the first test-2 episodes again with the network in
float64 into ``models/<name>/reference-float64.json`` (rollouts that every CPU reproduces, for
``tests/test_models.py``; ``--reference-only`` writes just that file for a policy already shipped),
draws ``training_curve.png`` from the run's
TensorBoard logs, and writes ``models/<name>/report.json`` with the training budget:
env steps, wall-clock hours (the summed active spans of the TensorBoard log, so
resumed runs add up), and the machine. A run started with ``marineformer train
--init`` from a ``marineformer distill`` student adds the distillation's env steps
and wall-clock to the budget and lists both stages.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from marineformer.algos.offpolicy import ALGOS as OFFPOLICY_ALGOS  # noqa: E402
from marineformer.devices import machine  # noqa: E402
from marineformer.evaluation.episodes import evaluate  # noqa: E402
from marineformer.policies.checkpoints import resolve_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GAP_S = 600.0  # a pause longer than this between two logged updates is not training time
REFERENCE = "reference-float64.json"
REFERENCE_EPISODES = 24  # float64 rollouts of the first test-2 episodes, for the reproducibility test


def _machine() -> dict[str, Any]:
    return {**machine(), "python": platform.python_version()}


def write_reference(dest: Path) -> dict[str, Any]:
    """Evaluate the shipped policy in ``dest`` on the first test-2 episodes in float64; write REFERENCE."""
    method = json.loads((dest / "config.json").read_text())["method"]
    rep = evaluate(method, "test-2", episodes=REFERENCE_EPISODES, checkpoint=dest, precision="float64")
    rep["checkpoint"] = f"models/{dest.name}"
    rep["machine"] = _machine()
    (dest / REFERENCE).write_text(json.dumps(rep, indent=1))
    return rep


def _scalars(run: Path) -> dict[str, list[tuple[float, int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[tuple[float, int, float]]] = {}
    for ev in sorted((run / "tb").glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(ev), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.wall_time, e.step, e.value) for e in acc.Scalars(tag))
    for v in out.values():
        v.sort(key=lambda x: (x[1], x[0]))
    return out


def _active_hours(points: list[tuple[float, int, float]]) -> float:
    times = sorted(t for t, _, _ in points)
    return sum(b - a for a, b in zip(times, times[1:]) if b - a < GAP_S) / 3600.0


def _two_panels(
    panels: list[tuple[list[float], list[float], str, str]], title: str, note: str, out: Path
) -> None:
    """A 1x2 figure of (x in millions of env steps, y, y label, line style) panels."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110)
    for ax, (xs, ys, label, style) in zip(axes, panels, strict=True):
        ax.plot(xs, ys, style, lw=1)
        ax.set_xlabel("env steps (millions)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.text(0.01, 0.01, note, fontsize=7, color="0.4")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _curve(scalars: dict[str, list[tuple[float, int, float]]], steps: int, title: str, out: Path) -> None:
    panels = []
    for tag, label in (
        ("rollout/success_rate", "success rate, recently ended training episodes"),
        ("rollout/episode_return", "episode return"),
    ):
        pts = [p for p in scalars.get(tag, []) if p[1] <= steps]
        panels.append(([s / 1e6 for _, s, _ in pts], [v for _, _, v in pts], label, "-"))
    note = (
        "training episodes that ended in each window (short episodes end more often, so this "
        "runs above the test-set success rate)"
    )
    _two_panels(panels, title, note, out)


def _distill_curve(config: dict, title: str, out: Path) -> None:
    """Per DAgger round: the success rate of the episodes the driver (oracle in round 0, then the student)
    ended, and the fit loss."""
    hist = config["history"]
    steps = [h["env_steps"] / 1e6 for h in hist]
    panels = [
        (steps, [h["driver_success_rate"] for h in hist], "success rate of the round's episodes", "o-"),
        (steps, [h["loss"] for h in hist], "imitation loss after the round's fit", "o-"),
    ]
    note = "round 0: the oracle drives; later rounds: the student drives, the oracle labels"
    _two_panels(panels, title, note, out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, help="training run directory (with latest.json, tb/)")
    ap.add_argument("--name", required=True, help="models/<name>")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument(
        "--note",
        action="append",
        default=[],
        help="a line on how the budget was spent (e.g. cores shared with another run); repeatable",
    )
    ap.add_argument("--card-only", action="store_true", help="only (re)write models/<name>/README.md")
    ap.add_argument(
        "--reuse-evals",
        action="store_true",
        help="keep models/<name>/eval-test-*.json of these same weights (a rerun after a failure)",
    )
    ap.add_argument(
        "--reference-only",
        action="store_true",
        help=f"only (re)write models/<name>/{REFERENCE} for a policy already shipped (no --run)",
    )
    args = ap.parse_args()

    dest = ROOT / "models" / args.name
    if args.card_only:
        print(write_card(dest))
        return
    if args.reference_only:
        if not (dest / "config.json").is_file():
            raise SystemExit(f"{dest} holds no shipped policy (config.json): ship it first, with --run")
        rep = write_reference(dest)
        print(f"{args.name}: wrote {REFERENCE} ({rep['summary']['episodes']} test-2 episodes, float64)")
        return
    if args.run is None:
        ap.error("--run RUN is required (unless --reference-only)")
    ckpt = resolve_checkpoint(args.run)
    # --run may name one checkpoint (chosen on the validation sets): its run directory has the logs
    run_dir = args.run if (args.run / "latest.json").exists() else ckpt.parent.parent
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("config.json", "model.safetensors"):
        shutil.copy2(ckpt / f, dest / f)
    config = json.loads((dest / "config.json").read_text())
    method = config["method"]

    evals = {}
    for test_set in ("test-1", "test-2"):
        done = dest / f"eval-{test_set}.json"
        if args.reuse_evals and done.is_file():  # the same weights were evaluated already (a rerun)
            evals[test_set] = json.loads(done.read_text())["summary"]
            continue
        rep = evaluate(method, test_set, episodes=args.episodes, checkpoint=dest)
        rep["checkpoint"] = f"models/{args.name}"
        (dest / f"eval-{test_set}.json").write_text(json.dumps(rep, indent=1))
        evals[test_set] = rep["summary"]
        s = rep["summary"]
        print(f"{args.name} {test_set}: SR {s['success_rate'] * 100:.1f}% PL {s['path_length']}")
    write_reference(dest)

    init = config.get("init")  # set when the run started from a `marineformer distill` student
    if config.get("algo") == "distill":  # a DAgger student: its budget and curve are in config.json
        steps = int(config["env_steps"])
        hours = float(config["wall_clock_s"]) / 3600.0
        _distill_curve(
            config, f"{args.name}: {config['network']['arch']} DAgger student", dest / "training_curve.png"
        )
        stages: list[dict[str, Any]] = [{"stage": "distill", "env_steps": steps, "wall_clock_hours": hours}]
    elif config.get("algo") in OFFPOLICY_ALGOS:  # off-policy: its stages' wall clock is in config.json
        scalars = _scalars(run_dir)
        steps = int(config["num_timesteps"])
        st = config.get("stages", {})
        algo = {"aciqn": "AC-IQN"}.get(config["algo"], config["algo"].upper())
        stages = []
        demo = config.get("demonstrations")
        if demo:
            stages.append(_demo_stage(demo, float(st.get("demonstrations_s", demo["seconds"]))))
        pre = int(config["offpolicy"].get("critic_pretrain_steps", 0))
        if pre:
            stages.append(
                {
                    "stage": f"critic pre-training ({pre} gradient steps on the demonstrations)",
                    "env_steps": 0,
                    "wall_clock_hours": float(st.get("critic_pretrain_s", 0.0)) / 3600.0,
                }
            )
        hours_rl = float(st.get("rl_s", 0.0)) / 3600.0
        stages.append({"stage": algo, "env_steps": steps, "wall_clock_hours": hours_rl})
        _curve(
            scalars,
            steps,
            f"{args.name}: {config['network']['arch']} {algo}{' (from distilled weights)' if init else ''} on "
            f"{config['test_set']} scenes ({steps / 1e6:.2f} M steps, {sum(x['wall_clock_hours'] for x in stages):.2f} h)",
            dest / "training_curve.png",
        )
    else:
        scalars = _scalars(run_dir)
        steps = int(config["num_timesteps"])
        hours = _active_hours([p for p in scalars.get("time/steps_per_second", []) if p[1] <= steps])
        _curve(
            scalars,
            steps,
            f"{args.name}: {config['network']['arch']} PPO{' (from distilled weights)' if init else ''} on "
            f"{config['test_set']} scenes ({steps / 1e6:.1f} M PPO steps, {hours:.2f} h)",
            dest / "training_curve.png",
        )
        stages = [{"stage": "PPO", "env_steps": steps, "wall_clock_hours": hours}]
        demo = config.get("demonstrations")
        if demo:  # the DAPG term's demonstrations (collected before the first update)
            stages.insert(0, _demo_stage(demo, float(demo["seconds"])))
    if init is not None:
        stages.insert(
            0,
            {
                "stage": f"{init['algo']} ({init.get('role', 'initial weights')})",
                "env_steps": int(init["env_steps"]),
                "wall_clock_hours": float(_init_wall_clock_s(init)) / 3600.0,
            },
        )
    report = {
        "name": args.name,
        "method": method,
        "arch": config["network"]["arch"],
        "trained_on": f"{config['test_set']} distribution, training seeds (seed {config['seed']})",
        "env_steps": sum(st["env_steps"] for st in stages),
        "updates": config.get("n_updates", config.get("round")),
        "wall_clock_hours": sum(st["wall_clock_hours"] for st in stages),
        "stages": stages,
        "machine": _machine(),
        "parameters": config["num_parameters"],
        "evaluation": evals,
        "training_notes": args.note,
        "evaluation_command": f"marineformer eval --method {method} --checkpoint models/{args.name} "
        f"--test-set SET --episodes {args.episodes}",
    }
    report["selection"] = (
        "Choices between runs, checkpoints and settings were made on the validation sets (val-1, val-2) "
        "or on training seeds; the test sets were run once for this policy, at shipping."
    )
    recipe = config.get("recipe") or {}
    if recipe.get("file"):
        report["recipe"] = recipe["file"]
    (dest / "report.json").write_text(json.dumps(report, indent=1))
    write_card(dest)
    print(json.dumps(report, indent=1))


def _demo_stage(demo: dict[str, Any], seconds: float) -> dict[str, Any]:
    """The budget line of a run's MPC demonstrations."""
    return {
        "stage": f"demonstrations ({demo['episodes']} MPC episodes, SR {demo['success_rate'] * 100:.1f} %)",
        "env_steps": int(demo["env_steps"]),
        "wall_clock_hours": seconds / 3600.0,
    }


def _init_wall_clock_s(init: dict[str, Any]) -> float:
    """The starting checkpoint's training wall clock (recorded with the run, else read from it)."""
    secs = init.get("wall_clock_s")
    if secs is None:
        cfg = ROOT / str(init["checkpoint"]) / "config.json"
        if cfg.is_file():
            secs = json.loads(cfg.read_text()).get("wall_clock_s")
    return float(secs or 0.0)


def _pct(s: dict[str, Any]) -> str:
    lo, hi = s["success_ci95"]
    return f"{s['success_rate'] * 100:.1f} % [{lo * 100:.1f}, {hi * 100:.1f}]"


def write_card(dest: Path) -> Path:
    """``models/<name>/README.md``, the model card, from its report.json, config.json and the
    validation reports under results/val/ (regenerated by ``--card-only``)."""
    rep = json.loads((dest / "report.json").read_text())
    cfg = json.loads((dest / "config.json").read_text())
    name, method = rep["name"], rep["method"]
    lines = [
        f"# {name}",
        "",
        f"Method `{method}` ({rep['arch']} network, {rep['parameters']:,} parameters), trained on the "
        f"{rep['trained_on']}. Generated by `python scripts/ship_policy.py --name {name} --card-only`.",
        "",
        "## Results (500 episodes per set, deterministic, float32)",
        "",
        "| set | SR (95 % CI) | collision | timeout | PL (m) |",
        "|---|---|---|---|---|",
    ]
    rows = []
    for vs in ("val-1", "val-2"):
        f = ROOT / "results" / "val" / f"{name}-{vs}.json"
        if f.is_file():
            rows.append((vs, json.loads(f.read_text())["summary"]))
    rows += [(ts, s) for ts, s in rep["evaluation"].items()]
    for set_name, s in rows:
        lines.append(
            f"| {set_name} | {_pct(s)} | {s['collision_rate'] * 100:.1f} % | {s['timeout_rate'] * 100:.1f} % | "
            f"{s['path_length']:.2f} |"
        )
    selection = rep.get(
        "selection",
        "Shipped before the validation sets existed: its test-set numbers were among those it was picked "
        "by, so the validation rows are the unbiased ones.",
    )
    lines += [
        "",
        selection,
        "",
        "## Budget",
        "",
        f"{rep['env_steps']:,} env steps, {rep['wall_clock_hours']:.2f} h of wall clock on "
        f"{rep['machine']['cores']} cores ({rep['machine']['cpu']}, torch {rep['machine']['torch']}):",
        "",
    ]
    for st in rep.get("stages", []):
        lines.append(f"- {st['stage']}: {st['env_steps']:,} env steps, {st['wall_clock_hours']:.2f} h")
    for note in rep.get("training_notes", []):
        lines.append(f"- {note}")
    pieces = cfg.get("pieces") or []
    if pieces:  # every start and resume of the run (runs written before pieces were recorded: none)
        lines += ["", f"Run in {len(pieces)} piece{'s' * (len(pieces) != 1)} (a start and its resumes):", ""]
        lines += [
            "| piece | started (UTC) | machine | from | to | wall clock (h) |",
            "|---|---|---|---|---|---|",
        ]
        rounds = (cfg.get("distill") or {}).get("rounds")  # a distill run's last piece ends its recipe
        for k, pc in enumerate(pieces):
            m = pc.get("machine", {})
            where = f"{m.get('cpu', '?')} ({m.get('cpu_capability', '?')}), {m.get('cores', '?')} cores, {pc.get('device', 'cpu')}"
            span = (
                [
                    f"the end ({rounds} rounds)"
                    if x["round"] == rounds and not x.get("fit_step")
                    else f"round {x['round']}" + (f" step {x['fit_step']:,}" if x.get("fit_step") else "")
                    for x in (pc["from"], pc["to"])
                ]
                if "round" in pc["from"]
                else [f"{pc['from'].get('steps', 0):,} steps", f"{pc['to'].get('steps', 0):,} steps"]
            )
            lines.append(
                f"| {k} | {pc['started']} | {where} | {span[0]} | {span[1]} | {pc['wall_clock_s'] / 3600:.2f} |"
            )
    init = cfg.get("init")
    lines += ["", "## Reproduce", ""]
    if rep.get("recipe"):
        done, total = int(cfg.get("num_timesteps", 0)), int(cfg.get("steps", 0) or 0)
        cut = f" --set run.steps={done}" if 0 < done < total else ""
        command = "distill" if cfg.get("algo") == "distill" else "train"
        lines.append(f"    marineformer {command} --config {rep['recipe']}{cut} --out runs/{name}")
        lines.append(f"    python scripts/ship_policy.py --run runs/{name} --name {name}")
        if cut:
            lines.append("")
            lines.append(
                f"The run went on to {total:,} steps; the checkpoint at {done:,} was chosen on the validation "
                f"sets, and `--set run.steps={done}` ends the run there (its settings do not depend on the total)."
            )
        if rep.get("recipe_note"):  # how the recipe relates to a run made before recipe files
            lines += ["", rep["recipe_note"]]
    else:
        lines.append("No recipe file: the command that trained it is in the budget notes above.")
    if init:
        lines += [
            "",
            f"It started from `{init['checkpoint']}` ({init.get('algo')}, {int(init['env_steps']):,} env steps).",
        ]
    lines += ["", "## Evaluate", "", f"    {rep['evaluation_command']}", ""]
    out = dest / "README.md"
    out.write_text("\n".join(lines))
    return out


if __name__ == "__main__":
    main()
