"""DAgger from the oracle: data layout, fitting, checkpoints, resume, and PPO fine-tuning from the student."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from marineformer import load_policy
from marineformer.algos.distill import Dataset, DistillConfig, Distiller, sample_windows
from marineformer.baselines.oracle import OracleConfig
from marineformer.config import env_config_for
from marineformer.errors import CheckpointError, ConfigError, RunInterrupted
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.train.distill import distill
from marineformer.train.ppo import train

TINY = DistillConfig(
    num_envs=4,
    first_round_labels=240,
    round_labels=120,
    rounds=2,
    grad_steps=3,
    batch=8,
    window=8,
    oracle=OracleConfig(horizon=30, n_noisy=4),
)


@pytest.fixture(scope="module")
def cfg():
    return env_config_for("test-2")


def test_dataset_keeps_episodes_contiguous(cfg):
    d = Dataset(cfg, 10)
    shapes = d.shapes
    for n in (3, 4, 5):
        obs = {k: np.full((n, *s), float(n), np.float32) for k, s in shapes.items()}
        d.add_episode(obs, np.full((n, 2), n, np.float32))
    assert d.size == 10  # the last episode is cut at capacity
    assert d.starts.tolist() == [True, False, False, True, False, False, False, True, False, False]
    assert d.labels[:, 0].tolist() == [3] * 3 + [4] * 4 + [5] * 3
    bad = {k: np.zeros((2, 1), np.float32) for k in shapes}
    with pytest.raises(ConfigError, match="does not match"):
        Dataset(cfg, 5).add_block(bad, np.ones(2, bool), np.zeros((2, 2), np.float32))


def test_sample_windows_masks_steps_without_their_episode_start_or_context():
    starts = np.zeros(40, bool)
    starts[[0, 13, 27]] = True
    idx, st, mask = sample_windows(starts, context_len=4, window=6, batch=50, rng=np.random.default_rng(0))
    assert idx.shape == st.shape == mask.shape == (10, 50)
    assert (np.diff(idx, axis=0) == 1).all() and idx.min() >= 0 and idx.max() < 40
    assert st[0].all() and (st[1:] == starts[idx[1:]]).all()  # each window starts an episode
    for b in range(50):
        for t in range(10):
            inside = starts[idx[: t + 1, b]].any()  # its episode's start lies in the window
            assert mask[t, b] == (inside or t >= 4)
    assert not mask.all()  # some early steps lack both
    # fewer stored steps than a window: one window of all of them
    idx, _, _ = sample_windows(starts[:5], context_len=4, window=6, batch=3, rng=np.random.default_rng(0))
    assert idx.shape == (5, 3) and (idx[:, 0] == np.arange(5)).all()


def test_oracle_driven_round_labels_its_own_actions_and_fit_lowers_the_loss(cfg):
    net = build_actor_critic(NetworkConfig(), cfg, seed=0)
    env = MarineNavVectorEnv(cfg, 4, seed=5)
    d = Distiller(net, env, cfg, TINY, seed=0)
    col = d.collect(240, oracle_drives=True)
    assert col["labels"] >= 240 and d.data.size == col["labels"]
    assert d.env_steps == d.data.size
    lab = d.data.labels[: d.data.size]
    assert np.all(np.abs(lab) <= 1.0) and lab.std() > 0.05
    assert d.data.starts[0] and d.data.starts[: d.data.size].sum() >= 4
    # Δv is labelled by the change it makes: never past full speed or below zero
    v = d.data.obs["ego"][: d.data.size, 6].astype(np.float64)
    dv = lab[:, 0] * cfg.world.max_delta_v
    assert np.all(v + dv <= cfg.world.max_steer_speed + 1e-5) and np.all(v + dv >= -1e-5)
    full = v >= cfg.world.max_steer_speed - 1e-6
    assert full.sum() > 20 and np.all(lab[full, 0] <= 1e-5)
    # configs written before the option keep the planner's own Δv
    assert DistillConfig.from_dict({}).effective_labels is False and DistillConfig().effective_labels
    torch.manual_seed(0)
    first = d.fit(1)["loss"]
    d.optimizer.param_groups[0]["lr"] = 3e-3
    d.fit(60)
    after = d.fit(5)["loss"]
    assert after < 0.7 * first
    # the input normaliser has seen each labelled step once, however many fits ran
    norm = net.backbone.encoder.ego_norm
    assert float(norm.count) == pytest.approx(d.data.size, abs=1e-3)
    d.collect(120, oracle_drives=True)
    d.fit(1)
    assert float(norm.count) == pytest.approx(d.data.size, abs=1e-3)


def test_distill_run_checkpoints_resumes_and_loads(cfg, tmp_path):
    out = tmp_path / "run"
    d1 = distill(out, cfg=TINY.__class__(**{**TINY.__dict__, "rounds": 1}), seed=3, progress=False)
    assert d1.round == 1
    conf = json.loads((out / "checkpoints" / "round-0000" / "config.json").read_text())
    assert conf["algo"] == "distill" and conf["method"] == "mf-dagger" and conf["labels"] == d1.data.size
    assert conf["wall_clock_s"] > 0
    assert (out / "data" / "round-0000.npz").is_file()
    # resume and extend to 2 rounds: round 0's data is reloaded, round 1's added
    d2 = distill(out, resume=out, overrides={"rounds": 2, "learning_rate": 2e-4}, progress=False)
    assert d2.round == 2 and len(d2.history) == 2
    assert d2.cfg.learning_rate == 2e-4 and d2.optimizer.param_groups[0]["lr"] == 2e-4
    assert d2.data.size > d1.data.size
    np.testing.assert_array_equal(d2.data.labels[: d1.data.size], d1.data.labels[: d1.data.size])
    # the resumed run folds only its new steps into the input normaliser
    assert float(d2.policy.backbone.encoder.ego_norm.count) == pytest.approx(d2.data.size, abs=1e-3)
    assert json.loads((out / "latest.json").read_text())["checkpoint"] == "checkpoints/round-0001"
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "round-0000",
        "round-0001",
    ]  # newest two
    pol = load_policy(out)
    pol.reset()
    env = MarineNavVectorEnv(cfg, 1, seed=1)
    obs, _ = env.reset()
    a = pol.act({k: v[0] for k, v in obs.items()})
    assert a.shape == (2,) and np.all(np.abs(a) <= 0.1 + 1e-6)
    # a resumed run keeps its settings: the CLI refuses new-run options
    from marineformer.cli import main

    assert main(["distill", "--resume", str(out), "--seed", "1", "--num-envs", "2"]) == 2
    for bad in (
        "sense_radius=0",
        "smoothness=-1",
        "temperature=-1",
        "static_sonar_memory=-1",
        "clearance=-1",
    ):
        assert main(["distill", "--out", str(tmp_path / "bad"), "--set", f"oracle.{bad}"]) == 2
    assert main(["distill", "--resume", str(out), "--set", "oracle.predict=constant_velocity"]) == 2
    assert main(["distill", "--resume", str(out), "--teacher", "sensor"]) == 2
    assert not (tmp_path / "bad").exists()  # refused before the run starts
    # the planner's settings (--set oracle.KEY=VALUE) reach the run's config
    cli_run = tmp_path / "cli"
    args = ["distill", "--out", str(cli_run), "--first-labels", "60", "--rounds", "1", "--grad-steps", "1"]
    args += ["--num-envs", "2", "--set", "oracle.predict=constant_velocity", "--set", "oracle.smoothness=0.5"]
    args += ["--set", "oracle.sense_radius=5", "--set", "oracle.static_sense_radius=4"]
    args += ["--set", "oracle.clearance=0.6", "--set", "oracle.warm_start=false"]
    args += ["--set", "oracle.flow_radius=2.5", "--set", "oracle.static_sonar_memory=3"]
    args += ["--set", "oracle.temperature=1.5", "--batch", "8", "--window", "4"]
    args += ["--node-heads", "4", "--node-layers", "2", "--head-hidden", "16", "--d-model", "48"]
    args += ["--node-hidden", "24", "--tau", "5", "--d-ff", "40"]
    assert main(args) == 0
    conf = json.loads((cli_run / "checkpoints" / "round-0000" / "config.json").read_text())
    assert (conf["network"]["d_model"], conf["network"]["node_hidden"], conf["network"]["tau"]) == (48, 24, 5)
    assert conf["network"]["d_ff"] == 40
    assert (
        conf["network"]["node_heads"],
        conf["network"]["node_layers"],
        conf["network"]["head_hidden"],
    ) == (4, 2, 16)
    assert load_policy(cli_run).config.node_heads == 4  # the student loads with its options
    assert main(["distill", "--resume", str(cli_run), "--node-heads", "2"]) == 2
    assert main(["distill", "--resume", str(cli_run), "--d-model", "32"]) == 2
    assert main(["distill", "--resume", str(cli_run), "--tau", "8"]) == 2
    assert main(["distill", "--resume", str(cli_run), "--d-ff", "64"]) == 2
    assert main(["distill", "--out", str(tmp_path / "bad"), "--tau", "0"]) == 2  # tau must be 1..512
    assert main(["distill", "--out", str(tmp_path / "bad"), "--node-heads", "3"]) == 2  # 3 does not divide 64
    oc = conf["distill"]["oracle"]
    assert (oc["predict"], oc["smoothness"], oc["sense_radius"]) == ("constant_velocity", 0.5, 5.0)
    assert (oc["static_sense_radius"], oc["clearance"], oc["warm_start"]) == (4.0, 0.6, False)
    assert (oc["flow_radius"], oc["static_sonar_memory"], oc["temperature"]) == (2.5, 3, 1.5)
    assert (conf["distill"]["batch"], conf["distill"]["window"]) == (8, 4)
    # the fit's batch shape may change when a run resumes (it does not change the data)
    resumed = ["distill", "--resume", str(cli_run), "--rounds", "2", "--round-labels", "30"]
    resumed += ["--grad-steps", "1"]
    assert main([*resumed, "--batch", "16", "--window", "2"]) == 0
    conf = json.loads((cli_run / "checkpoints" / "round-0001" / "config.json").read_text())
    assert (conf["distill"]["batch"], conf["distill"]["window"]) == (16, 2)
    assert main(["distill", "--resume", str(cli_run), "--window", "0"]) == 2
    # a run whose data was cut short, or went missing, says so
    data0 = out / "data" / "round-0000.npz"
    data0.write_bytes(data0.read_bytes()[: data0.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="round-0000.npz is unreadable .*needed to resume it"):
        distill(out, resume=out, overrides={"rounds": 3}, progress=False)
    data0.unlink()
    with pytest.raises(CheckpointError, match="round-0000.npz is missing"):
        distill(out, resume=out, overrides={"rounds": 3}, progress=False)


def test_ppo_fine_tune_starts_from_the_student(cfg, tmp_path):
    out = tmp_path / "student"
    distill(out, cfg=TINY.__class__(**{**TINY.__dict__, "rounds": 1}), seed=3, progress=False)
    student = load_file(str(out / "checkpoints" / "round-0000" / "model.safetensors"))
    from marineformer.algos.ppo import PPOConfig

    ppo = train(
        tmp_path / "ft",
        test_set="test-2",
        steps=10_000,
        num_envs=4,
        init=out,
        init_log_std=-1.5,
        ppo_cfg=PPOConfig(n_steps=8, critic_warmup_updates=1),
        progress=False,
        tensorboard=False,
        max_updates=1,
    )
    sd = ppo.policy.state_dict()
    # one warm-up update: the actor and the shared backbone are the student's, only the critic moved
    for k, v in student.items():
        if k.startswith("critic.") or k == "log_std" or "norm" in k:
            continue
        torch.testing.assert_close(sd[k], v, msg=k)
    assert not torch.equal(sd["critic.weight"], student["critic.weight"])
    assert torch.allclose(sd["log_std"], torch.full_like(sd["log_std"], -1.5))
    conf = json.loads((tmp_path / "ft" / "latest.json").read_text())
    ck = json.loads((tmp_path / "ft" / conf["checkpoint"] / "config.json").read_text())
    assert ck["init"]["algo"] == "distill" and ck["init"]["env_steps"] > 0
    with pytest.raises(ConfigError, match="only one of them"):
        train(tmp_path / "ft2", init=out, resume=tmp_path / "ft", progress=False, tensorboard=False)


def test_rounds_gathered_then_one_cosine_fit_from_the_cli(cfg, tmp_path, monkeypatch):
    drivers = []
    collect = Distiller.collect

    def recording(self, labels, oracle_drives):
        drivers.append("planner" if oracle_drives else "student")
        return collect(self, labels, oracle_drives)

    monkeypatch.setattr(Distiller, "collect", recording)
    lrs = []
    step = torch.optim.Adam.step

    def recording_step(self, *a, **k):
        lrs.append(self.param_groups[0]["lr"])
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", recording_step)
    from marineformer.cli import main

    run = tmp_path / "run"
    args = ["distill", "--out", str(run)]
    args += ["--first-labels", "80", "--round-labels", "40", "--num-envs", "2", "--rounds", "3"]
    args += ["--round-grad-steps", "0,0,4", "--grad-steps", "2", "--lr-schedule", "cosine", "--lr", "1e-3"]
    args += ["--label-threads", "2"]
    assert main(args) == 0
    assert drivers == ["planner", "student", "student"]
    conf = json.loads((run / "checkpoints" / "round-0002" / "config.json").read_text())
    assert [h["grad_steps"] for h in conf["history"]] == [0, 0, 4]
    assert conf["distill"]["round_grad_steps"] == [0, 0, 4] and conf["distill"]["label_threads"] == 2
    assert conf["distill"]["oracle"]["per_step_seeds"] is True  # labels that do not depend on threads
    # one fit of 4 steps, cosine from 1e-3 down towards 1e-5
    assert lrs[0] == pytest.approx(1e-3) and lrs == sorted(lrs, reverse=True) and lrs[-1] < 0.2e-3
    # resumed, the rounds to come take grad_steps after the list's end, at a constant rate
    lrs.clear()
    assert main(["distill", "--resume", str(run), "--rounds", "4", "--lr-schedule", "constant"]) == 0
    assert drivers[-1] == "student" and lrs == [pytest.approx(1e-3)] * 2
    assert main(["distill", "--resume", str(run), "--fit-checkpoint-steps", "-1"]) == 2
    with pytest.raises(SystemExit):  # argparse says what is wrong with the list
        main(["distill", "--resume", str(run), "--round-grad-steps", "1,x"])
    with pytest.raises(ConfigError, match="per_step_seeds"):
        DistillConfig(label_threads=2).validate()  # one random stream for all envs: one thread only
    with pytest.raises(ConfigError, match="lr_schedule"):
        DistillConfig(lr_schedule="linear").validate()
    with pytest.raises(ConfigError, match="min_learning_rate"):
        DistillConfig(lr_schedule="cosine", learning_rate=1e-6).validate()
    DistillConfig(learning_rate=1e-6).validate()  # a constant rate below the cosine's floor is fine


def test_a_run_killed_inside_a_fit_resumes_there_and_ends_as_if_never_stopped(
    cfg, tmp_path, monkeypatch, capsys
):
    import marineformer.train.distill as distillation

    run_cfg = TINY.__class__(**{**TINY.__dict__, "grad_steps": 7, "fit_checkpoint_steps": 3})
    whole = distill(tmp_path / "whole", cfg=run_cfg, seed=2)
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    # progress lines inside each fit (steps 3 and 6 of 7), then the round's record
    assert [(x.get("fit_step"), x["round"]) for x in lines] == [
        (3, 0),
        (6, 0),
        (None, 0),
        (3, 1),
        (6, 1),
        (None, 1),
    ]
    # the rate counts fit time only (not the round's collection before it)
    assert lines[3]["steps_per_s"] >= 3 / whole.history[1]["fit_s"]
    assert sorted(p.name for p in (tmp_path / "whole" / "checkpoints").iterdir()) == [
        "round-0000",
        "round-0001",
    ]

    save = distillation.save_inside_fit
    saved = []

    def killed_after_second(run_dir, d, meta):
        path = save(run_dir, d, meta)
        saved.append(path.name)
        if d.round == 1 and d.fit_progress["step"] == 6:
            raise KeyboardInterrupt  # as if killed right after this checkpoint
        return path

    monkeypatch.setattr(distillation, "save_inside_fit", killed_after_second)
    run = tmp_path / "killed"
    with pytest.raises(KeyboardInterrupt):
        distill(run, cfg=run_cfg, seed=2, progress=False)
    assert saved[-1] == "round-0001-step-0000006"
    assert (
        json.loads((run / "latest.json").read_text())["checkpoint"] == "checkpoints/round-0001-step-0000006"
    )
    # the round's data is on disk with the checkpoint; older checkpoints inside fits are gone
    assert (run / "data" / "round-0001.npz").is_file()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "round-0000",
        "round-0001-step-0000006",
    ]
    conf = json.loads((run / "checkpoints" / "round-0001-step-0000006" / "config.json").read_text())
    assert (
        conf["round"] == 1 and conf["fit_progress"]["step"] == 6 and conf["fit_progress"]["loss_steps"] == 6
    )
    assert load_policy(run).config.arch == "marineformer"  # loads like any checkpoint

    monkeypatch.setattr(distillation, "save_inside_fit", save)
    collects = []
    collect = Distiller.collect

    def recording(self, labels, oracle_drives):
        collects.append(self.round)
        return collect(self, labels, oracle_drives)

    monkeypatch.setattr(Distiller, "collect", recording)
    # settings that would change the fit under way are refused (later rounds may take new ones)
    with pytest.raises(
        ConfigError, match=r"inside round 1's fit \(step 6 of 7\); round 1's gradient steps 7 -> 9"
    ):
        distill(run, resume=run, overrides={"grad_steps": 9}, progress=False)
    with pytest.raises(ConfigError, match="learning_rate 0.001 -> 0.002, batch 8 -> 4"):
        distill(run, resume=run, overrides={"learning_rate": 2e-3, "batch": 4}, progress=False)
    assert collects == []
    resumed = distill(run, resume=run, progress=False)
    assert collects == []  # round 1's labels were kept: only its last step was left to fit
    assert resumed.round == 2 and len(resumed.history) == 2
    for key in ("labels", "data", "grad_steps", "env_steps", "driver_success_rate", "loss"):
        assert [h[key] for h in resumed.history] == pytest.approx([h[key] for h in whole.history]), key
    a, b = whole.policy.state_dict(), resumed.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same weights, bit for bit
    np.testing.assert_array_equal(
        resumed.data.labels[: resumed.data.size], whole.data.labels[: whole.data.size]
    )
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["round-0000", "round-0001"]
    with pytest.raises(ConfigError, match="fit_checkpoint_steps"):
        DistillConfig(fit_checkpoint_steps=-1).validate()


def test_fit_check_refits_a_runs_labels_and_scores_checkpoints_by_nearest_obstacle(cfg, tmp_path, capsys):
    """scripts/fit_check.py's main, called in this process (issue 54: five starts of a process saved)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import fit_check

    run = tmp_path / "run"
    distill(run, cfg=TINY, seed=2, progress=False)  # 2 rounds: the planner's, then the student's
    trained_opts = ["--lr", "2e-3", "--max-grad-norm", "0.5", "--near-weight", "3"]
    for name, steps, opts in (("untrained", 0, []), ("trained", 60, trained_opts)):
        fit = ["fit", "--run", str(run), "--rounds", "2", "--steps", str(steps), "--batch", "8"]
        fit_check.main([*fit, *opts, "--window", "4", "--threads", "1", "--out", str(tmp_path / name)])
    conf = json.loads((tmp_path / "trained" / "checkpoints" / "fit" / "config.json").read_text())
    assert conf["fit_check"]["steps"] == 60 and conf["distill"]["window"] == 4
    # --lr and --max-grad-norm replace the run's; --min-lr stays the run's
    assert conf["distill"]["learning_rate"] == 2e-3 and conf["distill"]["max_grad_norm"] == 0.5
    assert conf["distill"]["min_learning_rate"] == TINY.min_learning_rate
    assert (conf["distill"]["near_weight"], conf["fit_check"]["near_weight"]) == (3.0, 3.0)
    untrained = json.loads((tmp_path / "untrained" / "checkpoints" / "fit" / "config.json").read_text())
    assert untrained["distill"]["learning_rate"] == TINY.learning_rate
    assert (
        conf["labels"]
        == json.loads((run / "checkpoints" / "round-0001" / "config.json").read_text())["labels"]
    )
    load_policy(tmp_path / "trained").reset()  # loads like any student
    report = tmp_path / "loss.json"
    ckpts = [str(tmp_path / "untrained"), str(tmp_path / "trained")]
    loss = [
        "loss",
        "--run",
        str(run),
        "--checkpoint",
        *ckpts,
        "--rounds",
        "0",
        "1",
        "--batches",
        "8",
    ]
    fit_check.main([*loss, "--out", str(report)])
    rounds = json.loads(report.read_text())["rounds"]
    for r in ("0", "1"):
        before, after = (rounds[r]["loss"][c]["all"] for c in ckpts)
        assert np.isfinite(before) and after < before  # 60 steps of the fit lower the loss on its labels
        assert rounds[r]["shares"]["all"] == 1.0
    capsys.readouterr()
    for bad, says in (
        (["--rounds", "3", "--steps", "1", "--out", str(tmp_path / "x")], "round-0002.npz is missing"),
        (["--rounds", "2", "--steps", "1", "--lr", "0", "--out", str(tmp_path / "y")], "learning_rate > 0"),
    ):
        with pytest.raises(SystemExit) as exit_:
            fit_check.main(["fit", "--run", str(run), *bad])
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and err.startswith("fit_check: error: ") and says in err, err
        assert len(err.strip().splitlines()) == 1


def test_removed_options_load_from_shipped_configs_and_refuse_a_resume(cfg, tmp_path, capsys):
    from pathlib import Path

    from marineformer.algos.distill import removed_options_in_use
    from marineformer.cli import main

    models = Path(__file__).resolve().parents[1] / "models"
    used = {}
    for conf_file in sorted(models.glob("*/config.json")):
        conf = json.loads(conf_file.read_text())
        if "distill" in conf:  # the planner and fit settings of every shipped student still read
            DistillConfig.from_dict(conf["distill"])
            used[conf_file.parent.name] = removed_options_in_use(conf["distill"])
    assert used["mf-dagger5"] == []
    # the distill tables of earlier students (their model directories are in git history) still read,
    # and name the removed options they had switched on
    plain = json.loads((models / "mf-dagger5" / "config.json").read_text())["distill"]
    for removed, expect in (
        (
            {"first_driver": "models/mf-dagger", "first_driver_rounds": 7},
            ["first_driver='models/mf-dagger'", "first_driver_rounds=7"],
        ),
        ({"first_driver": None, "first_driver_rounds": 1, "newest_share": 0.5}, ["newest_share=0.5"]),
    ):
        DistillConfig.from_dict({**plain, **removed})
        assert removed_options_in_use({**plain, **removed}) == expect
    # the flags are gone
    for flag in ("--mirror-prob", "--newest-share", "--student-noise", "--fit-precision", "--action-bins"):
        with pytest.raises(SystemExit):
            main(["distill", "--out", str(tmp_path / "x"), flag, "1"])
    # the planner's options are [oracle] keys now (--set oracle.KEY=VALUE, a recipe, --teacher)
    for flag in ("sense-radius", "predict", "static-sense-radius", "static-sonar-memory", "smoothness",
                 "flow-radius", "temperature", "clearance"):  # fmt: skip
        with pytest.raises(SystemExit):
            main(["distill", "--out", str(tmp_path / "x"), f"--oracle-{flag}", "1"])
    with pytest.raises(SystemExit):
        main(["distill", "--out", str(tmp_path / "x"), "--oracle-no-warm-start"])
    for flag in ("--first-driver", "--data-from", "--branch"):
        with pytest.raises(SystemExit):
            main(["distill", "--out", str(tmp_path / "x"), flag, str(tmp_path)])
    capsys.readouterr()
    # a run that recorded one of them on is not resumed: one line says why
    run = tmp_path / "run"
    small = ["--num-envs", "2", "--first-labels", "40", "--rounds", "1", "--grad-steps", "1"]
    assert main(["distill", *small, "--batch", "4", "--window", "4", "--no-progress", "--out", str(run)]) == 0
    conf_file = run / "checkpoints" / "round-0000" / "config.json"
    plain = json.loads(conf_file.read_text())
    old = {**plain["distill"], "student_noise": 0.0, "first_driver": None, "first_driver_rounds": 1}
    conf_file.write_text(
        json.dumps({**plain, "distill": {**old, "fit_precision": "fp32", "mirror_prob": 0.0}})
    )
    assert main(["distill", "--resume", str(run), "--rounds", "1"]) == 0  # recorded off: resumes
    capsys.readouterr()
    for changed, says in (
        ({"distill": {**old, "newest_share": 0.5}}, "(newest_share=0.5)"),
        ({"data_from": {"run": "runs/src", "rounds": 1}}, "(data_from='runs/src')"),
        ({"network": {**plain["network"], "action_bins": 21}}, "the binned action head was removed"),
    ):
        conf_file.write_text(json.dumps({**plain, **changed}))
        assert main(["distill", "--resume", str(run), "--rounds", "2"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err, err
    assert not (run / "checkpoints" / "round-0001").exists()


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler (a shell may have started the tests with SIGINT ignored)."""
    import signal

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


@pytest.mark.parametrize(
    ("signame", "sigint"),
    # slow since issue 54: SIGTERM with SIGINT at its default, and Ctrl-C (11 s; a Ctrl-C inside a
    # collection stays in the default tier: test_ctrl_c_inside_a_fit_or_round_0s_collection_...)
    [
        pytest.param("SIGINT", "SIG_DFL", marks=pytest.mark.slow),
        pytest.param("SIGTERM", "SIG_DFL", marks=pytest.mark.slow),
        ("SIGTERM", "SIG_IGN"),
    ],
)
def test_ctrl_c_during_a_collection_exits_130_with_one_line_and_the_run_resumes(tmp_path, signame, sigint):
    """Ctrl-C, and SIGTERM (``kill PID``) alike: the run stops at the next safe point, saved; SIGTERM
    too in a job started with SIGINT ignored (``marineformer distill ... &`` from a script)."""
    import signal
    import subprocess
    import sys
    import time

    from marineformer.cli import main

    run = tmp_path / "run"
    # round 0 is short; round 1 would collect for minutes: the Ctrl-C comes during its collection
    cmd = [sys.executable, "-m", "marineformer", "distill", "--out", str(run), "--first-labels", "40"]
    cmd += ["--round-labels", "100000", "--num-envs", "2", "--rounds", "2", "--grad-steps", "2"]
    cmd += ["--batch", "4", "--window", "4", "--threads", "1"]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # SIG_DFL as a terminal starts it, SIG_IGN as a script's `cmd &` does
        preexec_fn=lambda: signal.signal(signal.SIGINT, getattr(signal, sigint)),
    )
    try:
        t0 = time.monotonic()
        while not (run / "latest.json").is_file():  # the first checkpoint: round 0's end
            assert proc.poll() is None and time.monotonic() - t0 < 300, "no checkpoint appeared"
            time.sleep(0.05)
        time.sleep(3.0)  # round 1's collection (minutes) has started and drawn its bar, on a slow machine too
        proc.send_signal(getattr(signal, signame))
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert "round 1: labelled steps (the student drives)" in err  # the bar of the collection
    assert err.splitlines()[-1] == (
        "marineformer distill: interrupted: in round 1's collection, which cannot be saved midway (its labels "
        f"so far are dropped and the resumed run collects them anew); saved {run}/checkpoints/round-0000; "
        f"continue with marineformer distill --resume {run}"
    )
    assert json.loads((run / "latest.json").read_text())["checkpoint"] == "checkpoints/round-0000"
    assert sorted(p.name for p in (run / "data").iterdir()) == ["round-0000.npz"]
    # the run goes on from round 0's end (round 1 given fewer labels: a resumed run may change them)
    assert main(["distill", "--resume", str(run), "--round-labels", "20", "--no-progress"]) == 0
    conf = json.loads((run / "checkpoints" / "round-0001" / "config.json").read_text())
    assert [h["labels"] for h in conf["history"]] == [40, 20]
    assert conf["env_steps"] == 60  # the dropped labels count nowhere


def test_ctrl_c_inside_a_fit_or_round_0s_collection_resumes_as_if_never_stopped(
    cfg, tmp_path, monkeypatch, default_sigint
):
    import os
    import signal

    from marineformer.algos.distill import Stopped

    run_cfg = dataclasses.replace(TINY, grad_steps=7, fit_checkpoint_steps=3)
    whole = distill(tmp_path / "whole", cfg=run_cfg, seed=2, progress=False)

    def ctrl_c_after(n_calls, cls, name):
        original, calls = getattr(cls, name), []

        def wrapper(*a, **k):
            out = original(*a, **k)
            calls.append(1)
            if len(calls) == n_calls:
                os.kill(os.getpid(), signal.SIGINT)
            return out

        monkeypatch.setattr(cls, name, wrapper)

    def same_as_whole(d):
        assert d.round == 2
        for key in ("labels", "data", "grad_steps", "env_steps", "driver_success_rate", "loss"):
            assert [h[key] for h in d.history] == pytest.approx([h[key] for h in whole.history]), key
        a, b = whole.policy.state_dict(), d.policy.state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a)  # the same weights, bit for bit

    # inside round 1's fit, during its step 4 (0-based; round 0 took 7): saved after step 5
    ctrl_c_after(7 + 5, torch.optim.Adam, "step")
    run = tmp_path / "fit"
    with pytest.raises(RunInterrupted) as stopped:
        distill(run, cfg=run_cfg, seed=2, progress=False)
    assert isinstance(stopped.value.__cause__, Stopped)
    ckpt = run / "checkpoints" / "round-0001-step-0000005"  # between two checkpoints every 3 steps
    assert str(stopped.value) == (
        f"in round 1's fit at step 5 of 7; saved {ckpt}; continue with marineformer distill --resume {run}"
    )
    assert (
        json.loads((run / "latest.json").read_text())["checkpoint"] == "checkpoints/round-0001-step-0000005"
    )
    assert json.loads((ckpt / "config.json").read_text())["fit_progress"]["loss_steps"] == 5
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back
    monkeypatch.undo()
    same_as_whole(distill(run, resume=run, progress=False))

    # inside round 0's collection, before any checkpoint: the run's start is saved
    ctrl_c_after(10, MarineNavVectorEnv, "step")
    run = tmp_path / "collect"
    with pytest.raises(RunInterrupted) as stopped:
        distill(run, cfg=run_cfg, seed=2, progress=False)
    assert str(stopped.value) == (
        "in round 0's collection, which cannot be saved midway (its labels so far are dropped and the "
        f"resumed run collects them anew); saved {run / 'checkpoints' / 'start'}; continue with "
        f"marineformer distill --resume {run}"
    )
    conf = json.loads((run / "checkpoints" / "start" / "config.json").read_text())
    assert (conf["round"], conf["labels"], conf["env_steps"], conf["episodes_started"]) == (0, 0, 0, 0)
    monkeypatch.undo()
    same_as_whole(distill(run, resume=run, progress=False))
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["round-0000", "round-0001"]


def test_distill_shows_a_bar_of_the_labelled_steps_unless_no_progress(tmp_path, capsys):
    from marineformer.cli import main

    args = ["distill", "--first-labels", "40", "--num-envs", "2", "--rounds", "1", "--grad-steps", "1"]
    args += ["--batch", "4", "--window", "4"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "round 0: labelled steps (the planner drives):   0%" in err and "/40 [" in err
    assert main([*args, "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "labelled steps" not in err and json.loads(out.splitlines()[-1])["labels"] == 40


# ----------------------------------------------------------------------------- recipes and teachers

ROOT = Path(__file__).resolve().parents[1]

TINY_RECIPE = """
[run]
seed = 1
threads = 1

[distill]
num_envs = 2
first_round_labels = 40
round_labels = 20
rounds = 2
grad_steps = 1
batch = 4
window = 4

[oracle]
teacher = "sensor"
horizon = 20
n_noisy = 4

[network]
d_model = 32
node_hidden = 16
tau = 4
"""


def test_a_recipe_runs_through_the_cli_records_itself_and_a_resume_keeps_it(tmp_path, capsys):
    from marineformer.cli import main
    from marineformer.train.cli import recipe_configs

    recipe = tmp_path / "tiny.toml"
    recipe.write_text(TINY_RECIPE)
    run = tmp_path / "run"
    # recipe < --set < options: rounds 2 -> 1 by --set; seed 1 -> 2 and batch 8 -> 6 by the options
    sets = ["distill.rounds=1", "oracle.clearance=0.5", "distill.batch=8"]
    args = ["distill", "--config", str(recipe), *(x for s in sets for x in ("--set", s))]
    assert main([*args, "--seed", "2", "--batch", "6", "--no-progress", "--out", str(run)]) == 0
    capsys.readouterr()
    conf = json.loads((run / "checkpoints" / "round-0000" / "config.json").read_text())
    assert conf["round"] == 1 and conf["seed"] == 2 and conf["test_set"] == "test-2"
    assert (conf["distill"]["rounds"], conf["distill"]["batch"], conf["distill"]["num_envs"]) == (1, 6, 2)
    assert (conf["network"]["d_model"], conf["network"]["tau"]) == (32, 4)
    oc = conf["distill"]["oracle"]  # the sensor teacher, its horizon and clearance from the recipe
    assert (oc["sense_radius"], oc["predict"], oc["flow_radius"], oc["static_sonar_memory"]) == (
        5.0,
        "constant_velocity",
        2.5,
        0,
    )
    assert (oc["horizon"], oc["n_noisy"], oc["clearance"]) == (20, 4, 0.5) and "teacher" not in oc
    rec = conf["recipe"]
    assert rec["file"] == str(recipe) and rec["set"] == sets
    assert rec["run"] == {"arch": "marineformer", "test_set": "test-2", "seed": 2, "threads": 1} | {
        "checkpoint_minutes": 10.0,
        "device": "cpu",
        "compile": False,
    }
    assert rec["oracle"]["teacher"] == "sensor" and rec["oracle"]["clearance"] == 0.5
    assert rec["distill"]["rounds"] == 1 and rec["distill"]["batch"] == 6
    # the record is a recipe of its own: it builds the configs the run used
    settings, dc, net = recipe_configs({k: rec[k] for k in ("run", "distill", "oracle", "network")})
    assert settings == rec["run"] and dc == DistillConfig.from_dict(conf["distill"])
    assert net == NetworkConfig.from_dict(conf["network"])
    # a resumed run keeps its recipe: --config / --set are refused with one line
    for extra in (["--config", str(recipe)], ["--set", "distill.rounds=2"]):
        assert main(["distill", "--resume", str(run), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "keeps its recorded recipe" in err, err
    assert main(["distill", "--resume", str(run), "--rounds", "2", "--no-progress"]) == 0
    later = json.loads((run / "checkpoints" / "round-0001" / "config.json").read_text())
    assert later["round"] == 2 and later["distill"]["rounds"] == 2 and later["recipe"] == rec
    # without --config the options alone make the run's recipe
    plain = tmp_path / "plain"
    small = ["--num-envs", "2", "--first-labels", "20", "--rounds", "1", "--grad-steps", "1", "--batch", "4"]
    assert main(["distill", *small, "--window", "4", "--teacher", "sensor", "--no-progress", "--out",
                 str(plain)]) == 0  # fmt: skip
    rec = json.loads((plain / "checkpoints" / "round-0000" / "config.json").read_text())["recipe"]
    assert rec["file"] is None and rec["set"] == [] and rec["oracle"]["teacher"] == "sensor"


def test_teacher_presets_resolve_to_the_documented_planner_and_keys_override_them():
    from marineformer.algos.distill import TEACHERS, teacher_oracle
    from marineformer.config import SensorConfig
    from marineformer.train.cli import recipe_configs

    base = DistillConfig().oracle
    assert teacher_oracle({}) == teacher_oracle({"teacher": "privileged"}) == base
    assert (base.sense_radius, base.static_sense_radius, base.static_sonar_memory, base.flow_radius) == (
        None,
        None,
        None,
        None,
    )
    assert base.predict == "exact"  # the privileged planner knows the whole world
    sensor = teacher_oracle({"teacher": "sensor"})
    assert sensor == dataclasses.replace(
        base,
        sense_radius=5.0,
        predict="constant_velocity",
        static_sense_radius=5.0,
        static_sonar_memory=0,
        flow_radius=2.5,
    )
    sc = SensorConfig()  # what the student's sensors cover
    assert sensor.sense_radius == sc.tracker_range and sensor.static_sense_radius == sc.sonar_range
    assert sensor.flow_radius == sc.flow_extent / 2
    assert set(TEACHERS) == {"privileged", "sensor"}
    # what the planner of the shipped student knew: the sensor teacher's
    info = ("sense_radius", "predict", "static_sense_radius", "static_sonar_memory", "flow_radius")
    shipped = json.loads((ROOT / "models" / "mf-dagger5" / "config.json").read_text())
    oc = DistillConfig.from_dict(shipped["distill"]).oracle
    preset = teacher_oracle({"teacher": "sensor"})
    assert [getattr(oc, k) for k in info] == [getattr(preset, k) for k in info]
    # any other [oracle] key overrides the preset's value
    assert teacher_oracle({"teacher": "sensor", "sense_radius": 3}) == dataclasses.replace(
        sensor, sense_radius=3.0
    )
    assert teacher_oracle({"teacher": "sensor", "static_sonar_memory": None}).static_sonar_memory is None
    assert teacher_oracle({"predict": "constant_velocity"}) == dataclasses.replace(
        base, predict="constant_velocity"
    )
    # through a recipe, and label_threads brings per-step seeds unless [oracle] says otherwise
    _, cfg, _ = recipe_configs({"oracle": {"teacher": "sensor"}, "distill": {"label_threads": 2}})
    assert cfg.oracle == dataclasses.replace(sensor, per_step_seeds=True) and cfg.label_threads == 2
    _, cfg, _ = recipe_configs({"oracle": {"teacher": "sensor", "per_step_seeds": False}})
    assert cfg.oracle == sensor


@pytest.mark.parametrize(
    ("recipe", "says"),
    [
        ({"distill": {"roundz": 3}}, r"\[distill\] has unknown keys \['roundz'\]"),
        (
            {"oracle": {"teacher": "omniscient"}},
            r"oracle\.teacher='omniscient' is unknown: allowed privileged, sensor",
        ),
        ({"oracle": {"teacher": 1}}, r"oracle\.teacher=1"),
        ({"oracle": {"sense_radius": 0}}, r"oracle\.sense_radius=0"),
        ({"oracle": {"clearance": "wide"}}, r"oracle\.clearance='wide' should be a number"),
        ({"oracle": {"warm_start": 0}}, r"oracle\.warm_start=0 should be true or false"),
        ({"oracle": {"sense": 5}}, r"\[oracle\] has unknown keys \['sense'\]"),
        ({"distill": {"rounds": 0}}, r"distill\.rounds=0 is invalid"),
        (
            {"distill": {"oracle": {}}},
            r"distill\.oracle: give the teacher's settings as the \[oracle\] table",
        ),
        (
            {"distill": {"label_threads": 2}, "oracle": {"per_step_seeds": False}},
            r"needs oracle\.per_step_seeds",
        ),
        ({"network": {"tau": 0}}, r"network\.tau=0 is invalid"),
        ({"network": {"arch": "gru"}}, r"network\.arch='gru' but run\.arch='marineformer'"),
        ({"run": {"seed": -1}}, r"run\.seed=-1 should be an integer >= 0"),
        ({"run": {"arch": "lin"}}, r"run\.arch='lin' is invalid"),
        ({"run": {"test_set": "test-9"}}, r"run\.test_set: unknown test set 'test-9'"),
        ({"run": {"steps": 10}}, r"\[run\] has unknown keys \['steps'\]"),
        ({"reward": {"goal": 1.0}}, r"recipe tables \['reward'\] are unknown"),
    ],
)
def test_a_bad_recipe_key_is_one_error_naming_it(recipe, says):
    from marineformer.train.cli import recipe_configs

    with pytest.raises(ConfigError, match=says):
        recipe_configs(recipe)


def test_a_bad_recipe_fails_from_the_cli_with_one_line(tmp_path, capsys):
    from marineformer.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[oracle]\nteacher = "omniscient"\n')
    for args in (["--config", str(bad)], ["--set", "distill.roundz=3"], ["--set", "oracle.teacher=x"]):
        assert main(["distill", *args, "--out", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and ("teacher" in err or "roundz" in err), err
    with pytest.raises(SystemExit):  # argparse names the choices
        main(["distill", "--teacher", "omniscient", "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()


def test_the_mf_dagger_recipe_builds_the_configs_models_mf_dagger5_records():
    from marineformer.algos.distill import removed_options_in_use
    from marineformer.config import EnvConfig
    from marineformer.recipes import load_recipe
    from marineformer.train.cli import recipe_configs

    path = ROOT / "configs" / "mf-dagger.toml"
    recipe = load_recipe(path)
    settings, cfg, net = recipe_configs(recipe)
    shipped = json.loads((ROOT / "models" / "mf-dagger5" / "config.json").read_text())
    assert (settings["test_set"], settings["seed"]) == (shipped["test_set"], shipped["seed"])
    assert settings["arch"] == shipped["network"]["arch"]
    # the recorded configs, less the options since removed (recorded off) and the network fields
    # added since (their defaults): DistillConfig.from_dict / NetworkConfig.from_dict fill them in
    assert removed_options_in_use(shipped["distill"]) == []
    assert cfg == DistillConfig.from_dict(shipped["distill"])
    assert cfg.oracle == DistillConfig.from_dict(shipped["distill"]).oracle
    assert net == NetworkConfig.from_dict(shipped["network"])
    assert EnvConfig.from_dict(shipped["env"]) == env_config_for(settings["test_set"])
    # mf-dagger5 reused another run's first round: the recipe says it runs the settings afresh
    assert shipped["data_from"] == {"run": "runs/dag-y", "rounds": 1}
    header = path.read_text().split("[run]")[0]
    assert "marineformer distill --config configs/mf-dagger.toml --out runs/mf-dagger" in header
    assert "does not replay mf-dagger5's exact data" in header
    assert recipe["oracle"]["teacher"] == "sensor"


def test_the_long_recipe_builds_the_configs_the_default_policy_records():
    """configs/mf-dagger-long.toml, run from its start to its end, made models/mf-dagger-long (the default)."""
    from marineformer.config import EnvConfig
    from marineformer.policies.catalog import DEFAULT_POLICY
    from marineformer.recipes import load_recipe
    from marineformer.train.cli import recipe_configs

    assert DEFAULT_POLICY == "mf-dagger-long"
    settings, cfg, net = recipe_configs(load_recipe(ROOT / "configs" / "mf-dagger-long.toml"))
    shipped = json.loads((ROOT / "models" / "mf-dagger-long" / "config.json").read_text())
    assert shipped["recipe"]["file"] == "configs/mf-dagger-long.toml" and "data_from" not in shipped
    assert (settings["test_set"], settings["seed"]) == (shipped["test_set"], shipped["seed"])
    assert cfg == DistillConfig.from_dict(shipped["distill"])
    assert net == NetworkConfig.from_dict(shipped["network"])
    assert EnvConfig.from_dict(shipped["env"]) == env_config_for(settings["test_set"])
    # the recipe ran to its end: every round, every fit step, the labels its rounds add up to
    assert shipped["round"] == cfg.rounds == len(shipped["history"])
    assert sum(h["grad_steps"] for h in shipped["history"]) == sum(cfg.round_grad_steps)
    assert (
        shipped["labels"] == shipped["history"][-1]["data"] >= cfg.first_round_labels + 8 * cfg.round_labels
    )


def test_the_mpc_teacher_recipe_is_the_long_recipe_with_only_its_teacher_changed():
    """configs/mf-dagger-mpc.toml compares the MPC's students with mf-dagger-long's on the same budget."""
    from marineformer.recipes import load_recipe
    from marineformer.train.cli import recipe_configs

    mpc, planner = (load_recipe(ROOT / "configs" / f"{n}.toml") for n in ("mf-dagger-mpc", "mf-dagger-long"))
    assert {k: v for k, v in mpc.items() if k != "oracle"} == {
        k: v for k, v in planner.items() if k != "oracle"
    }
    from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams

    # the MPC as it was when the recipe ran: its maps became MPCParams' defaults later (issue 52)
    assert mpc["oracle"] == {"teacher": "mpc"} | MPC_BEFORE_MAPS and planner["oracle"]["teacher"] == "sensor"
    (_, a, _), (_, b, _) = recipe_configs(mpc), recipe_configs(planner)
    assert a.mpc == MPCParams(**MPC_BEFORE_MAPS) and b.mpc is None
    assert dataclasses.replace(a, mpc=None, oracle=b.oracle) == b


def test_distill_help_shows_every_option_with_its_default():
    import argparse

    from marineformer.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    p = sub.choices["distill"]
    options = [a for a in p._actions if a.option_strings and a.dest != "help"]
    assert len(options) > 25
    missing = [a.option_strings[0] for a in options if "default" not in (a.help or "")]
    assert missing == []
    assert not any(a.option_strings[0].startswith("--oracle-") for a in options)


def test_the_scaling_curve_takes_each_finished_round_with_its_labels_and_fit_steps(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import scaling_curve

    run = tmp_path / "tiny"
    distill(run, cfg=TINY, seed=1, progress=False)
    cache = tmp_path / "cache"
    # a checkpoint copied aside from inside a fit (the run keeps only its latest): a series of its own
    series = tmp_path / "tiny-fit"
    shutil.copytree(run / "checkpoints" / "round-0001", series / "round-0001-step-0000002")
    cfg1 = json.loads((series / "round-0001-step-0000002" / "config.json").read_text())
    cfg1["history"] = cfg1["history"][:-1]
    cfg1["fit_progress"] = {"round": 1, "step": 2}
    (series / "round-0001-step-0000002" / "config.json").write_text(json.dumps(cfg1))
    args = ["--run", str(run), "--fit-series", str(series), "--episodes", "1", "--cache", str(cache)]
    assert scaling_curve.main([*args, "--out", str(tmp_path / "s.png")]) == 0
    points = json.loads((cache / "curve.json").read_text())
    assert [(p["run"], p["fit_steps"]) for p in points][2:] == [("tiny-fit", 5)]
    points = points[:2]
    assert [p["checkpoint"] for p in points] == ["round-0000", "round-0001"]
    assert points[0]["labels"] < points[1]["labels"] and [p["fit_steps"] for p in points] == [3, 6]
    assert all(0.0 <= p["val-1"] <= 1.0 and 0.0 <= p["val-2"] <= 1.0 for p in points)
    kept = json.loads((cache / "tiny" / "round-0001-val-1.json").read_text())
    assert kept["checkpoint"] == "tiny/round-0001" and kept["test_set"] == "val-1"
    assert (tmp_path / "s.png").stat().st_size > 0


def test_the_scaling_trend_is_fit_on_the_later_half_and_says_where_it_reaches_the_target():
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import scaling_curve

    # compute 1e10 .. 1e15; SR flat at 0.5 for the first three, then +3 points per decade
    sr = [0.5, 0.5, 0.5, 0.53, 0.56, 0.59]
    pts = [
        {"checkpoint": f"round-{i:04d}", "labels": 10**5, "fit_steps": 10 ** (5 + i), "val-1": v}
        for i, v in enumerate(sr)
    ]
    t = scaling_curve.trend(pts, "val-1", 0.65)
    assert t["fit_on"] == ["round-0003", "round-0004", "round-0005"]
    assert t["points_per_decade"] == pytest.approx(3.0) and t["points_per_decade_se"] == pytest.approx(
        0.0, abs=1e-6
    )
    assert t["reaches_target_at"] == pytest.approx(1e17, rel=1e-3) and t["times_last"] == pytest.approx(
        100, rel=1e-3
    )
    # a checkpoint inside a fit counts that fit's steps so far, a finished round its history only
    hist = {"labels": 900, "history": [{"grad_steps": 10.0}, {"grad_steps": 5.0}]}
    assert scaling_curve.budget(hist) == (900, 15)
    assert scaling_curve.budget({**hist, "fit_progress": {"round": 2, "step": 7}}) == (900, 22)
    falling = [dict(p, **{"val-1": 0.6 - 0.01 * i}) for i, p in enumerate(pts)]
    t = scaling_curve.trend(falling, "val-1", 0.65)
    assert t["points_per_decade"] < 0 and t["reaches_target_at"] is None and t["times_last"] is None


def test_near_obstacle_windows_are_drawn_by_their_weight_and_weight_one_draws_as_before():
    from marineformer.algos.distill import window_cdf

    n, ctx, win = 400, 3, 5
    near = np.zeros(n, bool)
    near[100:110] = True  # ten steps near an obstacle
    starts = np.zeros(n, bool)
    starts[::50] = True
    cdf = window_cdf(near, ctx, win, 8.0)
    assert len(cdf) == n - ctx - win
    # a window is near when one of its loss steps (the last `win` of it) is near
    hit = np.array([near[s + ctx : s + ctx + win].any() for s in range(len(cdf))])
    assert np.allclose(np.diff(np.concatenate([[0.0], cdf])), np.where(hit, 8.0, 1.0))
    idx, _, _ = sample_windows(starts, ctx, win, 20000, np.random.default_rng(0), cdf)
    drawn_near = hit[idx[0]].mean()
    share = 8.0 * hit.sum() / (8.0 * hit.sum() + (~hit).sum())
    assert abs(drawn_near - share) < 0.02 and share > 4 * hit.mean()
    # without a cdf the draws are those of runs before the option
    a, _, _ = sample_windows(starts, ctx, win, 64, np.random.default_rng(1))
    first = np.random.default_rng(1).integers(0, n - ctx - win, 64)
    assert (a[0] == first).all()


def test_a_fit_with_near_weight_marks_the_stored_steps_near_an_obstacle_once(cfg):
    near_cfg = dataclasses.replace(TINY, near_weight=4.0, near_radius=3.0)
    net = build_actor_critic(NetworkConfig(d_model=16, node_hidden=8), cfg, seed=0)
    d = Distiller(net, MarineNavVectorEnv(cfg, 4, seed=5), cfg, near_cfg, seed=0)
    d.collect(240, oracle_drives=True)
    d.fit(2)
    from marineformer.sim.sensors import nearest_obstacle_distances

    obs = {k: v[: d.data.size] for k, v in d.data.obs.items()}
    d_ao, d_so = nearest_obstacle_distances(obs, cfg.world.usv_radius)
    assert (d._near == (np.minimum(d_ao, d_so) < 3.0)).all() and len(d._near) == d.data.size
    with pytest.raises(ConfigError, match="near_weight"):
        dataclasses.replace(TINY, near_weight=0.5).validate()


def test_a_run_recorded_before_the_maps_resumes_with_the_mpc_it_had():
    """A run's stored MPC settings that predate the maps' fields keep the MPC before the maps on resume
    (issue 52 made the maps the defaults: without the rule a resumed run would change teacher mid-run)."""
    from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams

    stored = DistillConfig(mpc=MPCParams(**MPC_BEFORE_MAPS)).to_dict()
    for key in MPC_BEFORE_MAPS:
        del stored["mpc"][key]
    assert DistillConfig.from_dict(stored).mpc == MPCParams(**MPC_BEFORE_MAPS)
    today = DistillConfig(mpc=MPCParams()).to_dict()
    assert DistillConfig.from_dict(today).mpc == MPCParams() != MPCParams(**MPC_BEFORE_MAPS)
