"""Regenerate the README's results tables from evaluation runs and benchmark JSON.

    python scripts/make_tables.py            # evaluate (500 episodes per set) and update README.md
    python scripts/make_tables.py --no-eval  # only re-render README.md (and docs/models.md) from results/*.json

Table I rows: APF, ORCA and the sensor-only MPC always; MF-PPO, PPO+GRU and MF-DAgger
(MarineFormer distilled from the privileged planner, not a row of the paper) when their
policies are shipped under ``models/``; and learned policies shielded by the MPC
(``--shield mpc``). Each row is ``marineformer eval`` on the fixed test sets and the
validation sets (deterministic actions), written to ``results/<name>-<set>.json`` (for a
shipped policy's test sets: ``models/<name>/eval-<set>.json``, the report of its numbers;
validation sets under ``results/val/``). The validation table is what choices between
policies read; the test sets are reported, not selected on. The
benchmark section renders ``results/bench-sim.json`` (``python bench/sim.py
--out results/bench-sim.json``), ``results/bench-train.json``, ``results/bench-eval.json`` and the
other ``results/bench-*.json`` when present.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from marineformer.evaluation.episodes import evaluate

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
MODELS = ROOT / "models"

# (label, method, checkpoint dir or None, paper SR-1, PL-1, SR-2, PL-2[, shield]) — paper Table I
# (docs/spec.md §8). A learned row's label says how it was trained (its recipe, configs/*.toml, and its
# model card, models/<name>/README.md): the paper trains every MarineFormer row from scratch, ours but
# one start from the distilled student models/mf-dagger5. "{steps}": the env steps its run took
# (models/<name>/report.json).
# fmt: off
ROWS = [
    ("APF", "apf", None, 62, 201.84, 60, 195.23),
    ("ORCA", "orca", None, 7, 112.46, 5, 105.57),
    # Lin et al.'s agents (configs/lin/*.toml), trained here from scratch on the test-2 distribution
    ("M-DQN (from scratch, {steps} env steps)", "m-dqn", "models/m-dqn", 68, 106.98, 52, 84.56),
    ("M-A-IQN (from scratch, {steps} env steps)", "m-a-iqn", "models/m-a-iqn", 70, 60.73, 70, 94.28),
    ("M-AC-IQN (from scratch, {steps} env steps)", "m-ac-iqn", "models/m-ac-iqn", 75, 87.59, 73, 74.91),
    ("M-SAC (from scratch, {steps} env steps)", "m-sac", "models/m-sac", 81, 86.69, 77, 86.36),
    ("M-AC-IQN + velocity (from scratch, {steps} env steps)", "m-ac-iqn-vel", "models/m-ac-iqn-vel", 81, 77.02, 74, 62.85),
    ("M-SAC + velocity (from scratch, {steps} env steps)", "m-sac-vel", "models/m-sac-vel", 80, 82.28, 76, 81.21),
    ("M-A-IQN + velocity (from scratch, {steps} env steps)", "m-a-iqn-vel", "models/m-a-iqn-vel", 82, 45.39, 78, 49.66),
    ("M-DQN + velocity (from scratch, {steps} env steps)", "m-dqn-vel", "models/m-dqn-vel", 83, 48.85, 73, 49.22),
    # not in the paper: receding-horizon planning on the observation alone (marineformer.baselines.mpc)
    ("MPC with its maps (not in the paper)", "mpc", None, None, None, None, None),
    ("PPO+GRU (from scratch, {steps} env steps)", "ppo-gru", "models/ppo-gru", 86, 61.90, 85, 63.86),
    # the paper's own recipe: PPO from scratch at its 8e7 env steps with the authors' PPO settings
    # (configs/mf-ppo-scratch.toml); "not yet run" until models/mf-ppo-scratch holds its reports
    ("MF-PPO (from scratch, 8e7 steps: the paper's recipe)", "mf-ppo", "models/mf-ppo-scratch", 91, 61.47, 87, 61.93),
    # PPO from the distilled student with a decaying cloning term toward MPC demonstrations (configs/mf-ppo-dapg.toml)
    ("MF-PPO (from the MF-DAgger student mf-dagger5, DAPG)", "mf-ppo", "models/mf-ppo", 91, 61.47, 87, 61.93),
    # off-policy from the same student, half of every batch the MPC's episodes (configs/mf-sac.toml, mf-td3.toml)
    ("MF-SAC (from the MF-DAgger student mf-dagger5, MPC demonstrations)", "mf-sac", "models/mf-sac", 93, 58.51, 87, 59.53),
    ("MF-TD3 (from the MF-DAgger student mf-dagger5, TD3+BC on MPC demonstrations)", "mf-td3", "models/mf-td3", 92, 60.28, 86, 61.37),
    # not in the paper: MarineFormer imitating the privileged planner (DAgger, `marineformer distill`): the best
    # student on the validation sets (the earlier students' rows are in docs/experiments.md)
    ("MF-DAgger (DAgger from the sensor-level planner; not in the paper)", "mf-dagger", "models/mf-dagger-long", None, None, None, None),
    # not in the paper: a learned policy drives, the MPC's model checks its action near obstacles.
    # MF-DAgger (models/mf-dagger-long) is the best MarineFormer on the validation sets (the validation table)
    ("MF-DAgger + MPC shield (not in the paper)", "mf-dagger", "models/mf-dagger-long", None, None, None, None, "mpc"),
    ("MF-PPO + MPC shield (the DAPG row's policy; not in the paper)", "mf-ppo", "models/mf-ppo", None, None, None, None, "mpc"),
]
# fmt: on
# rows that render as "not yet run" (with how to run them) until their reports exist
PENDING = {
    "models/mf-ppo-scratch": "not yet run: `marineformer train --config configs/mf-ppo-scratch.toml --out "
    "runs/mf-ppo-scratch`, then `python scripts/ship_policy.py --run runs/mf-ppo-scratch --name mf-ppo-scratch`",
}
# paper Fig. 3: SR and PL against obstacle density, every policy trained on the test-2 distribution
DENSITY_ROWS = [
    ("apf", None),
    ("orca", None),
    ("mpc", None),  # the sensor-only MPC with its maps (not in the paper)
    # the best of Lin et al.'s agents on the validation sets (mean SR of val-1 and val-2)
    ("m-a-iqn-vel", "models/m-a-iqn-vel"),
    ("ppo-gru", "models/ppo-gru"),
    ("mf-ppo", "models/mf-ppo"),
    ("mf-dagger", "models/mf-dagger-long"),
]
DENSITY_DIR = ROOT / "results" / "density"
SETS = ("test-1", "test-2")
VAL_SETS = ("val-1", "val-2")


def _shield(row: tuple) -> str | None:
    return row[7] if len(row) > 7 else None


def _label(row: tuple) -> str:
    """A row's label, with the env steps its shipped run took where the label names them."""
    label, _, ckpt = row[:3]
    if "{steps}" not in label:
        return label
    report = ROOT / ckpt / "report.json" if ckpt else None
    if report is None or not report.is_file():
        return label.replace(" {steps} env steps", "").replace(", )", ")")
    return label.format(steps=f"{json.loads(report.read_text())['env_steps'] / 1e6:.1f} M")


def result_path(method: str, ckpt: str | None, test_set: str, shield: str | None = None) -> Path:
    """results/<name>-<set>.json (validation sets under results/val/), <name> the method or the policy's
    directory, with "+shield-<shield>" for a shielded row; a shipped policy's own test-set numbers live
    beside it in models/<name>/."""
    if ckpt is not None and shield is None and test_set in SETS:
        return ROOT / ckpt / f"eval-{test_set}.json"
    name = (Path(ckpt).name if ckpt else method) + (f"+shield-{shield}" if shield else "")
    return (RESULTS / "val" if test_set in VAL_SETS else RESULTS) / f"{name}-{test_set}.json"


def run_evals(episodes: int, sets: tuple[str, ...] = SETS + VAL_SETS, only: set[str] | None = None) -> None:
    for row in ROWS:
        (_, method, ckpt), label = row[:3], _label(row)
        if ckpt is not None and not (ROOT / ckpt).exists():
            continue
        if only is not None and method not in only:
            continue
        for s in sets:
            rep = evaluate(
                method, s, episodes=episodes, checkpoint=ROOT / ckpt if ckpt else None, shield=_shield(row)
            )
            rep["checkpoint"] = ckpt
            out = result_path(method, ckpt, s, _shield(row))
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(rep, indent=1))
            print(f"{label:8s} {s}: SR {rep['summary']['success_rate'] * 100:.1f}%")


def run_density_evals(episodes: int, only: set[str] | None = None) -> None:
    from marineformer.config import DENSITY_SWEEP

    DENSITY_DIR.mkdir(parents=True, exist_ok=True)
    for method, ckpt in DENSITY_ROWS:
        if only is not None and method not in only:
            continue
        for s in DENSITY_SWEEP:
            rep = evaluate(method, s, episodes=episodes, checkpoint=ROOT / ckpt if ckpt else None)
            rep["checkpoint"] = ckpt
            name = Path(ckpt).name if ckpt else method
            (DENSITY_DIR / f"{name}-{s}.json").write_text(json.dumps(rep, indent=1))
            print(f"{name:10s} {s}: SR {rep['summary']['success_rate'] * 100:.1f}%")


def density_md() -> str:
    """The density table (and docs/density.png) from results/density/, or a note when there are none."""
    from marineformer.errors import ConfigError
    from marineformer.evaluation.density import density_rows, density_table, plot_density

    try:
        rows = density_rows([DENSITY_DIR])
    except ConfigError:
        return "(no density results yet: `python scripts/make_tables.py --density`)"
    plot_density(rows, ROOT / "docs" / "density.png")
    return (
        "![SR and PL against obstacle density](docs/density.png)\n\n"
        + density_table(rows)
        + " Regenerated by `python scripts/make_tables.py --density` (the evaluations) or `--no-eval`; "
        "`marineformer plot-density results/density --out FILE.png` draws the same figure."
    )


def _cell(method: str, ckpt: str | None, test_set: str, shield: str | None = None) -> tuple[str, str, str]:
    p = result_path(method, ckpt, test_set, shield)
    if not p.exists():
        return ("—", "—", "—")
    s = json.loads(p.read_text())["summary"]
    lo, hi = s["success_ci95"]
    pl = "—" if s["path_length"] is None else f"{s['path_length']:.2f}"
    return (f"{s['success_rate'] * 100:.1f} %", f"[{lo * 100:.1f}, {hi * 100:.1f}]", pl)


def _seed(ckpt: str | None) -> str:
    """The training seed a shipped policy's config records ("—" for the untrained baselines)."""
    if ckpt is None or not (ROOT / ckpt / "config.json").is_file():
        return "—"
    return str(json.loads((ROOT / ckpt / "config.json").read_text()).get("seed", "—"))


def table_md() -> str:
    lines = [
        "| method | seed | ours SR-1 (95 % CI) | ours PL-1 | paper SR-1 | paper PL-1 | ours SR-2 (95 % CI) | ours PL-2 | paper SR-2 | paper PL-2 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in ROWS:
        _, method, ckpt, sr1, pl1, sr2, pl2 = row[:7]
        label = _label(row)
        a = _cell(method, ckpt, "test-1", _shield(row))
        b = _cell(method, ckpt, "test-2", _shield(row))
        p1 = "—" if sr1 is None else f"{sr1} %"
        p2 = "—" if sr2 is None else f"{sr2} %"
        q1 = "—" if pl1 is None else f"{pl1:.2f}"
        q2 = "—" if pl2 is None else f"{pl2:.2f}"
        if a[0] == "—" and b[0] == "—":
            if ckpt in PENDING and _shield(row) is None:
                lines.append(f"| {label} | — | {PENDING[ckpt]} | — | {p1} | {q1} | — | — | {p2} | {q2} |")
            continue
        lines.append(
            f"| {label} | {_seed(ckpt)} | {a[0]} {a[1]} | {a[2]} | {p1} | {q1} | {b[0]} {b[1]} | {b[2]} | {p2} | {q2} |"
        )
    n = None
    for _, method, ckpt, *_ in ROWS:
        p = result_path(method, ckpt, "test-1", None)
        if p.exists():
            n = json.loads(p.read_text())["summary"]["episodes"]
            break
    lines.append("")
    lines.append(
        f"{n} episodes per set, deterministic actions; SR with its 95 % Wilson interval, PL (m) over "
        "successful episodes. Test-1 = 10 dynamic / 5 static obstacles, test-2 = 25 / 10 (docs/spec.md §7). "
        "Every learned row is one training run on the test-2 distribution; *seed* is its training seed "
        "(its model card, `models/<name>/README.md`); the paper does not say how many seeds its rows average. "
        "Each learned row is named by how it was trained: the paper trains MF-PPO, MF-SAC and MF-TD3 from "
        "scratch (MF-PPO for 8e7 env steps); our MF-PPO (DAPG), MF-SAC and MF-TD3 rows start from the "
        "distilled student `models/mf-dagger5` (DAgger from the planner, then the MPC's demonstrations), "
        "a different recipe from the paper's, and only the from-scratch MF-PPO row is the paper's own "
        "(`configs/mf-ppo-scratch.toml`)."
    )
    return "\n".join(lines)


# paper Table II: (variant of configs/sweeps/ablations.toml, what it drops, paper SR, paper PL; test-1)
ABLATIONS = [
    ("full", "nothing (the full method)", 91, 61.47),
    ("no-r_ao", "r_ao (dynamic-obstacle reward)", 71, 65.33),
    ("no-r_so", "r_so (static-obstacle reward)", 77, 63.95),
    ("no-r_cf", "r_cf (stagnation penalty)", 65, 67.50),
    ("no-alignment", "the alignment matrix rows", 83, 62.82),
    ("no-flow", "the current-flow measurement", 71, 70.40),
]
ABLATION_DIR = RESULTS / "ablations"


def _ablation_cell(report: Path) -> str:
    if not report.is_file():
        return "—"
    s = json.loads(report.read_text())["summary"]
    lo, hi = s["success_ci95"]
    pl = "—" if s["path_length"] is None else f"{s['path_length']:.2f}"
    return f"{100 * s['success_rate']:.1f} % ({100 * lo:.0f}-{100 * hi:.0f}), {pl}"


def table2_md(root: Path = ABLATION_DIR, seed: int = 0) -> str:
    """Table II: each ablation's SR (95 % CI) and PL on test-1 and test-2 beside the paper's (test-1),
    and its paired comparison with the full method (results/ablations/, scripts/ablation_results.py)."""
    if not (root / f"full-seed{seed}").is_dir():
        return (
            "Not run here yet (six MF-PPO runs of 10 M env steps each): "
            "`marineformer sweep configs/sweeps/ablations.toml --out runs/ablations`, then "
            "`python scripts/ablation_results.py --sweep runs/ablations` and `python scripts/make_tables.py --no-eval`."
        )
    lines = [
        "| without | paper SR-1 | paper PL-1 | ours test-1: SR (95 % CI), PL | ours test-2: SR (95 % CI), PL "
        "| vs full: test-1 | vs full: test-2 |",
        "|---|---|---|---|---|---|---|",
    ]
    steps = set()
    for variant, what, sr, pl in ABLATIONS:
        run = root / f"{variant}-seed{seed}"
        if (run / "done.json").is_file():
            steps.add(json.loads((run / "done.json").read_text()).get("steps"))
        vs = []
        for ts in ("test-1", "test-2"):
            c = root / f"compare-{variant}-seed{seed}-{ts}.json"
            if variant == "full" or not c.is_file():
                vs.append("—")
                continue
            d = json.loads(c.read_text())
            vs.append(
                f"{100 * (d['success_rate_b'] - d['success_rate_a']):+.1f} pts (only full {d['only_a']}, "
                f"only this {d['only_b']}; p = {d['mcnemar_p']:.2g})"
            )
        lines.append(
            f"| {what} | {sr} % | {pl:.2f} | {_ablation_cell(run / 'eval-test-1.json')} "
            f"| {_ablation_cell(run / 'eval-test-2.json')} | {vs[0]} | {vs[1]} |"
        )
    budget = ", ".join(f"{s / 1e6:g} M" for s in sorted(x for x in steps if x)) or "?"
    lines.append("")
    lines.append(
        f"MF-PPO from scratch on the test-2 distribution, {budget} env steps each, training seed {seed} "
        "(`configs/sweeps/ablations.toml`); 500 episodes per set, deterministic actions; PL (m) over the "
        "successes. *vs full*: the change of SR against the full method over the same episodes and the "
        "exact McNemar p (`marineformer compare`). The paper's numbers are its Table II (test-1)."
    )
    for other in sorted(int(p.name.removeprefix("full-seed")) for p in root.glob("full-seed*") if p.is_dir()):
        if other != seed:
            lines += ["", _other_seed_line(root, other)]
    return "\n".join(lines)


def _other_seed_line(root: Path, seed: int) -> str:
    """The variants run again with another training seed (configs/sweeps/ablations-seed<S>.toml), one line."""
    runs = []
    for variant, what, _, _ in ABLATIONS:
        run = root / f"{variant}-seed{seed}"
        if not (run / "done.json").is_file():
            continue
        cells = []
        for ts in ("test-1", "test-2"):
            sr = json.loads((run / f"eval-{ts}.json").read_text())["summary"]["success_rate"]
            c = root / f"compare-{variant}-seed{seed}-{ts}.json"
            vs = ""
            if c.is_file():
                d = json.loads(c.read_text())
                vs = f" ({100 * (d['success_rate_b'] - d['success_rate_a']):+.1f} pts, p = {d['mcnemar_p']:.2g})"
            cells.append(f"{ts} {100 * sr:.1f} %{vs}")
        runs.append(
            f"without {what}: {', '.join(cells)}" if variant != "full" else f"{what}: {', '.join(cells)}"
        )
    return f"Training seed {seed} (`configs/sweeps/ablations-seed{seed}.toml`): " + "; ".join(runs) + "."


def outcomes_md() -> str:
    """How the episodes of each row end: collisions split by what was hit, and timeouts."""
    lines = [
        "| method | set | success | collision: static (sonar) | collision: dynamic (tracker) | timeout |",
        "|---|---|---|---|---|---|",
    ]
    shielded = []
    for row in ROWS:
        (_, method, ckpt), label = row[:3], _label(row)
        for ts in SETS:
            p = result_path(method, ckpt, ts, _shield(row))
            if not p.exists():
                continue
            s = json.loads(p.read_text())["summary"]
            if "collision_static_rate" not in s:
                continue
            lines.append(
                f"| {label} | {ts} | {s['success_rate'] * 100:.1f} % | {s['collision_static_rate'] * 100:.1f} % | "
                f"{s['collision_dynamic_rate'] * 100:.1f} % | {s['timeout_rate'] * 100:.1f} % |"
            )
            if "shield_share" in s:
                shielded.append(
                    f"{label.split(' (')[0]} on {ts}: checked {s['shield_near_share'] * 100:.1f} % of the steps, "
                    f"replaced the action on {s['shield_share'] * 100:.1f} %, {s['shield_ms_per_step']:.2f} ms per step"
                )
    if shielded:
        lines += ["", "The shield (`--shield mpc`): " + "; ".join(shielded) + "."]
    return "\n".join(lines)


def validation_md() -> str:
    """Every row on the validation sets: what choices between policies and settings read."""
    lines = [
        "| method | SR val-1 (95 % CI) | PL val-1 | SR val-2 (95 % CI) | PL val-2 |",
        "|---|---|---|---|---|",
    ]
    for row in ROWS:
        (_, method, ckpt), label = row[:3], _label(row)
        a = _cell(method, ckpt, "val-1", _shield(row))
        b = _cell(method, ckpt, "val-2", _shield(row))
        if a[0] == "—" and b[0] == "—":
            continue
        lines.append(f"| {label} | {a[0]} {a[1]} | {a[2]} | {b[0]} {b[1]} | {b[2]} |")
    return "\n".join(lines)


def _offpolicy_bench_line(b: dict, name: str) -> str:
    o, r = b["ours"], b["ratio"]
    algo = b["algo"].upper()
    return (
        f"- **{algo} training** (`python bench/train.py --algo {b['algo']} --steps {o['steps']} --threads "
        f"{b['machine']['torch_threads']} --out results/{name}`, {b['arch']}, {b['num_envs']} envs, batch "
        f"{b['offpolicy']['batch']} segments × {b['offpolicy']['segment']} steps): our {algo} "
        f"**{o['trained_samples_per_s']:,.0f} trained samples/s** ({o['updates_per_s']:.1f} gradient steps/s, "
        f"{o['env_steps_per_s']:,.0f} env-steps/s); stable-baselines3's {algo} with the same network over stacked "
        f"τ-frame windows {b['sb3']['trained_samples_per_s']:,.0f}; ratio **{r['trained_samples_per_s']:.1f}×** "
        f"(target 10×)."
    )


def bench_md(headline: bool = False) -> str:
    """The benchmark lines: all of them (docs/benchmarks.md), or with ``headline`` the README's few."""
    out = []
    p = RESULTS / "bench-sim.json"
    if p.exists():
        b = json.loads(p.read_text())
        out.append(
            f"- **Simulator** (`python bench/sim.py --out results/bench-sim.json`, one core, test-2, "
            f"{b['num_envs']} envs, random actions): **{b['ours_env_steps_per_s']:,.0f} env-steps/s** for the full "
            f"vector-env step; the per-obstacle ORCA pattern of the authors' code ({b['baseline']}) on the same "
            f"scenes: {b['baseline_env_steps_per_s']:,.1f} env-steps/s; ratio **{b['ratio']:,.0f}×** "
            f"(targets: {b['target_env_steps_per_s']:,} env-steps/s, {b['target_ratio']}×)."
        )
    p = RESULTS / "bench-train.json"
    if p.exists():
        b = json.loads(p.read_text())
        line = (
            f"- **Training** (`python bench/train.py --steps 65536 --out results/bench-train.json`, "
            f"{b['arch']}, {b['num_envs']} envs, {b['machine']['torch_threads']} torch threads on "
            f"{b['machine']['cpus']} cores): our PPO **{b['ours']['train_e2e_sps']:,.0f} env-steps/s** end to end "
            f"(rollouts + updates)"
        )
        if "sb3" in b:
            line += (
                f"; stable-baselines3 PPO with the same network over stacked τ-frame windows "
                f"{b['sb3']['train_e2e_sps']:,.0f} env-steps/s; ratio **{b['ratio']:.1f}×** (targets: 5,000 env-steps/s, 5×)."
            )
        out.append(line)
    for algo in ("sac", "td3"):
        p = RESULTS / f"bench-train-{algo}.json"
        if p.exists():
            out.append(_offpolicy_bench_line(json.loads(p.read_text()), p.name))
    p = RESULTS / "bench-distill.json"
    if p.exists() and not headline:
        b = json.loads(p.read_text())
        lab, fit = b["label_workers"], b["fit"]
        f1, f2 = fit["threads_1"], fit["threads_2"]
        cuda = (
            fit["cuda"]
            if isinstance(fit["cuda"], str)
            else (
                f"on {fit['cuda']['gpu']} {fit['cuda']['eager_steps_per_s']:.1f} eager, "
                f"{fit['cuda']['compiled_steps_per_s']:.1f} compiled"
            )
        )
        out.append(
            f"- **Distillation** (`python bench/distill.py --out results/bench-distill.json`, {b['machine']['cpu']}, "
            f"{b['machine']['cores']} cores): fit steps/s of the default student (64 windows × 39 steps) "
            f"{f1['eager_steps_per_s']:.1f} on 1 thread, **{f2['eager_steps_per_s']:.1f}** on 2 (×{fit['threads_ratio']:.2f}); "
            f"through torch.compile {f1['compiled_steps_per_s']:.1f} / {f2['compiled_steps_per_s']:.1f} after "
            f"{f2['compile_s']:.0f} s of compiling: ratio **{fit['compile_ratio']:.2f}×** (the encoder's "
            f"data-dependent shapes break its graph; off by default); CUDA: {cuda}. Labelled steps/s of a "
            f"chunked DAgger round (models/mf-dagger5 drives): sensor-level planner {lab['sensor']['one']:,} with "
            f"1 label worker, {lab['sensor']['two']:,} with 2 Ray workers, ratio **{lab['sensor']['ratio']:.2f}×** "
            f"(target 1.8×); sensor-only MPC {lab['mpc']['one']:,} / {lab['mpc']['two']:,}, ratio "
            f"{lab['mpc']['ratio']:.2f}× (identical labels: "
            f"{'yes' if lab['sensor']['identical_labels'] and lab['mpc']['identical_labels'] else 'no'})."
        )
    p = RESULTS / "bench-eval.json"
    if p.exists():
        b = json.loads(p.read_text())
        sets = [k for k in b if isinstance(b[k], dict) and "ratio" in b[k]]
        out.append(
            f"- **Evaluation cost** (`python bench/eval_cost.py --out results/bench-eval.json`, {b['machine']['cpu']}, "
            f"one torch thread, {b['episodes']} episodes per set, each report's `wall_seconds`): "
            + "; ".join(
                f"{s}: {b['policy']} {b[s]['default']['wall_seconds']:.1f} s, under the MPC shield "
                f"{b[s]['default+shield-mpc']['wall_seconds']:.1f} s, the MPC {b[s]['mpc']['wall_seconds']:.1f} s: "
                f"ratio **{b[s]['ratio']:.0f}×** (shielded {b[s]['shield_ratio']:.1f}×)"
                for s in sets
            )
            + " (target 10×)."
        )
    p = RESULTS / "bench-ros.json"
    if p.exists():
        out.append(
            "- **ROS latency** (`python bench/ros_latency.py --out results/bench-ros.json`): "
            + _ros_line(json.loads(p.read_text()))
        )
    p = RESULTS / "bench-ros-soak.json"
    if p.exists():
        out.append(
            "- **ROS soak** (`python bench/ros_soak.py --out results/bench-ros-soak.json`): "
            + _soak_line(json.loads(p.read_text()))
        )
    for name, flags in (
        ("mpc", "--model mpc --runs single/eager,events/eager"),
        ("shield", "--model models/mf-dagger5 --shield mpc --runs single/eager,events/traced"),
        # issue 55.5: the node of 60e1f5e (a checkout of it, its ROS packages built) first in the same run
        ("issue55", '--baseline-tree $BASE_60e1f5e --note "…"'),
        # issue 52.6: the node without, then with, its map topics (publish_maps) in the same run
        ("maps", '--runs events/traced/nomaps,events/traced --note "…"'),
    ):
        p = RESULTS / f"bench-ros-{name}.json"
        if p.exists() and not headline:
            out.append(
                f"  The same with `{flags}` (`python bench/ros_latency.py {flags} --out results/{p.name}`): "
                + _ros_line(json.loads(p.read_text()), targets=False)
            )
    return "\n".join(out) if out else "(no benchmark results yet)"


def _ros_line(b: dict, targets: bool = True) -> str:
    """One bench/ros_latency.py JSON; ``targets``: the learned policy's latency targets (the MPC's and the
    shield's are their decision's)."""
    s2c = b["sensor_to_cmd"]
    inf = "; ".join(
        f"{k.replace(str(ROOT) + '/', '')} p50 {v['p50_ms']:.2f} ms / p99 {v['p99_ms']:.2f} ms"
        for k, v in b["inference"].items()
    )
    cpu = f" ({b['machine']['cpu']}, {b['machine']['cores']} cores)" if "machine" in b else ""
    vs_fwd = b.get("sensor_to_cmd_p99_vs_forward_p99")
    return (
        f"sensor message in → command out{cpu} over {s2c['n']:,} lock-step steps with the "
        f"{b['policy'].replace(str(ROOT) + '/', '')} policy: "
        f"p50 {s2c['p50_ms']:.2f} ms, p99 **{s2c['p99_ms']:.2f} ms**"
        + (f" (target ≤ {b['targets']['sensor_to_cmd_p99_ms']:g} ms)" if targets else "")
        + (
            f", **{vs_fwd:.2f}×** the p99 of the bare forward it acts with"
            + (f" (target ≤ {b['targets']['sensor_to_cmd_p99_vs_forward_p99']:g}×)" if targets else "")
            if vs_fwd is not None
            else ""
        )
        + f"; inference alone at batch 1, one thread: {inf}"
        + (f" (target p99 ≤ {b['targets']['inference_p99_ms']:g} ms)" if targets else "")
        + "; "
        f"lock-step loop {b['loop_steps_per_second']:,.0f} steps/s"
        + (
            f" (target ≥ {b['targets']['loop_steps_per_second']:g})"
            if targets and "loop_steps_per_second" in b["targets"]
            else ""
        )
        + f" ({_run_name(b)})."
        + _node_view_text(b)
        + _executors_text(b)
        + _decision_text(b)
        + (f" Conditions: {b['note']}" if b.get("note") else "")
    )


def _run_name(b: dict) -> str:
    """The executor and forward of a bench/ros_latency.py run, and whether its processes were pinned."""
    ex, _, fw = b["run"].partition("/")
    pinned = ", node and simulator each pinned to a core" if b.get("pinned") else ""
    return f"{ex} executor, {fw} forward{pinned}"


def _node_view_text(b: dict) -> str:
    """What the policy node itself measured in that run (its /diagnostics): first sensor message in ->
    command published, and its inference."""
    v = b.get("in_the_node") or {}
    if "sensor_to_cmd_p50_ms" not in v:
        return ""
    stages = ""
    if "inputs_p50_ms" in v:  # the same stage by stage (issue 55.5)
        stages = "; stage by stage " + ", ".join(
            f"{what} p50 {v[f'{key}_p50_ms']:.2f} / p99 {v[f'{key}_p99_ms']:.2f} ms"
            for key, what in (
                ("inputs", "the step's five messages arriving (first to last)"),
                ("to_forward", "the last one to the forward"),
                ("inference", "the forward"),
                ("publish", "the command's publication"),
            )
        )
    maps = ""
    if v.get("map_job_p50_ms", float("nan")) == v.get("map_job_p50_ms"):  # a node that published its maps
        maps = (
            f"; its maps, off the command path: fed after each command p50 {v['map_step_p50_ms']:.2f} / p99 "
            f"{v['map_step_p99_ms']:.2f} ms, a marker job p50 {v['map_job_p50_ms']:.2f} / p99 {v['map_job_p99_ms']:.2f} ms"
        )
    return (
        f" In the node (its diagnostics): first message in → command published p50 {v['sensor_to_cmd_p50_ms']:.2f} / "
        f"p99 {v['sensor_to_cmd_p99_ms']:.2f} ms, inference p50 {v['inference_p50_ms']:.2f} / p99 "
        f"{v['inference_p99_ms']:.2f} ms" + stages + maps + "."
    )


def _executors_text(b: dict) -> str:
    """The same loop for each executor (rclpy's SingleThreadedExecutor, EventsExecutor) and forward
    (eager, traced) the run compared, with ratios against its first."""
    runs = b["runs"]
    if len(runs) < 2:
        return ""
    base = next(iter(runs))
    parts = [
        f"{k}: p50 {r['sensor_to_cmd']['p50_ms']:.2f} / p99 {r['sensor_to_cmd']['p99_ms']:.2f} ms, "
        f"{r['loop_steps_per_second']:,.0f} steps/s"
        + (
            ""
            if k == base
            else f" (loop rate ×{r['loop_rate_vs_baseline']:.2f}, p99 ×{r['p99_vs_baseline']:.2f})"
        )
        + (f", p99 {r['p99_vs_forward_p99']:.2f}× its bare forward's" if "p99_vs_forward_p99" in r else "")
        for k, r in runs.items()
    ]
    before = ""
    if b.get("baseline_commit"):
        before = (
            f" (`{b['baseline_commit']}:…` is the node of commit {b['baseline_commit']}, run first in the same "
            "benchmark: `--baseline-tree`)"
        )
    return (
        " By executor / forward (`MARINE_ROS_EXECUTOR`, the node's `traced`)"
        + before
        + ": "
        + "; ".join(parts)
        + "."
    )


def _soak_line(b: dict) -> str:
    """bench/ros_soak.py: crashes, missed commands, memory growth, latency drift, recorded episodes."""
    rss = "; ".join(
        f"{k} {v['start_mb']:.0f} → {v['end_mb']:.0f} MB ({100 * v['growth']:+.1f} %)"
        for k, v in b["rss"].items()
    )
    a, z = b["latency_start"], b["latency_end"]
    return (
        f"{b['steps']:,} free-running steps at {b['rate_hz']:g} Hz with the {b['policy']} policy, "
        f"{b['malformed_messages']:,} malformed messages on every input topic ({100 * b['malformed_share']:.1f} % of the "
        f"sensor traffic) and {b['simulator_restarts']} simulator restarts: **{sum(b['crashes'].values())} crashes** "
        f"(target 0); {b['commands_missed']} of {b['steps_counted']:,} steps without a command; RSS {rss} "
        f"(target < 10 %); step → command p50 / p99 {a['p50_ms']:.1f} / {a['p99_ms']:.1f} ms over the first "
        f"{a['n']:,} steps, {z['p50_ms']:.1f} / {z['p99_ms']:.1f} ms over the last {z['n']:,} (seen from the injecting "
        f"process); the bag holds {b['bag_complete_episodes']} complete episodes, the simulators ended "
        f"{b['episodes_ended_by_simulators']}." + _restart_text(b.get("restart_episodes"))
    )


def _restart_text(eps: list | None) -> str:
    """The first episode each restarted simulator ended, beside marineformer eval's end of it."""
    if not eps:
        return ""
    parts = [
        f"episode {e['episode']}: {e['outcome']} after {e['steps']} steps (eval: {e['eval_outcome']} after "
        f"{e['eval_steps']})"
        for e in eps
    ]
    return " First episode after each restart (policy commands only counted): " + "; ".join(parts) + "."


def _decision_text(b: dict) -> str:
    """bench/ros_latency.py's whole decision at batch 1 on one core: the MPC, and the policy with the shield."""
    if "decision" not in b:
        return ""
    parts = "; ".join(
        f"{k.replace(str(ROOT) + '/', '')} p50 {v['p50_ms']:.2f} ms / p99 **{v['p99_ms']:.2f} ms**"
        for k, v in b["decision"].items()
    )
    return f" Decision at batch 1 on one core: {parts} (target p99 ≤ {b['targets']['decision_p99_ms']:g} ms)."


def policies_md() -> str:
    rows = []
    for rep_path in sorted((ROOT / "models").glob("*/report.json")):
        r = json.loads(rep_path.read_text())
        ev = r["evaluation"]
        sr = ", ".join(f"{k} SR {v['success_rate'] * 100:.1f} %" for k, v in ev.items())
        m = r["machine"]
        stages = r.get("stages", [])
        only = stages[0]["stage"] if stages else "PPO"  # a report without stages: a PPO run
        how = (
            " then ".join(
                f"{st['stage']} ({st['env_steps'] / 1e6:.2f} M steps, {st['wall_clock_hours']:.2f} h)"
                for st in stages
            )
            if len(stages) > 1
            else {"distill": "DAgger from the privileged planner"}.get(only, only)
        )
        # one line each: its model card (models/NAME/README.md) keeps the history and the details
        rows.append(
            f"- [`models/{r['name']}`](../models/{r['name']}/README.md): {r['arch']}, {r['parameters']:,} "
            f"parameters, {how}, {r['env_steps'] / 1e6:.1f} M env steps in {r['wall_clock_hours']:.2f} h "
            f"({m['cores']} cores, {m['cpu']}); {sr}."
        )
    return "\n".join(rows) if rows else "(no policy shipped yet)"


def recipes_md() -> str:
    """How long each shipped policy's recipe took, as its run recorded it (report.json: env steps,
    wall clock, machine): docs/models.md's table of how long each recipe took."""
    rows = ["| policy | recipe | env steps | wall clock (h) | machine |", "|---|---|---|---|---|"]
    for rep_file in sorted(MODELS.glob("*/report.json")):
        r = json.loads(rep_file.read_text())
        m = r.get("machine", {})
        rows.append(
            f"| `{r['name']}` | `{r.get('recipe') or '-'}` | {r['env_steps']:,} | {r['wall_clock_hours']:.2f} | "
            f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores |"
        )
    return "\n".join(rows)


def _replace(text: str, tag: str, body: str) -> str:
    pat = re.compile(rf"(<!-- {tag}:start -->\n).*?(\n<!-- {tag}:end -->)", re.S)
    if not pat.search(text):
        raise SystemExit(f"the document lacks the <!-- {tag}:start --> / <!-- {tag}:end --> markers")
    return pat.sub(lambda m: m.group(1) + body + m.group(2), text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-eval", action="store_true", help="only re-render from results/*.json")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--density", action="store_true", help="also (re)run the density-* evaluations (Fig. 3)")
    ap.add_argument(
        "--only",
        default=None,
        help="evaluate only these methods (comma-separated, e.g. m-dqn,m-sac); render all",
    )
    args = ap.parse_args()
    only = set(args.only.split(",")) if args.only else None
    if not args.no_eval:
        run_evals(args.episodes, only=only)
    if args.density:
        run_density_evals(args.episodes, only=only)
    readme = ROOT / "README.md"
    text = _replace(readme.read_text(), "table1", table_md())
    text = _replace(text, "bench", bench_md(headline=True))
    text = _replace(text, "density", density_md())
    text = _replace(text, "table2", table2_md())
    readme.write_text(text)
    benches = ROOT / "docs" / "benchmarks.md"  # every benchmark, with the variants the README leaves out
    benches.write_text(_replace(benches.read_text(), "bench", bench_md()))
    models = ROOT / "docs" / "models.md"  # the shipped policies' list: model details, not the README's
    text = _replace(_replace(models.read_text(), "policies", policies_md()), "outcomes", outcomes_md())
    models.write_text(_replace(_replace(text, "validation", validation_md()), "recipes", recipes_md()))
    print(table_md())
    print(outcomes_md())
    print(validation_md())
    print(bench_md())


if __name__ == "__main__":
    main()
