"""Start and stop the MarineFormer ROS nodes as separate processes (no launch files).

Each node runs what ``ros2 run <pkg> <exe>`` runs: ``install/<pkg>/lib/<pkg>/<exe>``
with the environment of ``install/setup.bash`` (built by scripts/build_ros.sh).
Without an install tree the nodes run from the source packages
(``python -m <pkg>.<module>``). Every node gets its own process group (stopped by
signalling the group: SIGINT, then SIGTERM, then SIGKILL), loopback-only DDS
discovery and the ROS_DOMAIN_ID of this run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_MODULES = {
    ("marine_sim", "sim_node"): "marine_sim.sim_node",
    ("marine_nav", "policy_node"): "marine_nav.policy_node",
    ("marine_nav", "recorder_node"): "marine_nav.recorder_node",
    ("marine_nav", "trainer_node"): "marine_nav.trainer_node",
}


def domain_id() -> int:
    """ROS_DOMAIN_ID of this run: the environment's, else one in 1..101 from the pid."""
    return int(os.environ.get("ROS_DOMAIN_ID") or 1 + os.getpid() % 101)


def node_env(install: Path | None, dom: int) -> dict[str, str]:
    if install is not None and (install / "setup.bash").is_file():
        out = subprocess.run(
            ["bash", "-c", f"source '{install}/setup.bash' && env -0"], capture_output=True, check=True
        ).stdout
        env = dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
    else:
        env = dict(os.environ)
        src = [str(REPO / p) for p in ("marine_msgs_py", "marine_sim", "marine_nav")]
        env["PYTHONPATH"] = os.pathsep.join(src + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, env.get("AMENT_PREFIX_PATH", "")]).rstrip(
            os.pathsep
        )
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(dom)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def default_install() -> Path | None:
    inst = REPO / "install"
    return inst if (inst / "marine_nav" / "lib" / "marine_nav" / "policy_node").exists() else None


def start(
    pkg: str,
    exe: str,
    params: dict[str, object],
    env: dict[str, str],
    install: Path | None,
    log: Path | None = None,
    namespace: str = "",
    prefix: list[str] | None = None,
) -> subprocess.Popen:
    """Start a node in its own process group (``namespace``: its ``-r __ns:=…``; "" for the default;
    ``prefix``: a command that runs it, e.g. ``["taskset", "-c", "1"]``)."""
    if install is not None and (install / pkg / "lib" / pkg / exe).exists():
        cmd = [*(prefix or []), str(install / pkg / "lib" / pkg / exe)]
    else:
        cmd = [*(prefix or []), sys.executable, "-m", _MODULES[(pkg, exe)]]
    cmd.append("--ros-args")
    for k, v in params.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        if v == "":
            continue  # rcl cannot parse an empty override: the node's default ("") applies
        cmd += ["-p", f"{k}:={v}"]
    if namespace:
        cmd += ["-r", f"__ns:={namespace}"]
    out = open(log, "wb") if log is not None else subprocess.DEVNULL
    return subprocess.Popen(
        cmd, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
    )


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT to the node's process group, then SIGTERM, then SIGKILL."""
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    return proc.wait(5.0)
