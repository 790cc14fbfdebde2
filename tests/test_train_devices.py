"""``marineformer train --device / --compile / --checkpoint-minutes`` (the ``[run]`` keys device, compile
and checkpoint_minutes) for PPO and the off-policy algorithms: the CPU device changes nothing (bit for
bit), CUDA where torch sees none and an unknown device are one line naming run.device before any work,
compile must be a bool, wall-clock checkpoints come between the step cadence's (and change nothing) and
a run resumes from them, and a compiled run trains."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import load_file

from marineformer.cli import main
from marineformer.train import ppo as training

torch.set_num_threads(1)

CUDA = torch.cuda.is_available()

# a tiny MarineFormer PPO run: 2 envs x 16 steps a rollout (32 env steps an update), one epoch
PPO = [
    "train", "--arch", "marineformer", "--num-envs", "2", "--rollout-steps", "16", "--n-epochs", "1",
    "--d-model", "16", "--node-hidden", "8", "--threads", "1", "--no-progress",
]  # fmt: skip

# a tiny DQN run of Lin et al.'s network: 2 envs x 8 steps a phase (16 env steps), updates from step 64
DQN = """
[run]
algo = "dqn"
steps = {steps}
num_envs = 2
checkpoint_every = {every}
threads = 1
{extra}
[offpolicy]
learning_starts = 64
batch = 2
segment = 4
rollout_steps = 8
[network]
arch = "lin"
"""


# a tiny SAC run of a small MarineFormer: a demonstration, 2 critic pre-training steps, and (after the
# first episode ends, within 440 steps) RL updates
SAC = """
[run]
algo = "sac"
steps = {steps}
num_envs = 2
checkpoint_every = 1000000
threads = 1
[offpolicy]
demo_episodes = 1
critic_pretrain_steps = 2
learning_starts = 0
batch = 2
segment = 4
rollout_steps = 8
[network]
d_model = 16
node_hidden = 8
"""


def sac_recipe(tmp_path: Path, steps: int = 912) -> Path:
    path = tmp_path / f"sac-{steps}.toml"
    path.write_text(SAC.format(steps=steps))
    return path


def dqn_recipe(tmp_path: Path, steps: int = 128, every: int = 1_000_000, extra: str = "") -> Path:
    path = tmp_path / f"dqn-{steps}-{every}-{abs(hash(extra))}.toml"
    path.write_text(DQN.format(steps=steps, every=every, extra=extra))
    return path


def latest(run: Path) -> Path:
    return run / json.loads((run / "latest.json").read_text())["checkpoint"]


def config(run: Path) -> dict[str, Any]:
    return json.loads((latest(run) / "config.json").read_text())


def assert_same_checkpoint(a: Path, b: Path) -> None:
    """Every tensor of the two runs' latest checkpoints equal bit for bit (and the same JSON state)."""
    ca, cb = latest(a), latest(b)
    assert ca.name == cb.name
    files = sorted(p.name for p in ca.glob("*.safetensors"))
    assert files and files == sorted(p.name for p in cb.glob("*.safetensors"))
    for name in files:
        ta, tb = load_file(str(ca / name)), load_file(str(cb / name))
        assert ta.keys() == tb.keys(), name
        for k in ta:
            assert ta[k].dtype == tb[k].dtype and torch.equal(ta[k], tb[k]), f"{name}: {k}"
    assert json.loads((ca / "train_state.json").read_text()) == json.loads(
        (cb / "train_state.json").read_text()
    )


def refused(capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    """The command ends with exit code 2 and one line on stderr holding ``message``."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


# ----------------------------------------------------------------------------- the device


def test_cpu_and_auto_train_and_cpu_is_the_default_bit_for_bit_ppo(tmp_path: Path) -> None:
    runs = {d: tmp_path / d for d in ("default", "cpu", "auto")}
    for device, out in runs.items():
        extra = [] if device == "default" else ["--device", device]
        assert main([*PPO, "--steps", "64", *extra, "--out", str(out)]) == 0
    assert config(runs["default"])["n_updates"] == 2
    assert_same_checkpoint(runs["default"], runs["cpu"])
    assert config(runs["cpu"])["device"] == "cpu" and config(runs["cpu"])["compile"] is False
    assert config(runs["auto"])["device"] == ("cuda" if CUDA else "cpu")
    if not CUDA:  # auto is the CPU here
        assert_same_checkpoint(runs["default"], runs["auto"])


def test_cpu_and_auto_train_and_cpu_is_the_default_bit_for_bit_offpolicy(tmp_path: Path) -> None:
    recipe = sac_recipe(tmp_path)
    runs = {d: tmp_path / d for d in ("default", "cpu", "auto")}
    for device, out in runs.items():
        extra = [] if device == "default" else ["--device", device]
        assert main(["train", "--config", str(recipe), *extra, "--no-progress", "--out", str(out)]) == 0
    assert config(runs["default"])["n_updates"] > 0  # the comparison covers gradient steps
    assert_same_checkpoint(runs["default"], runs["cpu"])
    cfg = config(runs["auto"])
    assert cfg["device"] == ("cuda" if CUDA else "cpu") and cfg["recipe"]["run"]["device"] == "auto"
    if not CUDA:
        assert_same_checkpoint(runs["default"], runs["auto"])


@pytest.mark.skipif(CUDA, reason="torch sees a CUDA device here: --device cuda trains (the test below)")
def test_cuda_without_a_gpu_is_one_line_naming_run_device(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    refused(capsys, [*PPO, "--steps", "64", "--device", "cuda", "--out", str(out)], "run.device='cuda'")
    recipe = dqn_recipe(tmp_path)
    refused(capsys, ["train", "--config", str(recipe), "--device", "cuda", "--out", str(out)], "run.device")
    refused(
        capsys, ["train", "--config", str(recipe), "--set", "run.device=cuda:0", "--out", str(out)], "CUDA"
    )
    assert not out.exists()  # refused before any work


@pytest.mark.cuda
@pytest.mark.skipif(not CUDA, reason="needs a CUDA device (torch sees none here)")
def test_cuda_trains_and_its_checkpoint_resumes_on_the_cpu(tmp_path: Path) -> None:
    out = tmp_path / "ppo"
    assert main([*PPO, "--steps", "64", "--device", "cuda", "--out", str(out)]) == 0
    assert config(out)["device"] == "cuda" and config(out)["n_updates"] == 2
    assert main(["train", "--resume", str(out), "--steps", "96", "--device", "cpu", "--no-progress"]) == 0
    assert config(out)["num_timesteps"] == 96 and config(out)["device"] == "cpu"
    sac = tmp_path / "sac"
    recipe = sac_recipe(tmp_path)
    assert (
        main(["train", "--config", str(recipe), "--device", "cuda", "--no-progress", "--out", str(sac)]) == 0
    )
    assert config(sac)["device"] == "cuda" and config(sac)["n_updates"] > 0
    assert main(["train", "--resume", str(sac), "--steps", "960", "--device", "cpu", "--no-progress"]) == 0
    assert config(sac)["num_timesteps"] == 960 and config(sac)["device"] == "cpu"


def test_unknown_device_and_bad_run_settings_are_one_line_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    dqn = ["train", "--config", str(dqn_recipe(tmp_path))]
    refused(
        capsys, [*PPO, "--steps", "64", "--device", "tpu", "--out", str(out)], "run.device='tpu' is unknown"
    )
    refused(capsys, [*dqn, "--device", "tpu", "--out", str(out)], "run.device='tpu' is unknown")
    # compile is a bool: in a recipe, with --set, for PPO and the off-policy runs
    ppo_recipe = tmp_path / "ppo.toml"
    ppo_recipe.write_text('[run]\nalgo = "ppo"\nsteps = 64\ncompile = "yes"\n')
    refused(capsys, ["train", "--config", str(ppo_recipe), "--out", str(out)], "run.compile='yes'")
    bad = dqn_recipe(tmp_path, extra='compile = "yes"')
    refused(
        capsys,
        ["train", "--config", str(bad), "--out", str(out)],
        "run.compile='yes' should be true or false",
    )
    refused(capsys, [*PPO, "--steps", "64", "--set", "run.compile=yes", "--out", str(out)], "run.compile")
    refused(capsys, [*dqn, "--checkpoint-minutes", "-1", "--out", str(out)], "run.checkpoint_minutes=-1")
    refused(
        capsys, [*PPO, "--set", "run.checkpoint_minutes=true", "--out", str(out)], "run.checkpoint_minutes"
    )
    assert not out.exists()


# ----------------------------------------------------------------------------- wall-clock checkpoints


@pytest.fixture
def written(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The step of every checkpoint written (by any trainer) while the test runs."""
    from marineformer.policies import checkpoints

    steps: list[int] = []
    real = checkpoints.write_checkpoint

    def spy(run_dir: Path, step: int, *args: Any, **kwargs: Any) -> Path:
        steps.append(step)
        return real(run_dir, step, *args, **kwargs)

    monkeypatch.setattr(checkpoints, "write_checkpoint", spy)  # the off-policy trainer's lookup
    monkeypatch.setattr(training, "write_checkpoint", spy)  # PPO's name for it
    return steps


def test_ppo_wall_clock_checkpoints_come_between_the_step_cadence_and_resume(
    tmp_path: Path, written: list[int]
) -> None:
    clocked, plain = tmp_path / "clocked", tmp_path / "plain"
    args = [*PPO, "--steps", "128", "--checkpoint-every", "64"]
    # every update is due on a wall clock of 0.6 ms: the updates at 32 and 96 env steps checkpoint too
    assert main([*args, "--set", "run.checkpoint_minutes=0.00001", "--out", str(clocked)]) == 0
    assert written == [32, 64, 96, 128]
    written.clear()
    assert main([*args, "--out", str(plain)]) == 0  # the default 10 minutes never come
    assert written == [64, 128]
    assert_same_checkpoint(clocked, plain)  # a checkpoint changes nothing in the run
    # a run killed after the wall-clock checkpoint at 96 steps continues from it
    kept = sorted(p.name for p in (clocked / "checkpoints").iterdir())
    assert kept == ["step-000000000096", "step-000000000128"]
    (clocked / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/step-000000000096"}))
    written.clear()
    assert main(["train", "--resume", str(clocked), "--steps", "160", "--no-progress"]) == 0
    cfg = config(clocked)
    assert written == [160] and cfg["num_timesteps"] == 160 and cfg["n_updates"] == 5


def test_offpolicy_wall_clock_checkpoints_come_between_the_step_cadence_and_resume(
    tmp_path: Path, written: list[int]
) -> None:
    out = tmp_path / "run"
    recipe = dqn_recipe(tmp_path, steps=128, every=64, extra="checkpoint_minutes = 0.00001")
    assert main(["train", "--config", str(recipe), "--no-progress", "--out", str(out)]) == 0
    assert written == list(range(16, 129, 16))  # after every phase; the step cadence's at 64 and 128
    updates = config(out)["n_updates"]
    assert updates > 0
    written.clear()
    assert (
        main(["train", "--resume", str(out), "--steps", "160", "--checkpoint-minutes", "0", "--no-progress"])
        == 0
    )
    assert written == [160] and config(out)["num_timesteps"] == 160


# ----------------------------------------------------------------------------- compiled updates


@pytest.mark.slow
def test_a_compiled_ppo_run_trains(tmp_path: Path) -> None:
    """The minibatch forward and loss through torch.compile (the mlp network: a compile of a few
    seconds on an idle CPU, 13 s on the shared 2-core machine; the MarineFormer's takes about a minute,
    the slow test below). Slow since issue 54: the default tier runs no torch.compile; the refusals
    of a bad ``compile`` setting stay there."""
    out = tmp_path / "run"
    args = ["train", "--arch", "mlp", "--steps", "96", "--num-envs", "2", "--rollout-steps", "16"]
    assert (
        main([*args, "--n-epochs", "1", "--threads", "1", "--compile", "--no-progress", "--out", str(out)])
        == 0
    )
    cfg = config(out)
    assert cfg["compile"] is True and cfg["n_updates"] == 3
    weights = load_file(str(latest(out) / "model.safetensors"))
    assert all(torch.isfinite(v).all() for v in weights.values())


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "sac", "td3", "aciqn", "dqn", "iqn"])
def test_every_algorithm_trains_compiled(tmp_path: Path, algo: str) -> None:
    """PPO, SAC, TD3 and AC-IQN with a small MarineFormer, DQN and IQN with Lin et al.'s network: on 2
    CPU cores about a minute each with a cold inductor cache (SAC: over two), seconds with a warm one."""
    out = tmp_path / "run"
    if algo == "ppo":
        assert main([*PPO, "--steps", "64", "--compile", "--out", str(out)]) == 0
        assert config(out)["n_updates"] == 2
    else:
        recipe = tmp_path / "r.toml"
        lin = algo in ("dqn", "iqn")
        recipe.write_text(
            f'[run]\nalgo = "{algo}"\nsteps = {160 if lin else 960}\nnum_envs = 2\nthreads = 1\ncompile = true\n'
            "[offpolicy]\nlearning_starts = 64\nbatch = 2\nsegment = 4\nrollout_steps = 8\n"
            + ("" if lin else "demo_episodes = 2\ncritic_pretrain_steps = 2\n")
            + ('[network]\narch = "lin"\n' if lin else "[network]\nd_model = 16\nnode_hidden = 8\n")
        )
        assert main(["train", "--config", str(recipe), "--no-progress", "--out", str(out)]) == 0
        assert config(out)["n_updates"] > 0
    assert config(out)["compile"] is True


# ----------------------------------------------------------------------------- the run's pieces


def assert_pieces_chain(pieces: list[dict[str, Any]], steps: list[int]) -> None:
    """One piece per start and resume, going from ``steps[k]`` to ``steps[k + 1]`` env steps, each
    with its machine, device and wall clock (what the model card's table renders)."""
    assert [pc["from"] for pc in pieces] == [{"steps": s} for s in steps[:-1]]
    assert [pc["to"] for pc in pieces] == [{"steps": s} for s in steps[1:]]
    for pc in pieces:
        assert {"cpu", "cpu_capability", "cores", "torch"} <= pc["machine"].keys()
        assert pc["machine"]["torch"] == torch.__version__ and pc["device"] == "cpu"
        assert pc["wall_clock_s"] >= 0 and len(pc["started"]) == 20 and pc["started"].endswith("Z")


def test_a_stopped_and_resumed_ppo_run_records_two_chained_pieces(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main([*PPO, "--steps", "64", "--out", str(out)]) == 0
    assert_pieces_chain(config(out)["pieces"], [0, 64])
    assert main(["train", "--resume", str(out), "--steps", "96", "--no-progress"]) == 0
    pieces = config(out)["pieces"]
    assert_pieces_chain(pieces, [0, 64, 96])
    assert pieces[1]["from"] == pieces[0]["to"]


def test_a_killed_and_resumed_offpolicy_run_records_two_chained_pieces(tmp_path: Path) -> None:
    out = tmp_path / "run"
    recipe = dqn_recipe(tmp_path, steps=64, extra="checkpoint_minutes = 0.00001")  # one after every phase
    assert main(["train", "--config", str(recipe), "--no-progress", "--out", str(out)]) == 0
    assert_pieces_chain(config(out)["pieces"], [0, 64])
    # killed after its checkpoint at 48 env steps: the resume continues that checkpoint's pieces
    (out / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/step-000000000048"}))
    assert_pieces_chain(config(out)["pieces"], [0, 48])
    argv = ["train", "--resume", str(out), "--steps", "96", "--checkpoint-minutes", "0", "--no-progress"]
    assert main(argv) == 0
    pieces = config(out)["pieces"]
    assert_pieces_chain(pieces, [0, 48, 96])
    assert pieces[1]["from"] == pieces[0]["to"]


def test_a_checkpoint_without_pieces_resumes_with_one_piece(tmp_path: Path) -> None:
    """A checkpoint written before pieces were recorded: the list starts at the resume."""
    out = tmp_path / "run"
    assert main([*PPO, "--steps", "64", "--out", str(out)]) == 0
    path = latest(out) / "config.json"
    old = json.loads(path.read_text())
    del old["pieces"]
    path.write_text(json.dumps(old, indent=2))
    assert main(["train", "--resume", str(out), "--steps", "96", "--no-progress"]) == 0
    assert_pieces_chain(config(out)["pieces"], [64, 96])
