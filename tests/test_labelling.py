"""DAgger's chunked collection: the same labels in-process and on Ray workers, the MPC as teacher,
and a run killed with SIGKILL (in a collection, in a fit) that resumes and ends as one piece."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_distill import TINY

from marineformer.algos.distill import DistillConfig, teacher_configs
from marineformer.algos.labelling import ChunkSpec, MPCTeacher, run_chunk
from marineformer.baselines.mpc import MPCParams, MPCPolicy
from marineformer.baselines.oracle import OracleConfig
from marineformer.config import env_config_for
from marineformer.errors import ConfigError
from marineformer.nn.config import NetworkConfig
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.train.distill import distill, load_chunks

REPO = Path(__file__).resolve().parents[1]
CHUNKED = dataclasses.replace(  # the distillation tests' tiny run, collected in chunks of 2 episodes
    TINY,
    oracle=OracleConfig(horizon=30, n_noisy=4, per_step_seeds=True),
    chunk_episodes=2,
    fit_checkpoint_steps=2,
)


def _same_run(a, b) -> None:
    n = a.data.size
    assert n == b.data.size and n > 0
    np.testing.assert_array_equal(a.data.labels[:n], b.data.labels[:n])
    np.testing.assert_array_equal(a.data.starts[:n], b.data.starts[:n])
    for k in a.data.obs:
        np.testing.assert_array_equal(a.data.obs[k][:n], b.data.obs[k][:n])
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa), "the students differ"


@pytest.mark.slow
def test_two_ray_label_workers_give_the_labels_and_student_of_one_in_process(tmp_path):
    """Slow since issue 54 (36 s, most of it starting Ray and its workers): the default tier keeps what
    makes the labels the same on any worker count, a chunk that is a function of its numbers only
    (below), and a sweep on Ray (tests/test_sweep.py)."""
    one = distill(tmp_path / "one", cfg=CHUNKED, seed=1, progress=False)
    two = distill(tmp_path / "two", cfg=dataclasses.replace(CHUNKED, label_workers=2), seed=1, progress=False)
    _same_run(one, two)
    # a round is whole chunks of whole episodes, at least its count
    assert one.history[0]["labels"] >= 240 and one.history[1]["labels"] >= 120
    assert int(one.data.starts[: one.data.size].sum()) % 2 == 0  # 2 episodes per chunk
    # the chunks are folded into the round's file once it is saved
    assert sorted(p.name for p in (tmp_path / "one" / "data").iterdir()) == [
        "round-0000.npz",
        "round-0001.npz",
    ]


def test_a_chunk_is_a_function_of_its_numbers_only():
    env = env_config_for("test-2")
    spec = ChunkSpec(round=1, chunk=3, episodes=3, teacher_drives=False)
    net = NetworkConfig()
    from marineformer.nn.marineformer import build_actor_critic

    state = build_actor_critic(net, env, seed=4).state_dict()
    cfg = dataclasses.replace(CHUNKED, num_envs=2)
    a = run_chunk(env, cfg, net, state, 7, spec)
    torch.set_num_threads(2)  # the caller's thread count does not reach the chunk
    b = run_chunk(env, cfg, net, state, 7, spec)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert sum(a.outcomes.values()) == 3 and int(a.starts.sum()) == 3 and a.starts[0]
    c = run_chunk(env, cfg, net, state, 7, dataclasses.replace(spec, chunk=4))
    assert not np.array_equal(a.obs["ego"][:1], c.obs["ego"][:1])  # another chunk, other scenes


def test_the_mpc_teacher_labels_what_the_deployed_mpc_does_and_runs_rounds(tmp_path):
    env = env_config_for("val-2")
    params = MPCParams(horizon=30, n_noisy=4)
    venv = MarineNavVectorEnv(env, 2, seed=5)
    obs, _ = venv.reset(seed=5)
    teacher, mpc = MPCTeacher(env, 2, params), MPCPolicy(env, 2, params)
    for i in range(2):
        teacher.start(i)
    live = np.ones(2, np.bool_)
    for _ in range(30):  # the teacher driving is the MPC driving, step for step
        label = teacher.act(live, obs)
        np.testing.assert_allclose(label, mpc.act(obs), atol=1e-6)
        teacher.applied(label, live)
        teacher.step_done()
        obs, *_ = venv.step(label.astype(np.float32))
    run = distill(tmp_path / "mpc", cfg=dataclasses.replace(CHUNKED, mpc=params), seed=0, progress=False)
    assert run.round == 2 and run.cfg.teacher == "mpc"
    conf = json.loads((tmp_path / "mpc" / "checkpoints" / "round-0001" / "config.json").read_text())
    assert conf["distill"]["mpc"]["horizon"] == 30 and DistillConfig.from_dict(conf["distill"]).mpc == params
    oracle, got = teacher_configs({"teacher": "mpc", "n_noisy": 64, "horizon": 80})
    assert got == MPCParams(n_noisy=64, horizon=80)
    with pytest.raises(ConfigError, match="oracle.shield_margin"):
        teacher_configs({"teacher": "mpc", "shield_margin": 0.3})
    with pytest.raises(ConfigError, match=r"\[oracle\] has unknown keys \[.bogus.\]"):
        teacher_configs({"teacher": "mpc", "bogus": 1})


def test_bad_label_settings_are_refused_naming_the_field():
    with pytest.raises(ConfigError, match=r"distill.label_workers=0 is invalid"):
        DistillConfig(label_workers=0).validate()
    with pytest.raises(ConfigError, match="needs distill.chunk_episodes > 0"):
        DistillConfig(label_workers=2).validate()
    with pytest.raises(ConfigError, match="distill.chunk_episodes=-1"):
        DistillConfig(chunk_episodes=-1).validate()


TINY_RECIPE = (  # a chunked recipe of two short rounds
    "[run]\nseed = 3\nthreads = 1\ncheckpoint_minutes = 0.002\n"
    "[distill]\nnum_envs = 4\nfirst_round_labels = 2000\nround_labels = 300\nrounds = 2\n"
    "round_grad_steps = [40, 200]\nbatch = 8\nwindow = 8\nchunk_episodes = 2\nfit_checkpoint_steps = 1000\n"
    '[oracle]\nteacher = "sensor"\nhorizon = 30\nn_noisy = 4\nper_step_seeds = true\n'
)


def _cli(run: Path, *args: str) -> subprocess.Popen:
    recipe = run.parent / "tiny.toml"
    recipe.write_text(TINY_RECIPE)
    cmd = [sys.executable, "-m", "marineformer", "distill", "--no-progress", *args]
    if "--resume" not in args:
        cmd += ["--config", str(recipe), "--out", str(run)]
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )


def _kill_when(run: Path, ready, timeout: float = 240.0) -> None:
    proc = _cli(run)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and not ready():
        time.sleep(0.02)
    assert proc.poll() is None, f"the run ended before it could be killed:\n{proc.communicate()[0]}"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _resume(run: Path) -> None:
    proc = _cli(run, "--resume", str(run))
    out, _ = proc.communicate(timeout=400)
    assert proc.returncode == 0, out


def _weights(run: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    rel = json.loads((run / "latest.json").read_text())["checkpoint"]
    return load_file(str(run / rel / "model.safetensors"))


@pytest.mark.slow
def test_a_recipe_killed_with_sigkill_in_a_collection_and_in_a_fit_resumes_to_the_same_student(tmp_path):
    """Four runs of the CLI (one whole, one killed twice and resumed). Slow since issue 54 (40 s): the
    default tier keeps a run killed inside a fit (tests/test_distill.py) and a chunked collection
    stopped and resumed (test_distill's Ctrl-C tests)."""
    whole = tmp_path / "whole"
    proc = _cli(whole)
    out, _ = proc.communicate(timeout=400)
    assert proc.returncode == 0, out
    # killed with round 0's collection under way (two chunks saved), then inside round 1's fit on the
    # wall-clock cadence (checkpoint_minutes: every 0.12 s here), resumed after each
    killed = tmp_path / "killed"
    _kill_when(killed, lambda: len(load_chunks(killed, 0, 2)) >= 2)
    assert not (killed / "data" / "round-0000.npz").exists()
    proc = _cli(killed, "--resume", str(killed))
    deadline = time.monotonic() + 300

    def inside() -> bool:  # latest.json names a checkpoint inside round 1's fit (its directory alone
        try:  # can be there a moment before latest.json names it)
            return json.loads((killed / "latest.json").read_text())["checkpoint"].startswith(
                "checkpoints/round-0001-step-"
            )
        except (OSError, ValueError, KeyError):
            return False

    while time.monotonic() < deadline and proc.poll() is None and not inside():
        time.sleep(0.01)
    assert proc.poll() is None, proc.communicate()[0]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    conf = json.loads(
        (killed / json.loads((killed / "latest.json").read_text())["checkpoint"] / "config.json").read_text()
    )
    assert conf["round"] == 1 and 0 < conf["fit_progress"]["step"] < 200
    _resume(killed)
    hist = {
        run: json.loads((run / "checkpoints" / "round-0001" / "config.json").read_text())["history"]
        for run in (whole, killed)
    }
    # round 0's two chunks of the first piece: their worker seconds are recorded beside collect_s
    assert hist[killed][0]["resumed_chunks_s"] > 0 and hist[whole][0]["resumed_chunks_s"] == 0
    a, b = _weights(whole), _weights(killed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    for r in (0, 1):
        with (
            np.load(whole / "data" / f"round-{r:04d}.npz") as x,
            np.load(killed / "data" / f"round-{r:04d}.npz") as y,
        ):
            np.testing.assert_array_equal(x["labels"], y["labels"])


def test_a_collision_restarts_its_episode_from_the_state_k_steps_before_with_the_student_driving():
    """ReTRy (distill.restart_steps = k): a student's collision after T > k steps restarts its scene,
    the first T - k actions replayed unlabelled; the restart's first labelled step is the state the
    episode was in k steps before its collision (the world replays exactly), and only its steps from
    there are stored. Without restarts the chunk is the one it always was."""
    from marineformer.nn.marineformer import build_actor_critic

    cfg = env_config_for("test-2")
    net_cfg = NetworkConfig(d_model=16, node_hidden=8)
    state = build_actor_critic(net_cfg, cfg, seed=3).state_dict()  # an untrained student: it collides
    base = DistillConfig(num_envs=4, chunk_episodes=6, oracle=OracleConfig(horizon=20, n_noisy=4))
    spec = ChunkSpec(1, 0, 6, teacher_drives=False)
    plain = run_chunk(cfg, base, net_cfg, state, 5, spec)
    k = 6
    re = run_chunk(cfg, dataclasses.replace(base, restart_steps=k), net_cfg, state, 5, spec)
    assert plain.outcomes["collision"] > 0
    # the original episodes are the plain chunk's, labels and all
    orig = [(r, n) for r, n in zip(re.episode_rows, _lengths(re.starts), strict=True) if r[1] == 0]
    assert sorted(r[0] for r, _ in orig) == list(range(6))
    assert {k2: re.outcomes[k2] for k2 in ("success", "collision", "timeout")} == plain.outcomes
    rows = re.episode_rows
    starts = np.flatnonzero(re.starts)
    lengths = _lengths(re.starts)
    restarts = [i for i, r in enumerate(rows) if r[1] == 1]
    assert len(restarts) == re.outcomes["restarts"] > 0
    for i in restarts:
        j, _, first = rows[i]
        o = next(q for q, r in enumerate(rows) if r[0] == j and r[1] == 0)  # its original episode
        assert first == lengths[o] - k  # replayed up to k steps before the collision
        a, b = starts[o] + first, starts[i]
        for key in re.obs:  # the restart starts from the state the original was in then
            np.testing.assert_array_equal(re.obs[key][b], re.obs[key][a])
    assert re.size > plain.size


def test_a_restart_counts_as_a_restart_and_its_original_as_the_plain_chunks_episode():
    """The outcomes of a chunk with restarts: success / collision / timeout are its original episodes'
    (those of the chunk without restarts), ``restarts`` / ``restart_successes`` the restarts' own.
    A trained student (the shipped default) restarted 16 steps before its collisions gets some of them
    home, so a restart's outcome counted as its original's (the slot's next episode is loaded inside
    env.step) shows in the counts."""
    from safetensors.torch import load_file

    cfg = env_config_for("test-2")
    model = REPO / "models" / "mf-dagger-long"
    net_cfg = NetworkConfig.from_dict(json.loads((model / "config.json").read_text())["network"])
    state = load_file(str(model / "model.safetensors"))
    base = DistillConfig(num_envs=8, chunk_episodes=16, oracle=OracleConfig(horizon=20, n_noisy=4))
    spec = ChunkSpec(1, 0, 16, teacher_drives=False)
    plain = run_chunk(cfg, base, net_cfg, state, 5, spec)
    k = 16
    re = run_chunk(cfg, dataclasses.replace(base, restart_steps=k), net_cfg, state, 5, spec)
    assert {o: re.outcomes[o] for o in ("success", "collision", "timeout")} == plain.outcomes
    lengths = _lengths(plain.starts)
    assert plain.outcomes["collision"] > 0
    restarted = sum(1 for r in re.episode_rows if r[1] == 1)  # one restart per collision after > k steps
    assert re.outcomes["restarts"] == restarted > 0
    assert restarted <= plain.outcomes["collision"] and max(lengths) > k
    assert 0 <= re.outcomes["restart_successes"] <= restarted


def _lengths(starts: np.ndarray) -> list[int]:
    idx = np.flatnonzero(starts)
    return list(np.diff(np.append(idx, len(starts))))


def test_steps_where_the_student_agrees_with_the_teacher_are_stored_without_a_label_and_fit_as_context():
    """CritiQ (distill.agree_threshold): a student step within the threshold of the teacher's label is
    stored with a NaN label; the fit leaves it out of the loss (its observation stays context)."""
    from marineformer.algos.distill import Distiller
    from marineformer.nn.marineformer import build_actor_critic

    cfg = env_config_for("test-2")
    net_cfg = NetworkConfig(d_model=16, node_hidden=8)
    state = build_actor_critic(net_cfg, cfg, seed=3).state_dict()
    base = DistillConfig(num_envs=2, chunk_episodes=2, oracle=OracleConfig(horizon=20, n_noisy=4))
    spec = ChunkSpec(1, 0, 2, teacher_drives=False)
    plain = run_chunk(cfg, base, net_cfg, state, 5, spec)
    assert np.isfinite(plain.labels).all()
    every = run_chunk(cfg, dataclasses.replace(base, agree_threshold=2.0), net_cfg, state, 5, spec)
    assert np.isnan(every.labels).all() and every.size == plain.size  # every action lies within 2
    some = run_chunk(cfg, dataclasses.replace(base, agree_threshold=1.0), net_cfg, state, 5, spec)
    gone = np.isnan(some.labels).any(-1)
    assert gone.any() and not gone.all() and some.size == plain.size
    np.testing.assert_array_equal(some.labels[~gone], plain.labels[~gone])  # the others: the same labels
    taught = run_chunk(cfg, dataclasses.replace(base, agree_threshold=2.0), net_cfg, None, 5,
                       ChunkSpec(0, 0, 2, teacher_drives=True))  # fmt: skip
    assert np.isfinite(taught.labels).all()  # the teacher's own episodes: every step labelled
    d = Distiller(build_actor_critic(net_cfg, cfg, seed=0), MarineNavVectorEnv(cfg, 2, seed=1), cfg,
                  dataclasses.replace(base, agree_threshold=0.5, batch=4, window=4), seed=0)  # fmt: skip
    d.data.add_block(some.obs, some.starts, some.labels)
    _, _, y, mask = d._batch()
    assert torch.isfinite(y).all() and mask.any()
    assert np.isfinite(d.fit(3)["loss"])
    with pytest.raises(ConfigError, match="agree_threshold"):
        DistillConfig(agree_threshold=0.2).validate()  # needs chunks


@pytest.mark.slow  # issue 54: 13-19 s (two rounds of a run); the restarts' own tests stay in the default tier
def test_a_run_branched_after_round_0_takes_restarts_for_its_later_rounds_but_not_midway(tmp_path, monkeypatch):
    """``--resume DIR --restart-steps K`` (or ``--agree-threshold``): the rounds still to do collect
    with the new setting, so a copy of a run's round 0 branched that way is the run made with it
    from the start (round 0's teacher drives: no restarts there); a resume inside a collection with
    chunks saved refuses a change, one line that says what to do."""
    import shutil

    import marineformer.train.distill as train_distill

    # the untrained tiny student collides: restarts change round 1
    cfg = dataclasses.replace(CHUNKED, round_labels=400)
    whole = distill(tmp_path / "whole", cfg=dataclasses.replace(cfg, restart_steps=4), seed=2, progress=False)
    plain = distill(tmp_path / "plain", cfg=cfg, seed=2, progress=False)
    assert whole.data.size != plain.data.size
    first = distill(tmp_path / "first", cfg=dataclasses.replace(cfg, rounds=1), seed=2, progress=False)
    assert first.round == 1
    from marineformer.cli import main

    assert main(["distill", "--resume", str(tmp_path / "first"), "--rounds", "2", "--restart-steps", "4",
                 "--no-progress"]) == 0  # fmt: skip
    with (
        np.load(tmp_path / "whole" / "data" / "round-0001.npz") as x,
        np.load(tmp_path / "first" / "data" / "round-0001.npz") as y,
    ):
        assert x.files == y.files and all(np.array_equal(x[k], y[k], equal_nan=True) for k in x.files)
    a, b = _weights(tmp_path / "whole"), _weights(tmp_path / "first")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    conf = json.loads((tmp_path / "first" / "checkpoints" / "round-0001" / "config.json").read_text())
    assert conf["distill"]["restart_steps"] == 4
    # scripts/restart_check.py reruns round 1's first chunk with the student that drove it
    script = [sys.executable, str(REPO / "scripts" / "restart_check.py"), "--run", str(tmp_path / "first")]
    out = subprocess.run([*script, "--round", "1", "--chunks", "1"], capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    assert got["restart_steps"] == 4 and got["originals_unchanged"] and got["episodes"] == 2
    assert got["with_restarts"]["restarts"] <= got["plain"]["collision"]
    assert got["labels"]["with_restarts"] >= got["labels"]["plain"] > 0
    bad = subprocess.run([*script, "--round", "0", "--chunks", "1"], capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.strip().count("\n") == 0 and "give a round >= 1" in bad.stderr

    # stopped inside round 1's collection with one chunk saved (made with the piece's restart_steps,
    # which its record names: the checkpoint before has 0): a change is refused, nothing lost
    shutil.copytree(tmp_path / "first", tmp_path / "mid", ignore=shutil.ignore_patterns("round-0001*"))
    (tmp_path / "mid" / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/round-0000"}))
    saved = train_distill.save_chunk

    class Killed(Exception):
        pass

    def save_then_die(run_dir, res, settings):
        saved(run_dir, res, settings)
        raise Killed

    monkeypatch.setattr(train_distill, "save_chunk", save_then_die)
    with pytest.raises(Killed):
        distill(tmp_path / "mid", resume=tmp_path / "mid", overrides={"rounds": 2, "restart_steps": 4},
                progress=False)  # fmt: skip
    monkeypatch.setattr(train_distill, "save_chunk", saved)
    assert len(load_chunks(tmp_path / "mid", 1, 2)) == 1
    with pytest.raises(ConfigError, match=r"inside round 1's collection \(1 chunks saved\); restart_steps 4 -> 0"):
        distill(tmp_path / "mid", resume=tmp_path / "mid", overrides={"rounds": 2}, progress=False)
    assert len(load_chunks(tmp_path / "mid", 1, 2)) == 1
    again = distill(tmp_path / "mid", resume=tmp_path / "mid", overrides={"rounds": 2, "restart_steps": 4},
                    progress=False)  # fmt: skip
    _same_run(whole, again)


def test_a_run_stopped_at_once_in_a_chunked_collection_says_which_chunks_it_kept(tmp_path, monkeypatch, capsys):
    """A second Ctrl-C (or one before the run installed its handler) stops at once; the line names the
    finished chunks of the collection, kept on disk, that the resumed run does not collect again."""
    import marineformer.train.distill as train_distill
    from marineformer.cli import main

    run = tmp_path / "run"
    (tmp_path / "tiny.toml").write_text(TINY_RECIPE)
    saved = train_distill.save_chunk

    def save_then_interrupt(run_dir, res, settings):
        saved(run_dir, res, settings)
        if res.spec.chunk == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_distill, "save_chunk", save_then_interrupt)
    code = main(["distill", "--config", str(tmp_path / "tiny.toml"), "--out", str(run), "--no-progress"])
    assert code == 130
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == (
        f"marineformer distill: interrupted: at once: the work since {run}/checkpoints/start was not saved, "
        "except the 3 finished chunks of round 0's collection (kept: not collected again); continue with "
        f"marineformer distill --resume {run}"
    )
    assert len(load_chunks(run, 0, 2)) == 3
