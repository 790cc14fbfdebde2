"""Helpers of the ROS tests: build, environment, starting and stopping nodes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "scripts"))
from rosnodes import stop  # noqa: E402  (the scripts' process-group shutdown, shared)

__all__ = ["REPO", "build_install", "node_env", "start_node", "stop", "unique_domain_id", "wait_for"]
_ENV_CACHE: dict[str, dict[str, str]] = {}


def unique_domain_id() -> int:
    """A ROS_DOMAIN_ID in 1..101 derived from this test run's pid."""
    return 1 + os.getpid() % 101


def build_install(base: Path) -> Path:
    """colcon build of the three packages into ``base/install`` (with scripts/build_ros.sh)."""
    install = base / "install"
    cmd = [
        "bash",
        str(REPO / "scripts" / "build_ros.sh"),
        "--venv",
        sys.prefix,
        "--build-base",
        str(base / "build"),
        "--install-base",
        str(install),
        "--event-handlers",
        "console_direct-",
    ]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        raise RuntimeError(f"colcon build failed:\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}")
    BUILD_OUTPUT[str(install)] = res.stdout + res.stderr
    return install


BUILD_OUTPUT: dict[str, str] = {}  # what each build_install printed (its warnings are tested)


def node_env(install: Path, domain_id: int) -> dict[str, str]:
    """The environment of ``source install/setup.bash`` plus loopback-only discovery."""
    key = str(install)
    if key not in _ENV_CACHE:
        out = subprocess.run(
            ["bash", "-c", f"source '{install}/setup.bash' && env -0"],
            capture_output=True,
            check=True,
            timeout=60,
        ).stdout
        env = dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
        _ENV_CACHE[key] = env
    env = dict(_ENV_CACHE[key])
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start_node(
    install: Path,
    pkg: str,
    exe: str,
    env: dict[str, str],
    params: dict[str, object] | None = None,
    log: Path | None = None,
    args: list[str] | None = None,
) -> subprocess.Popen:
    """Start ``install/<pkg>/lib/<pkg>/<exe>`` (what ``ros2 run`` runs) in its own process group, with
    SIGINT at its default as a terminal starts it (a test run started with ``&`` from a script has it
    ignored, and a node would not see the Ctrl-C a test sends it)."""
    cmd = [str(install / pkg / "lib" / pkg / exe), *(args or [])]
    if params:
        cmd.append("--ros-args")
        for k, v in params.items():
            if isinstance(v, bool):
                v = "true" if v else "false"
            cmd += ["-p", f"{k}:={v}"]
    out = open(log, "wb") if log is not None else subprocess.DEVNULL
    return subprocess.Popen(
        cmd,
        env=env,
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def wait_for(pred, timeout: float, period: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period)
    return pred()
