"""The tracked files name no path of the machine that made them (run directories, checkouts)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_no_machine_paths_in_tracked_files() -> None:
    try:
        files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    needles = [str(ROOT).encode(), b"/work/main/", b"/work/runs/"]
    found = []
    for name in files.splitlines():
        path = ROOT / name
        if path.is_file() and name != "tests/test_repository.py":
            data = path.read_bytes()
            found += [f"{name}: {n.decode()}" for n in needles if n in data]
    assert not found, found
