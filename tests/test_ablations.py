"""Table II's pipeline: a finished ablation sweep's reports are collected with their paired comparison
against the full method (scripts/ablation_results.py) and rendered (scripts/make_tables.table2_md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from marineformer.evaluation.episodes import evaluate
from marineformer.train.sweep import load_sweep

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


def test_the_ablation_sweep_is_six_variants_of_one_recipe_differing_only_in_the_ablated_part():
    sweep = load_sweep(Path(__file__).resolve().parents[1] / "configs" / "sweeps" / "ablations.toml")
    common = {"run.steps=10000000", "run.checkpoint_every=500000"}
    own = {v.name: set(v.sets) - common for v in sweep.variants}
    assert all(common <= set(v.sets) for v in sweep.variants)
    assert own == {
        "full": set(),
        "no-r_ao": {"reward.use_ao=false"},
        "no-r_so": {"reward.use_so=false"},
        "no-r_cf": {"reward.use_cf=false"},
        "no-alignment": {"network.no_align=true"},
        "no-flow": {"network.no_flow=true"},
    }
    assert sweep.seeds == (0,) and set(sweep.eval_sets) == {"val-1", "val-2", "test-1", "test-2"}
    assert sweep.episodes == 500


def test_the_second_seed_reruns_the_full_method_and_the_largest_drop_on_validation_with_seed_1():
    """configs/sweeps/ablations-seed1.toml: seed 0's sweep for two of its variants, training seed 1; the
    variant is the one whose seed-0 run lost most of the full method's mean validation SR (results/)."""
    root = Path(__file__).resolve().parents[1]
    base = load_sweep(root / "configs" / "sweeps" / "ablations.toml")
    second = load_sweep(root / "configs" / "sweeps" / "ablations-seed1.toml")
    assert second.seeds == (1,) and (second.recipe, second.eval_sets, second.episodes) == (
        base.recipe,
        base.eval_sets,
        base.episodes,
    )
    variants = {v.name: v.sets for v in base.variants}
    assert {v.name: v.sets for v in second.variants} == {n: variants[n] for n in ("full", "no-alignment")}
    results = root / "results" / "ablations"

    def val_sr(variant: str) -> float:
        reps = [
            json.loads((results / f"{variant}-seed0" / f"eval-{s}.json").read_text())
            for s in ("val-1", "val-2")
        ]
        return sum(r["summary"]["success_rate"] for r in reps) / 2

    drops = {n: val_sr("full") - val_sr(n) for n in variants if n != "full"}
    assert max(drops, key=drops.__getitem__) == "no-alignment"


def test_collected_trials_are_compared_with_the_full_method_and_rendered(tmp_path):
    import ablation_results
    import make_tables

    sweep = tmp_path / "ablations"
    sweep.mkdir()
    (sweep / "sweep.json").write_text("{}")
    for variant, method in (("full", "apf"), ("no-r_cf", "orca"), ("no-flow", "apf")):
        run = sweep / f"{variant}-seed0"
        run.mkdir()
        for ts in ("test-1", "test-2"):
            rep = evaluate(method, ts, episodes=12, num_envs=12)
            (run / f"eval-{ts}.json").write_text(json.dumps(rep))
        if variant != "no-flow":  # an unfinished trial is left out
            (run / "done.json").write_text(json.dumps({"steps": 10_000_000}))
        for step in (1, 2):  # the run's checkpoints; latest.json names the last
            ckpt = run / "checkpoints" / f"step-{step}"
            ckpt.mkdir(parents=True)
            for f in ("config.json", "model.safetensors", "optimizer.safetensors"):
                (ckpt / f).write_text(f"{variant} {step} {f}")
        (run / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/step-2"}))
    out = tmp_path / "results"
    assert sorted(ablation_results.collect(sweep, out)) == ["full-seed0", "no-r_cf-seed0"]
    # the full method's policy comes with its reports: the latest checkpoint's weights, no optimizer
    assert (out / "full-seed0" / "model.safetensors").read_text() == "full 2 model.safetensors"
    assert (out / "full-seed0" / "config.json").read_text() == "full 2 config.json"
    assert not (out / "full-seed0" / "optimizer.safetensors").exists()
    assert not (out / "no-r_cf-seed0" / "model.safetensors").exists()
    c = json.loads((out / "compare-no-r_cf-seed0-test-1.json").read_text())
    a = json.loads((sweep / "full-seed0" / "eval-test-1.json").read_text())["summary"]["success_rate"]
    b = json.loads((sweep / "no-r_cf-seed0" / "eval-test-1.json").read_text())["summary"]["success_rate"]
    assert (c["success_rate_a"], c["success_rate_b"], c["episodes"]) == (a, b, 12)
    assert c["both"] + c["only_a"] + c["only_b"] + c["neither"] == 12
    table = make_tables.table2_md(out)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines() if line.startswith("| ")}
    assert f"{100 * a:.1f} %" in rows["nothing (the full method)"]
    assert f"{100 * (b - a):+.1f} pts" in rows["r_cf (stagnation penalty)"]
    assert rows["the current-flow measurement"].count("—") == 4  # not finished: no numbers
    assert "10 M env steps each" in table
    assert "Training seed" not in table
    assert make_tables.table2_md(tmp_path / "none").startswith("Not run here yet")
    # a second seed's trials (their own sweep) add one line under the table, seed 0's rows unchanged
    second = tmp_path / "ablations-seed1"
    second.mkdir()
    (second / "sweep.json").write_text("{}")
    for variant, method in (("full", "orca"), ("no-r_cf", "apf")):
        run = second / f"{variant}-seed1"
        (run / "checkpoints" / "step-1").mkdir(parents=True)
        for f in ("config.json", "model.safetensors"):
            (run / "checkpoints" / "step-1" / f).write_text(f)
        (run / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/step-1"}))
        for ts in ("test-1", "test-2"):
            (run / f"eval-{ts}.json").write_text(json.dumps(evaluate(method, ts, episodes=12, num_envs=12)))
        (run / "done.json").write_text(json.dumps({"steps": 10_000_000}))
    ablation_results.collect(second, out)
    with_seed1 = make_tables.table2_md(out)
    assert with_seed1.startswith(table)
    line = with_seed1.splitlines()[-1]
    c1 = json.loads((out / "compare-no-r_cf-seed1-test-2.json").read_text())
    assert line.startswith(
        "Training seed 1 (`configs/sweeps/ablations-seed1.toml`): nothing (the full method): test-1 "
    )
    assert "; without r_cf (stagnation penalty): test-1 " in line
    assert (
        f"test-2 {100 * c1['success_rate_b']:.1f} % ({100 * (c1['success_rate_b'] - c1['success_rate_a']):+.1f} pts"
        in line
    )
