"""Device and compile settings of distill and eval: CPU paths run here, CUDA-only ones skip with their reason.

The CUDA ones are marked ``cuda`` (``scripts/gpu_check.sh`` runs them on a GPU machine); the compiled
fit is marked ``slow`` (issue 54)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from test_distill import TINY  # the tiny run of the distillation tests

from marineformer.devices import check_compile, cpu_state, resolve_device
from marineformer.errors import ConfigError
from marineformer.evaluation.episodes import evaluate
from marineformer.train.distill import distill

NO_CUDA = not torch.cuda.is_available()


def test_device_names_resolve_or_are_refused_naming_the_field():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    for bad in ("tpu", "gpu", 3, "cuda:x"):
        with pytest.raises(ConfigError, match=r"run\.device=.* is unknown: allowed auto, cpu, cuda, cuda:N"):
            resolve_device(bad)
    with pytest.raises(ConfigError, match=r"^--device tpu is unknown"):
        resolve_device("tpu", "--device")
    with pytest.raises(ConfigError, match="run.compile='yes' should be true or false"):
        check_compile("yes", torch.device("cpu"))
    assert check_compile(False, torch.device("cpu")) is False


def test_compile_on_a_torch_without_it_or_without_a_compiler_is_refused_naming_the_field(monkeypatch):
    monkeypatch.delattr(torch, "compile")
    with pytest.raises(ConfigError, match=r"^run\.compile=true: torch .* has no torch.compile; set it false"):
        check_compile(True, torch.device("cpu"))
    monkeypatch.undo()
    import shutil

    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(ConfigError, match=r"^run\.compile=true: .* need a C\+\+ compiler"):
        check_compile(True, torch.device("cpu"))


@pytest.mark.skipif(not NO_CUDA, reason="this machine has CUDA: the refusal is for machines without it")
def test_cuda_is_refused_in_one_line_where_torch_sees_none(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"run\.device='cuda': torch .* sees no CUDA device"):
        resolve_device("cuda")
    # distill through python -m marineformer; eval by the same function in this process (issue 54)
    cmd = ["distill", "--out", str(tmp_path / "d"), "--rounds", "1", "--device", "cuda"]
    p = subprocess.run([sys.executable, "-m", "marineformer", *cmd], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "sees no CUDA device" in lines[0], p.stderr
    assert not (tmp_path / "d").exists()  # refused before any work
    from marineformer.cli import main

    assert (
        main(["eval", "--method", "mf-dagger", "--test-set", "val-1", "--episodes", "2", "--device", "cuda"])
        == 2
    )
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "sees no CUDA device" in lines[0], lines


def test_distill_on_cpu_or_auto_is_the_default_run_bit_for_bit(tmp_path):
    a = distill(tmp_path / "a", cfg=TINY, seed=3, progress=False)
    b = distill(tmp_path / "b", cfg=TINY, seed=3, progress=False, device="auto" if NO_CUDA else "cpu")
    sa, sb = cpu_state(a.policy), cpu_state(b.policy)
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.slow
def test_a_compiled_fit_follows_the_eager_one(tmp_path):
    """torch.compile of the student's fit gives the eager fit's labels, loss and weights. Slow since
    issue 54 (162-213 s on a 2-core machine, nearly all of it compiling): ``-m slow`` runs it."""
    eager = distill(tmp_path / "eager", cfg=dataclasses.replace(TINY, rounds=1), seed=3, progress=False)
    comp = distill(
        tmp_path / "comp", cfg=dataclasses.replace(TINY, rounds=1), seed=3, progress=False, compile=True
    )
    np.testing.assert_array_equal(eager.data.labels[: eager.data.size], comp.data.labels[: comp.data.size])
    assert comp.history[0]["loss"] == pytest.approx(eager.history[0]["loss"], rel=1e-4)
    sa, sb = cpu_state(eager.policy), cpu_state(comp.policy)
    assert max(float((sa[k] - sb[k]).abs().max()) for k in sa) < 1e-4


@pytest.mark.cuda
@pytest.mark.skipif(NO_CUDA, reason="needs a CUDA device (torch sees none here)")
def test_a_student_fitted_on_cuda_evaluates_on_the_cpu_with_the_same_actions(tmp_path):
    run = distill(tmp_path / "gpu", cfg=TINY, seed=3, progress=False, device="cuda")
    assert next(run.policy.parameters()).device.type == "cuda"
    ckpt = json.loads((tmp_path / "gpu" / "latest.json").read_text())["checkpoint"]
    a = evaluate("mf-dagger", "val-1", episodes=4, checkpoint=tmp_path / "gpu" / ckpt, precision="float64")
    b = evaluate(
        "mf-dagger",
        "val-1",
        episodes=4,
        checkpoint=tmp_path / "gpu" / ckpt,
        precision="float64",
        device="cuda",
    )
    assert [(e["outcome"], e["steps"]) for e in a["episodes"]] == [
        (e["outcome"], e["steps"]) for e in b["episodes"]
    ]


def test_eval_reports_its_device_and_moves_a_policy_there():
    from marineformer.policies.checkpoints import load_batch_policy

    rep = evaluate("mf-dagger", "val-1", episodes=2, device="auto" if NO_CUDA else "cpu")
    assert rep["device"] == "cpu" and rep["summary"]["episodes"] == 2
    pol = load_batch_policy("models/mf-dagger5", num_envs=2, device="cpu")
    pol.set_device("cpu")
    assert pol.device.type == "cpu" and next(pol.net.parameters()).device.type == "cpu"
