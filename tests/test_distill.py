"""DAgger from the oracle: data layout, fitting, checkpoints, resume, and PPO fine-tuning from the student."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from marineformer import load_policy
from marineformer.algos import distill as distill_algo
from marineformer.algos.distill import Dataset, DistillConfig, Distiller, cpu_bf16_units, sample_windows
from marineformer.config import env_config_for
from marineformer.distillation import distill
from marineformer.errors import CheckpointError, ConfigError
from marineformer.nn.marineformer import NetworkConfig, build_actor_critic
from marineformer.oracle import OracleConfig
from marineformer.training import train
from marineformer.vector_env import MarineNavVectorEnv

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


@pytest.mark.parametrize("label_threads", [1, 2])
def test_labelling_beside_the_student_gives_the_data_of_one_after_the_other(cfg, label_threads):
    """The planner labels in a thread while the student acts (Distiller.overlap): the same data."""
    dc = dataclasses.replace(
        TINY, label_threads=label_threads, oracle=dataclasses.replace(TINY.oracle, per_step_seeds=True)
    )
    runs = []
    for overlap in (False, True):
        d = Distiller(
            build_actor_critic(NetworkConfig(), cfg, seed=0),
            MarineNavVectorEnv(cfg, 4, seed=5),
            cfg,
            dc,
            seed=0,
        )
        d.overlap = overlap
        d.collect(160, oracle_drives=False)
        runs.append(d.data)
    a, b = runs
    assert a.size == b.size >= 160
    assert np.array_equal(a.labels[: a.size], b.labels[: b.size]) and np.array_equal(a.starts, b.starts)
    for k in a.obs:
        assert np.array_equal(a.obs[k][: a.size], b.obs[k][: b.size]), k
    assert np.abs(a.labels[: a.size]).max() > 0  # labels, not zeros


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
    d2 = distill(out, resume=True, overrides={"rounds": 2, "learning_rate": 2e-4}, progress=False)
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
    assert main(["distill", "--out", str(tmp_path / "bad"), "--oracle-sense-radius", "0"]) == 2
    assert main(["distill", "--out", str(tmp_path / "bad"), "--oracle-smoothness", "-1"]) == 2
    assert main(["distill", "--out", str(tmp_path / "bad"), "--oracle-temperature", "-1"]) == 2
    assert main(["distill", "--out", str(tmp_path / "bad"), "--oracle-static-sonar-memory", "-1"]) == 2
    assert main(["distill", "--resume", str(out), "--oracle-predict", "constant_velocity"]) == 2
    # the planner's options reach the run's config
    cli_run = tmp_path / "cli"
    args = ["distill", "--out", str(cli_run), "--first-labels", "60", "--rounds", "1", "--grad-steps", "1"]
    args += ["--num-envs", "2", "--oracle-predict", "constant_velocity", "--oracle-smoothness", "0.5"]
    args += ["--oracle-sense-radius", "5", "--oracle-static-sense-radius", "4", "--oracle-clearance", "0.6"]
    args += ["--oracle-no-warm-start", "--oracle-flow-radius", "2.5", "--oracle-static-sonar-memory", "3"]
    args += ["--oracle-temperature", "1.5", "--batch", "8", "--window", "4"]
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
        distill(out, resume=True, overrides={"rounds": 3}, progress=False)
    data0.unlink()
    with pytest.raises(CheckpointError, match="round-0000.npz is missing"):
        distill(out, resume=True, overrides={"rounds": 3}, progress=False)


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


def _heading_steps_match_labels(npz) -> float:
    """Share of steps after which the heading turned by exactly the step's label (the labeler drove)."""
    z = np.load(npz)
    ego, lab, st = z["obs.ego"], z["labels"], z["starts"]
    th = np.arctan2(ego[:, 8], ego[:, 7])
    turned = np.angle(np.exp(1j * (th[1:] - th[:-1]))) / 0.1  # Δθ in units of its 0.1 rad limit
    same_ep = ~st[1:]
    return float(np.mean(np.abs(turned[same_ep] - lab[:-1, 1][same_ep]) < 1e-4))


def test_a_first_driver_drives_round_0_and_counts_in_the_budget(cfg, tmp_path):
    one = TINY.__class__(**{**TINY.__dict__, "rounds": 1})
    planner_run = tmp_path / "planner"
    distill(planner_run, cfg=one, seed=5, progress=False)
    assert _heading_steps_match_labels(planner_run / "data" / "round-0000.npz") > 0.99  # the planner drove
    driven = tmp_path / "driven"
    first = TINY.__class__(**{**one.__dict__, "first_driver": str(planner_run)})
    d = distill(driven, cfg=first, seed=5, progress=False)
    assert d.data.size >= one.first_round_labels
    # the student of planner_run drove: the heading followed its actions, not the planner's labels
    assert _heading_steps_match_labels(driven / "data" / "round-0000.npz") < 0.5
    conf = json.loads((driven / "checkpoints" / "round-0000" / "config.json").read_text())
    assert conf["distill"]["first_driver"] == str(planner_run)
    src = json.loads((planner_run / "checkpoints" / "round-0000" / "config.json").read_text())
    assert conf["init"]["role"] == "round-0 driver"
    assert (conf["init"]["env_steps"], conf["init"]["wall_clock_s"]) == (
        src["env_steps"],
        src["wall_clock_s"],
    )
    # resumed, the run keeps its driver record; a wrong driver path is refused before any labelling
    d2 = distill(driven, resume=True, overrides={"rounds": 2}, progress=False)
    assert d2.round == 2
    assert (
        json.loads((driven / "checkpoints" / "round-0001" / "config.json").read_text())["init"]
        == conf["init"]
    )
    from marineformer.cli import main

    assert main(["distill", "--out", str(tmp_path / "bad"), "--first-driver", str(tmp_path / "nothing")]) == 2
    assert not (tmp_path / "bad" / "data").exists()


def test_rounds_of_a_first_driver_then_one_cosine_fit_from_the_cli(cfg, tmp_path, monkeypatch):
    one = TINY.__class__(**{**TINY.__dict__, "rounds": 1})
    planner_run = tmp_path / "planner"
    distill(planner_run, cfg=one, seed=5, progress=False)
    drivers = []
    collect = Distiller.collect

    def recording(self, labels, oracle_drives, driver=None):
        drivers.append("planner" if oracle_drives else "driver" if driver is not None else "student")
        return collect(self, labels, oracle_drives, driver)

    monkeypatch.setattr(Distiller, "collect", recording)
    lrs = []
    step = torch.optim.Adam.step

    def recording_step(self, *a, **k):
        lrs.append(self.param_groups[0]["lr"])
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", recording_step)
    from marineformer.cli import main

    run = tmp_path / "run"
    args = ["distill", "--out", str(run), "--first-driver", str(planner_run), "--first-driver-rounds", "2"]
    args += ["--first-labels", "80", "--round-labels", "40", "--num-envs", "2", "--rounds", "3"]
    args += ["--round-grad-steps", "0,0,4", "--grad-steps", "2", "--lr-schedule", "cosine", "--lr", "1e-3"]
    args += ["--label-threads", "2"]
    assert main(args) == 0
    assert drivers == ["driver", "driver", "student"]
    conf = json.loads((run / "checkpoints" / "round-0002" / "config.json").read_text())
    assert [h["grad_steps"] for h in conf["history"]] == [0, 0, 4]
    assert conf["distill"]["round_grad_steps"] == [0, 0, 4] and conf["distill"]["label_threads"] == 2
    assert conf["distill"]["oracle"]["per_step_seeds"] is True  # labels that do not depend on threads
    assert conf["init"]["role"] == "driver of rounds 0-1"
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
    import marineformer.distillation as distillation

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

    def recording(self, labels, oracle_drives, driver=None):
        collects.append(self.round)
        return collect(self, labels, oracle_drives, driver)

    monkeypatch.setattr(Distiller, "collect", recording)
    # settings that would change the fit under way are refused (later rounds may take new ones)
    with pytest.raises(
        ConfigError, match=r"inside round 1's fit \(step 6 of 7\); round 1's gradient steps 7 -> 9"
    ):
        distill(run, resume=True, overrides={"grad_steps": 9}, progress=False)
    with pytest.raises(ConfigError, match="learning_rate 0.001 -> 0.002, batch 8 -> 4"):
        distill(run, resume=True, overrides={"learning_rate": 2e-3, "batch": 4}, progress=False)
    assert collects == []
    resumed = distill(run, resume=True, progress=False)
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


def test_binned_action_head_decodes_the_mode_and_fits_two_hot_targets():
    from marineformer.nn.marineformer import BinnedActionHead

    head = BinnedActionHead(torch.nn.Identity(), action_dim=2, bins=21)
    assert head.centres[[0, 5, 10, 15, 20]].tolist() == [
        -1.0,
        -0.5,
        0.0,
        0.5,
        1.0,
    ]  # the planner's manoeuvres
    # two modes, hard left (0.55) and hard right (0.45): the mode, where a mean would be a slight turn
    p = torch.full((2, 21), 1e-6)
    p[:, 0], p[:, 20] = 0.55, 0.45
    assert head(p.log().reshape(1, 42))[0].tolist() == pytest.approx([-1.0, -1.0], abs=1e-4)
    # a value between two centres: two-hot targets, and the decoded action is that value again
    y = torch.tensor([[0.33, -0.87], [1.0, -1.0], [0.0, 0.5]])
    x = (y + 1) * 10
    lo = x.floor().clamp(max=19)
    two_hot = torch.zeros(3, 2, 21)
    two_hot.scatter_(-1, lo.long()[..., None], (1 - (x - lo))[..., None])
    two_hot.scatter_add_(-1, lo.long()[..., None] + 1, (x - lo)[..., None])
    logits = (two_hot + 1e-9).log().reshape(3, 42)
    assert torch.allclose(head(logits), y, atol=1e-5)
    # the cross-entropy is lowest at the two-hot target itself
    at_target = head.loss(logits, y)
    assert torch.all(head.loss(logits, (y + 0.2).clamp(-1, 1)) > at_target + 0.1)
    assert torch.all(at_target < head.loss(torch.zeros(3, 42), y))


def test_a_student_with_action_bins_distils_loads_and_refuses_ppo(cfg, tmp_path):
    from marineformer.algos.ppo import PPO
    from marineformer.cli import main

    run = tmp_path / "bins"
    args = ["distill", "--out", str(run), "--first-labels", "200", "--rounds", "1", "--grad-steps", "40"]
    args += ["--num-envs", "4", "--action-bins", "21", "--lr", "3e-3"]
    assert main(args) == 0
    conf = json.loads((run / "checkpoints" / "round-0000" / "config.json").read_text())
    assert conf["network"]["action_bins"] == 21
    pol = load_policy(run)
    env = MarineNavVectorEnv(cfg, 1, seed=1)
    obs, _ = env.reset()
    pol.reset()
    a = pol.act({k: v[0] for k, v in obs.items()})
    assert a.shape == (2,) and np.all(np.abs(a) <= 0.1 + 1e-6)
    net = build_actor_critic(NetworkConfig(action_bins=21), cfg, seed=0)
    d = Distiller(net, MarineNavVectorEnv(cfg, 4, seed=5), cfg, TINY, seed=0)
    d.collect(240, oracle_drives=True)
    first = d.fit(1)["loss"]
    d.optimizer.param_groups[0]["lr"] = 3e-3
    d.fit(60)
    assert d.fit(5)["loss"] < 0.7 * first  # cross-entropy over the bins goes down
    assert main(["distill", "--resume", str(run), "--action-bins", "11"]) == 2  # fixed for a run
    with pytest.raises(ConfigError, match="action_bins"):
        NetworkConfig(action_bins=2).validate()
    with pytest.raises(ConfigError, match="Gaussian"):
        PPO(MarineNavVectorEnv(cfg, 2, seed=0), policy=net)


def test_a_run_reusing_driven_rounds_equals_one_that_collected_them(cfg, tmp_path):
    from marineformer.cli import main

    driver = tmp_path / "driver"
    distill(driver, cfg=TINY.__class__(**{**TINY.__dict__, "rounds": 1}), seed=5, progress=False)
    collect_cfg = TINY.__class__(
        **{**TINY.__dict__, "rounds": 3, "first_driver": str(driver), "first_driver_rounds": 2}
    )
    collect_cfg = collect_cfg.__class__(**{**collect_cfg.__dict__, "round_grad_steps": (0, 0, 4)})
    collect_cfg = collect_cfg.__class__(**{**collect_cfg.__dict__, "fit_checkpoint_steps": 2})
    source = tmp_path / "source"
    distill(source, cfg=collect_cfg, seed=4, progress=False)
    # the same collection with another student (binned head), collected afresh and reused
    bins = NetworkConfig(action_bins=21)
    afresh = distill(tmp_path / "afresh", cfg=collect_cfg, seed=4, net_cfg=bins, progress=False)
    fit_cfg = DistillConfig(rounds=3, round_grad_steps=(0, 0, 4), grad_steps=3, batch=8, window=8)
    fit_cfg = fit_cfg.__class__(**{**fit_cfg.__dict__, "fit_checkpoint_steps": 2})
    reused = distill(
        tmp_path / "reused", cfg=fit_cfg, net_cfg=bins, data_from=source, data_rounds=2, progress=False
    )
    n = reused.data.size
    assert n == afresh.data.size
    np.testing.assert_array_equal(reused.data.labels[:n], afresh.data.labels[:n])
    np.testing.assert_array_equal(reused.data.obs["ao"][:n], afresh.data.obs["ao"][:n])
    a, b = afresh.policy.state_dict(), reused.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # same labels, same fit: the same student
    src_conf = json.loads((source / "checkpoints" / "round-0002" / "config.json").read_text())
    conf = json.loads((tmp_path / "reused" / "checkpoints" / "round-0002" / "config.json").read_text())
    assert conf["init"] == src_conf["init"] and conf["data_from"]["rounds"] == 2
    assert conf["distill"]["first_driver"] == str(driver) and conf["seed"] == 4
    # the source's collection time is in the budget
    assert [h["collect_s"] for h in conf["history"][:2]] == [h["collect_s"] for h in src_conf["history"][:2]]
    assert conf["wall_clock_s"] >= sum(h["collect_s"] for h in src_conf["history"][:2])
    assert conf["env_steps"] == src_conf["env_steps"]
    link = tmp_path / "reused" / "data" / "round-0001.npz"
    assert link.stat().st_ino == (source / "data" / "round-0001.npz").stat().st_ino  # linked, not copied
    # only rounds the driver drove can be reused; the run's own collection settings are refused
    with pytest.raises(ConfigError, match="data-rounds 3"):
        distill(tmp_path / "bad", cfg=fit_cfg, data_from=source, data_rounds=3, progress=False)
    bad = ["distill", "--out", str(tmp_path / "bad2"), "--data-from", str(source), "--data-rounds", "2"]
    assert main([*bad, "--oracle-clearance", "0.5"]) == 2
    assert main([*bad, "--seed", "1"]) == 2
    assert main(["distill", "--out", str(tmp_path / "bad3"), "--data-from", str(source)]) == 2


def test_fit_check_refits_a_runs_labels_and_scores_checkpoints_by_nearest_obstacle(cfg, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    run = tmp_path / "run"
    distill(run, cfg=TINY, seed=2, progress=False)  # 2 rounds: the planner's, then the student's
    script = [sys.executable, str(Path(__file__).resolve().parents[1] / "scripts" / "fit_check.py")]
    trained_opts = [
        "--lr",
        "2e-3",
        "--max-grad-norm",
        "0.5",
        "--mirror-prob",
        "0.5",
        "--newest-share",
        "0.25",
    ]
    for name, steps, opts in (("untrained", 0, []), ("trained", 60, trained_opts)):
        fit = [*script, "fit", "--run", str(run), "--rounds", "2", "--steps", str(steps), "--batch", "8"]
        subprocess.run(
            [*fit, *opts, "--window", "4", "--threads", "1", "--out", str(tmp_path / name)], check=True
        )
    conf = json.loads((tmp_path / "trained" / "checkpoints" / "fit" / "config.json").read_text())
    assert conf["fit_check"]["steps"] == 60 and conf["distill"]["window"] == 4
    # --lr and --max-grad-norm replace the run's; --min-lr stays the run's
    assert conf["distill"]["learning_rate"] == 2e-3 and conf["distill"]["max_grad_norm"] == 0.5
    assert conf["distill"]["min_learning_rate"] == TINY.min_learning_rate
    assert conf["distill"]["mirror_prob"] == 0.5 and conf["distill"]["newest_share"] == 0.25
    untrained = json.loads((tmp_path / "untrained" / "checkpoints" / "fit" / "config.json").read_text())
    assert untrained["distill"]["learning_rate"] == TINY.learning_rate
    assert untrained["distill"]["mirror_prob"] == TINY.mirror_prob
    assert (
        conf["labels"]
        == json.loads((run / "checkpoints" / "round-0001" / "config.json").read_text())["labels"]
    )
    load_policy(tmp_path / "trained").reset()  # loads like any student
    report = tmp_path / "loss.json"
    ckpts = [str(tmp_path / "untrained"), str(tmp_path / "trained")]
    loss = [
        *script,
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
    subprocess.run([*loss, "--out", str(report)], check=True)
    rounds = json.loads(report.read_text())["rounds"]
    for r in ("0", "1"):
        before, after = (rounds[r]["loss"][c]["all"] for c in ckpts)
        assert np.isfinite(before) and after < before  # 60 steps of the fit lower the loss on its labels
        assert rounds[r]["shares"]["all"] == 1.0
    bad = subprocess.run([*script, "fit", "--run", str(run), "--rounds", "3", "--steps", "1", "--out",
                          str(tmp_path / "x")], capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "round-0002.npz is missing" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run([*script, "fit", "--run", str(run), "--rounds", "2", "--steps", "1", "--lr", "0",
                          "--out", str(tmp_path / "y")], capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "learning_rate > 0" in bad.stderr and "Traceback" not in bad.stderr


def test_a_branch_goes_on_from_a_round_as_its_run_would_or_with_new_later_settings(cfg, tmp_path, capsys):
    from marineformer.cli import main

    source = tmp_path / "source"
    # (a run with checkpoints inside its fits reseeds each round, so a branch can repeat it exactly)
    run_cfg = TINY.__class__(**{**TINY.__dict__, "rounds": 3, "fit_checkpoint_steps": 2})
    whole = distill(source, cfg=run_cfg, seed=6, progress=False)
    # every finished round keeps its checkpoint (a few MB each), so any round can be branched from
    assert sorted(p.name for p in (source / "checkpoints").iterdir()) == [
        "round-0000",
        "round-0001",
        "round-0002",
    ]
    before = {str(p.relative_to(source)): p.stat().st_mtime_ns for p in source.rglob("*")}
    same = tmp_path / "same"
    assert main(["distill", "--branch", str(source), "--branch-round", "0", "--out", str(same)]) == 0
    resumed = distill(same, resume=True, progress=False)  # nothing left: it already ran rounds 1-2
    assert resumed.round == 3
    n = whole.data.size
    np.testing.assert_array_equal(resumed.data.labels[:n], whole.data.labels[:n])
    a, b = whole.policy.state_dict(), resumed.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same settings: the run it branched from
    conf = json.loads((same / "checkpoints" / "round-0002" / "config.json").read_text())
    src_conf = json.loads((source / "checkpoints" / "round-0002" / "config.json").read_text())
    assert conf["branched_from"] == {"run": str(source), "round": 0}
    assert conf["history"][0] == src_conf["history"][0]
    # round 0's time is in the branch's wall clock
    assert conf["wall_clock_s"] > src_conf["history"][0]["collect_s"] + src_conf["history"][0]["fit_s"]
    assert (same / "data" / "round-0000.npz").stat().st_ino == (
        source / "data" / "round-0000.npz"
    ).stat().st_ino

    longer = tmp_path / "longer"
    args = ["distill", "--branch", str(source), "--branch-round", "1", "--out", str(longer)]
    assert main([*args, "--round-grad-steps", "3,3,7"]) == 0
    conf = json.loads((longer / "checkpoints" / "round-0002" / "config.json").read_text())
    assert [h["grad_steps"] for h in conf["history"]] == [3, 3, 7]
    assert conf["history"][:2] == src_conf["history"][:2] and conf["labels"] == src_conf["labels"]
    assert {
        str(p.relative_to(source)): p.stat().st_mtime_ns for p in source.rglob("*")
    } == before  # the source is untouched
    assert json.loads((source / "latest.json").read_text())["checkpoint"] == "checkpoints/round-0002"

    capsys.readouterr()
    assert (
        main(["distill", "--branch", str(source), "--branch-round", "5", "--out", str(tmp_path / "b1")]) == 2
    )
    assert "round-0005 is missing" in capsys.readouterr().err
    assert main([*args, "--round-grad-steps", "3"]) == 2  # into a run directory that is not empty
    assert "is not empty" in capsys.readouterr().err
    assert main(["distill", "--branch", str(source), "--branch-round", "1"]) == 2  # no --out
    assert main(["distill", "--branch", str(source), "--out", str(tmp_path / "b2")]) == 2  # no round
    b3 = ["distill", "--branch", str(source), "--branch-round", "1", "--out", str(tmp_path / "b3")]
    assert main([*b3, "--seed", "2"]) == 2  # a branch keeps its run's seed
    assert "a branch keeps its checkpoint's" in capsys.readouterr().err
    assert not (tmp_path / "b3").exists()


@pytest.mark.filterwarnings("ignore:--fit-precision bf16 on a CPU without BF16 units")  # tested below
def test_a_bf16_fit_follows_the_fp32_fit_and_keeps_float32_weights(cfg, tmp_path):
    nets, fits = [], []
    for precision in ("fp32", "bf16"):
        net = build_actor_critic(NetworkConfig(node_heads=4, node_layers=2), cfg, seed=0)
        env = MarineNavVectorEnv(cfg, 4, seed=5)
        dc = DistillConfig(**{**TINY.__dict__, "fit_checkpoint_steps": 10, "fit_precision": precision})
        d = Distiller(net, env, cfg, dc, seed=0)
        d.collect(240, oracle_drives=True)
        first = d.fit(1)["loss"]
        fits.append((first, d.fit(40)["loss"]))
        nets.append(net)
    (first32, last32), (first16, last16) = fits
    # the same weights and batches: the first losses agree to bfloat16's precision
    assert first16 == pytest.approx(first32, rel=0.05)
    assert last16 < 0.8 * first16 and last16 == pytest.approx(last32, rel=0.25)
    assert all(p.dtype == torch.float32 for p in nets[1].parameters())
    # the options: checked, saved with the run, and a resumed run's rounds to come may change them
    with pytest.raises(ConfigError, match="fit_precision='fp16' is invalid: allowed fp32, bf16"):
        DistillConfig(fit_precision="fp16").validate()
    assert DistillConfig.from_dict({}).fit_precision == "fp32"  # runs written before the option
    from marineformer.cli import main

    out = tmp_path / "run"
    small = ["--num-envs", "2", "--first-labels", "80", "--round-labels", "40", "--grad-steps", "2"]
    assert main(["distill", "--test-set", "test-2", "--rounds", "1", *small, "--out", str(out)]) == 0
    first = json.loads((out / "checkpoints" / "round-0000" / "config.json").read_text())
    assert first["distill"]["fit_precision"] == "fp32"
    assert main(["distill", "--resume", str(out), "--rounds", "2", "--fit-precision", "bf16"]) == 0
    conf = json.loads((out / "checkpoints" / "round-0001" / "config.json").read_text())
    assert conf["distill"]["fit_precision"] == "bf16" and conf["round"] == 2


def test_a_bf16_fit_warns_on_a_cpu_without_bf16_units(cfg, tmp_path, monkeypatch):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f\n\nflags\t\t: ignored amx_bf16\n")
    assert cpu_bf16_units(str(info)) == []  # the first CPU's flags count
    info.write_text("flags\t\t: avx2 avx512_bf16 amx_tile amx_bf16\n")
    assert cpu_bf16_units(str(info)) == ["avx512_bf16", "amx_bf16"]
    assert cpu_bf16_units(str(tmp_path / "none")) is None  # no /proc/cpuinfo: unknown, no warning
    net = build_actor_critic(NetworkConfig(), cfg, seed=0)
    dc = DistillConfig(**{**TINY.__dict__, "fit_precision": "bf16"})
    d = Distiller(net, MarineNavVectorEnv(cfg, 4, seed=5), cfg, dc, seed=0)
    d.collect(120, oracle_drives=True)
    monkeypatch.setattr(distill_algo, "cpu_bf16_units", lambda: [])
    with pytest.warns(RuntimeWarning, match="without BF16 units.*drop --fit-precision bf16"):
        d.fit(1)
    for units in (["amx_bf16"], None):
        monkeypatch.setattr(distill_algo, "cpu_bf16_units", lambda units=units: units)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            d.fit(1)
    d.cfg = dataclasses.replace(dc, fit_precision="fp32")
    monkeypatch.setattr(distill_algo, "cpu_bf16_units", lambda: [])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d.fit(1)  # float32 never warns


def _resumed_with(tmp_path, *opts: str, round_labels: int) -> dict:
    """A one-round CLI run resumed for a second round with ``opts``: that round's checkpoint config."""
    from marineformer.cli import main

    out = tmp_path / "run"
    small = [
        "--num-envs",
        "2",
        "--first-labels",
        "80",
        "--round-labels",
        str(round_labels),
        "--grad-steps",
        "2",
    ]
    assert main(["distill", "--test-set", "test-2", "--rounds", "1", *small, "--out", str(out)]) == 0
    assert main(["distill", "--resume", str(out), "--rounds", "2", *opts]) == 0
    return json.loads((out / "checkpoints" / "round-0001" / "config.json").read_text())


def test_mirror_prob_mirrors_whole_windows_of_a_fit_and_leaves_runs_without_it_unchanged(cfg, tmp_path):
    from marineformer.spaces import mirror

    env = MarineNavVectorEnv(cfg, 4, seed=5)
    d = Distiller(build_actor_critic(NetworkConfig(), cfg, seed=0), env, cfg, TINY, seed=0)
    d.collect(240, oracle_drives=True)
    plain = d._batch(np.random.default_rng(3))
    # off: the batch is the stored windows, drawn as before the option existed
    idx, _, _ = sample_windows(d.data.starts[: d.data.size], d.policy.backbone.context_len, 8, 8,
                               np.random.default_rng(3))  # fmt: skip
    np.testing.assert_array_equal(plain[2].numpy(), d.data.labels[idx])
    lo, hi = cfg.flow.attack_angle_range
    for p in (1.0, 0.5):
        d.cfg = DistillConfig(**{**TINY.__dict__, "mirror_prob": p})
        obs, starts, y, mask = d._batch(np.random.default_rng(3))
        np.testing.assert_array_equal(starts.numpy(), plain[1].numpy())
        np.testing.assert_array_equal(mask.numpy(), plain[3].numpy())
        flip = np.random.default_rng(3)
        n_first = max(1, d.data.size - d.policy.backbone.context_len - 8)
        flip.integers(0, n_first, 8)  # the windows' draw, then which windows flip
        flipped = flip.random(8) < p
        assert flipped.any() and (p == 1.0 or not flipped.all())
        want, want_y = mirror({k: v.numpy() for k, v in plain[0].items()}, plain[2].numpy(), 0.5 * (lo + hi))
        for k in obs:  # each window wholly mirrored, or wholly as stored
            np.testing.assert_allclose(obs[k].numpy()[:, flipped], want[k][:, flipped], atol=1e-6)
            np.testing.assert_array_equal(obs[k].numpy()[:, ~flipped], plain[0][k].numpy()[:, ~flipped])
        np.testing.assert_array_equal(y.numpy()[:, flipped], want_y[:, flipped])
        np.testing.assert_array_equal(y.numpy()[:, ~flipped], plain[2].numpy()[:, ~flipped])
    with pytest.raises(ConfigError, match="mirror_prob=1.5 is invalid: allowed 0 .. 1"):
        DistillConfig(mirror_prob=1.5).validate()
    assert DistillConfig.from_dict({}).mirror_prob == 0.0  # runs written before the option
    conf = _resumed_with(tmp_path, "--mirror-prob", "0.5", round_labels=40)
    assert conf["distill"]["mirror_prob"] == 0.5 and conf["round"] == 2


def test_newest_share_draws_that_share_of_windows_from_the_newest_round_and_is_kept_by_a_resume(
    cfg, tmp_path
):
    env = MarineNavVectorEnv(cfg, 4, seed=5)
    d = Distiller(build_actor_critic(NetworkConfig(), cfg, seed=0), env, cfg, TINY, seed=0)
    d.collect(240, oracle_drives=True)
    d.newest_from = d.data.size
    d.collect(120, oracle_drives=False)  # the "newest round"
    ctx = d.policy.backbone.context_len
    plain = d._batch(np.random.default_rng(4))
    for share, n_new in ((1.0, 8), (0.5, 4), (0.3, 2)):
        d.cfg = DistillConfig(**{**TINY.__dict__, "newest_share": share})
        obs, starts, y, mask = d._batch(np.random.default_rng(4))
        first = obs["ego"][0].numpy()  # each window's first step, found back in the data
        rows = [int(np.flatnonzero((d.data.obs["ego"][: d.data.size] == f).all(1))[0]) for f in first]
        assert sum(r >= d.newest_from for r in rows[8 - n_new :]) == n_new  # the last n_new: the newest round
        assert y.shape == plain[2].shape and mask.shape == plain[3].shape and bool(starts[0].all())
        if share < 1.0:  # the other windows as drawn from all the data
            idx, _, _ = sample_windows(
                d.data.starts[: d.data.size], ctx, 8, 8 - n_new, np.random.default_rng(4)
            )
            np.testing.assert_array_equal(y.numpy()[:, : 8 - n_new], d.data.labels[idx])
    d.newest_from = d.data.size - ctx  # a newest round shorter than one window: all windows from all data
    np.testing.assert_array_equal(d._batch(np.random.default_rng(4))[2].numpy(), plain[2].numpy())
    with pytest.raises(ConfigError, match="newest_share=-0.1 is invalid: allowed 0 .. 1"):
        DistillConfig(newest_share=-0.1).validate()
    assert DistillConfig.from_dict({}).newest_share == 0.0  # runs written before the option
    conf = _resumed_with(tmp_path, "--newest-share", "0.5", round_labels=60)
    assert conf["distill"]["newest_share"] == 0.5 and conf["round"] == 2


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler (a shell may have started the tests with SIGINT ignored)."""
    import signal

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_ctrl_c_during_a_collection_exits_130_with_one_line_and_the_run_resumes(tmp_path):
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
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a terminal starts it
    )
    try:
        t0 = time.monotonic()
        while not (run / "latest.json").is_file():  # the first checkpoint: round 0's end
            assert proc.poll() is None and time.monotonic() - t0 < 300, "no checkpoint appeared"
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert "round 1: labelled steps (the student drives)" in err  # the bar of the collection
    assert err.splitlines()[-1] == (
        "marineformer distill: interrupted in round 1's collection, which cannot be saved midway (its labels "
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
    with pytest.raises(KeyboardInterrupt) as stopped:
        distill(run, cfg=run_cfg, seed=2, progress=False)
    assert isinstance(stopped.value, Stopped)
    ckpt = run / "checkpoints" / "round-0001-step-0000005"  # between two checkpoints every 3 steps
    assert stopped.value.detail == f"in round 1's fit at step 5 of 7; saved {ckpt}"
    assert (
        json.loads((run / "latest.json").read_text())["checkpoint"] == "checkpoints/round-0001-step-0000005"
    )
    assert json.loads((ckpt / "config.json").read_text())["fit_progress"]["loss_steps"] == 5
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back
    monkeypatch.undo()
    same_as_whole(distill(run, resume=True, progress=False))

    # inside round 0's collection, before any checkpoint: the run's start is saved
    ctrl_c_after(10, MarineNavVectorEnv, "step")
    run = tmp_path / "collect"
    with pytest.raises(KeyboardInterrupt) as stopped:
        distill(run, cfg=run_cfg, seed=2, progress=False)
    assert stopped.value.detail == (
        "in round 0's collection, which cannot be saved midway (its labels so far are dropped and the "
        f"resumed run collects them anew); saved {run / 'checkpoints' / 'start'}"
    )
    conf = json.loads((run / "checkpoints" / "start" / "config.json").read_text())
    assert (conf["round"], conf["labels"], conf["env_steps"], conf["episodes_started"]) == (0, 0, 0, 0)
    monkeypatch.undo()
    same_as_whole(distill(run, resume=True, progress=False))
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
