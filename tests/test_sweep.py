"""``marineformer sweep``: trials on a local Ray, their markers and table, resume, bad input.

Issue 54 made the end-to-end test smaller (one Ray start instead of two: the killed trial is made by
the trial function without Ray before the sweep), with the same checks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from marineformer.cli import main

RECIPE = """
[run]
algo = "sac"
test_set = "test-1"
steps = 192
num_envs = 2
checkpoint_every = 96
threads = 1
[offpolicy]
demo_episodes = 0
learning_starts = 32
batch = 2
segment = 4
rollout_steps = 8
[network]
d_model = 16
node_hidden = 8
"""

SWEEP = """
[sweep]
recipe = "recipe.toml"
seeds = {seeds}
eval_sets = ["val-1"]
episodes = 2
cpus_per_trial = 1

[[variant]]
name = "base"
set = []
"""


def _write(tmp_path: Path, seeds: str = "[0, 1]", recipe: str = RECIPE, name: str = "sweep.toml") -> Path:
    (tmp_path / "recipe.toml").write_text(recipe)
    path = tmp_path / name
    path.write_text(SWEEP.format(seeds=seeds))
    return path


def _sweep(cfg: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marineformer", "sweep", str(cfg), "--out", str(out), "--num-cpus", "2"],
        capture_output=True,
        text=True,
        timeout=600,
    )


def _files(run: Path) -> dict[str, int]:
    """mtime of every file of a run directory (checkpoints, latest.json, evals, done.json)."""
    return {str(p.relative_to(run)): p.stat().st_mtime_ns for p in sorted(run.rglob("*")) if p.is_file()}


@pytest.mark.slow  # issue 54: 31-38 s on the 2-core machine, most of it Ray and three trials; -m slow runs it
def test_sweep_runs_resumes_and_never_reruns_a_done_trial(tmp_path: Path) -> None:
    """One sweep on a local Ray in which one trial starts anew and another resumes a run killed during
    its training (made beforehand by the trial function itself, without Ray, then set back to its first
    checkpoint as a kill leaves it); then the same sweep again, which reruns nothing (issue 54: one Ray
    start instead of two, the same checks)."""
    pytest.importorskip("ray")
    from marineformer.train.sweep import load_sweep, prepare_sweep_dir, run_trial, trial_specs

    cfg = _write(tmp_path)
    out = tmp_path / "sweep"
    runs = [out / "base-seed0", out / "base-seed1"]
    sweep = load_sweep(cfg)
    prepare_sweep_dir(sweep, out)
    spec = next(s for s in trial_specs(sweep, out) if s["seed"] == 1)
    first = run_trial(spec)  # what the trial's Ray task runs, here in this process
    assert first["status"] == "done" and first["action"] == "new", first
    # a sweep killed during seed 1's training: no done.json, no eval, latest.json at the first checkpoint
    killed = runs[1]
    (killed / "done.json").unlink()
    (killed / "eval-val-1.json").unlink()
    latest = json.loads((killed / "latest.json").read_text())
    assert latest["checkpoint"].endswith("192")
    (killed / "latest.json").write_text(
        json.dumps({"checkpoint": latest["checkpoint"].replace("192", "096")})
    )

    proc = _sweep(cfg, out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 done, 1 to resume, 1 new" in proc.stdout
    for seed, run in enumerate(runs):
        done = json.loads((run / "done.json").read_text())
        assert done["seed"] == seed and done["method"] == "mf-sac" and done["num_timesteps"] == 192
        assert done["action"] == ("new", "resumed")[seed]
        report = json.loads((run / "eval-val-1.json").read_text())
        assert report["test_set"] == "val-1" and report["summary"]["episodes"] == 2
        assert done["evals"]["val-1"]["success_rate"] == report["summary"]["success_rate"]
    assert "train --resume" in (out / "logs" / "base-seed1.log").read_text()
    table = json.loads((out / "sweep.json").read_text())
    assert [(t["name"], t["status"]) for t in table["trials"]] == [
        ("base-seed0", "done"),
        ("base-seed1", "done"),
    ]
    assert table["variants"][0]["variant"] == "base" and table["variants"][0]["evals"]["val-1"]["seeds"] == 2
    assert "base" in proc.stdout and "95% CI" in proc.stdout
    assert (out / "sweep.toml").read_text() == cfg.read_text()
    assert (out / "recipe.toml").read_text() == RECIPE

    # again: nothing reruns (no Ray either), every file of both runs untouched
    before = [_files(run) for run in runs]
    again = _sweep(cfg, out)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 done, 0 to resume, 0 new" in again.stdout and "running" not in again.stdout
    assert [_files(run) for run in runs] == before
    assert json.loads((out / "sweep.json").read_text())["trials"] == table["trials"]


def _error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["sweep", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda s: s.replace('recipe = "recipe.toml"', 'recipe = "none.toml"'),
            "[sweep] recipe = 'none.toml'",
        ),
        (
            lambda s: s.replace("episodes = 2", "episodes = 2\nepochs = 3"),
            "[sweep] has unknown keys ['epochs']",
        ),
        (lambda s: s.replace("seeds = [0, 1]", "seeds = []"), "[sweep] seeds is empty"),
        (lambda s: s.replace('"val-1"', '"val-9"'), "[sweep] eval_sets"),
        (lambda s: s.replace("set = []", 'set = ["offpolicy.batch=0"]'), "variant 'base'"),
        (lambda s: s.replace("set = []", 'set = ["offpolicy.bath=4"]'), "unknown keys ['bath']"),
        (lambda s: s.replace("set = []", 'set = ["run.seed=4"]'), "sets run.seed"),
        (lambda s: s.replace("cpus_per_trial = 1", "cpus_per_trial = 64"), "cpus_per_trial = 64"),
        (lambda s: s.replace("cpus_per_trial = 1", 'cpus_per_trial = 1\nset = ["run.seed=4"]'), "sets run.seed"),
        (lambda s: s.replace("cpus_per_trial = 1", 'cpus_per_trial = 1\nset = ["offpolicy.batch=0"]'), "'base'"),
    ],
    ids=["recipe", "unknown-key", "empty-seeds", "eval-set", "range", "recipe-key", "run-seed", "cpus",
         "common-run-seed", "common-range"],  # fmt: skip
)
def test_bad_sweep_files_are_one_line_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit, message: str
) -> None:
    pytest.importorskip("ray")
    cfg = _write(tmp_path)
    cfg.write_text(edit(cfg.read_text()))
    err = _error(capsys, str(cfg), "--out", str(tmp_path / "out"), "--num-cpus", "2")
    assert message in err
    assert not (tmp_path / "out").exists()


def test_a_sweep_level_set_applies_to_every_variant_before_its_own(tmp_path: Path) -> None:
    from marineformer.train.sweep import load_sweep

    cfg = _write(tmp_path)
    text = cfg.read_text().replace("cpus_per_trial = 1", 'cpus_per_trial = 1\nset = ["run.steps=64"]')
    cfg.write_text(text + '\n[[variant]]\nname = "small"\nset = ["offpolicy.batch=4"]\n')
    sweep = load_sweep(cfg)
    assert [v.sets for v in sweep.variants] == [("run.steps=64",), ("run.steps=64", "offpolicy.batch=4")]


def test_an_existing_sweep_refuses_another_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray")
    from marineformer.train.sweep import load_sweep, prepare_sweep_dir

    out = tmp_path / "out"
    prepare_sweep_dir(load_sweep(_write(tmp_path)), out)
    other = tmp_path / "other"
    other.mkdir()
    assert "seeds = [0, 1]" in _error(capsys, str(_write(other, seeds="[0, 1, 2]")), "--out", str(out))
    changed = tmp_path / "changed"
    changed.mkdir()
    err = _error(
        capsys, str(_write(changed, recipe=RECIPE.replace("batch = 2", "batch = 4"))), "--out", str(out)
    )
    assert "another recipe" in err and "offpolicy.batch" in err
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("")
    assert "holds no sweep" in _error(capsys, str(_write(tmp_path)), "--out", str(tmp_path / "busy"))


def test_without_ray_sweep_says_how_to_install_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    err = _error(capsys, str(_write(tmp_path)), "--out", str(tmp_path / "out"))
    assert "pip install 'marineformer[sweep]'" in err and "scripts/setup.sh" in err
    assert not (tmp_path / "out").exists()
