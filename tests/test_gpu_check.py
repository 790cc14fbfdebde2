"""``scripts/gpu_check.sh``: what it says when something is missing (fast: nothing runs), and, marked
slow, its whole run on the CPU (``--cpu``: the steps a CUDA machine runs, on a machine without one)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "gpu_check.sh"
sys.path.insert(0, str(ROOT / "scripts"))
import gpu_check  # noqa: E402


def _check(*args: str, python: str = sys.executable) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(SCRIPT), "--python", python, *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.skipif(torch.cuda.is_available(), reason="torch sees a CUDA device here: the check would run")
def test_without_a_cuda_device_it_says_so_in_one_line_and_exits_non_zero(tmp_path: Path) -> None:
    out = tmp_path / "gpu.json"
    proc = _check("--out", str(out))
    assert proc.returncode == 3, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpu_check: torch ") and "sees no CUDA device" in lines[0]
    assert "--cpu" in lines[0] and not out.exists()  # nothing ran, nothing written


def test_a_python_without_torch_or_a_missing_python_is_one_line(tmp_path: Path) -> None:
    bare = tmp_path / "python-without-site"  # this interpreter without its site-packages: no torch
    bare.write_text(f'#!/bin/sh\nexec "{sys.executable}" -I -S "$@"\n')
    bare.chmod(0o755)
    proc = _check(python=str(bare))
    assert proc.returncode == 2
    assert (
        proc.stderr.count("\n") == 1
        and "has no torch: install a CUDA build of the pinned torch" in proc.stderr
    )
    proc = _check(python=str(tmp_path / "none"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "pass --python PY" in proc.stderr


def test_the_packages_it_needs_are_the_cores_pins_without_torch_and_a_missing_one_is_named(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    reqs = gpu_check.requirements()
    assert (
        "numba==0.68.1" in reqs and "pytest==9.2.0" in reqs and not any(r.startswith("torch") for r in reqs)
    )
    have = {r.split("==")[0]: r.split("==")[1] for r in reqs}
    assert gpu_check.missing(reqs, have.get) == []
    older = {**have, "numba": "0.60.0"}
    del older["tqdm"]
    assert gpu_check.missing(reqs, older.get) == ["numba==0.68.1", "tqdm==4.70.1"]
    monkeypatch.setattr(gpu_check, "_site_or_installed", older.get)
    with pytest.raises(gpu_check.Missing, match=r"lacks numba==0\.68\.1, tqdm==4\.70\.1: pass --wheels DIR"):
        gpu_check.ensure_packages(None)
    with pytest.raises(gpu_check.Missing, match="is not a directory of wheels"):
        gpu_check.ensure_packages(tmp_path / "none")
    proc = _check("--requirements")
    assert proc.returncode == 0 and proc.stdout.split() == reqs


@pytest.mark.slow
def test_the_cpu_dry_run_runs_every_step_and_writes_one_json(tmp_path: Path) -> None:
    """About 3-5 minutes on a 2-core machine (torch.compile of the student on the CPU is most of it)."""
    out = tmp_path / "gpu.json"
    proc = subprocess.run(
        [str(SCRIPT), "--python", sys.executable, "--cpu", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(out.read_text())
    assert report["ok"] and report["device"] == "cpu"
    steps = report["steps"]
    assert list(steps) == ["tests", "bench_distill", "dagger_fit", "dagger_eval_cpu"]
    assert steps["tests"]["files"] and steps["tests"]["failed"] == 0
    fit = steps["bench_distill"]["fit"]
    assert fit["eager_steps_per_s"] > 0 and fit["compiled_steps_per_s"] > 0
    assert steps["dagger_fit"]["device"] == "cpu" and len(steps["dagger_fit"]["rounds"]) == 2
    assert steps["dagger_eval_cpu"]["summary"]["episodes"] == 2
