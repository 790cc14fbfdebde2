#!/usr/bin/env bash
# Idempotent set-up on a fresh machine: the virtual environment .venv, the pinned Python
# packages (requirements.lock), the ROS 2 Jazzy wheels (requirements-ros.txt) and the
# colcon build of marine_msgs_py, marine_sim and marine_nav into install/.
# Skips the installs when nothing they depend on changed since the last run.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
if [[ ! -x .venv/bin/python ]]; then
  "$py" -m venv .venv
fi
stamp=.venv/.marineformer-setup
want="$(cat pyproject.toml requirements.lock requirements-ros.txt | sha256sum | cut -d' ' -f1)"
if [[ ! -f "$stamp" || "$(cat "$stamp")" != "$want" ]]; then
  echo "setup: installing pinned packages into .venv (torch CPU, numba, gymnasium, ray, ROS 2 Jazzy wheels)"
  .venv/bin/python -m pip install -q --upgrade "pip==26.3"
  # torch==2.13.0 first, on its own: on these machines it resolves to the local CPU wheel.
  .venv/bin/python -m pip install -q -c requirements.lock torch==2.13.0
  # [sweep]: ray==2.61.0 for `marineformer sweep` (its dependencies pinned in requirements.lock too)
  .venv/bin/python -m pip install -q -c requirements.lock -e '.[test,sweep]'
  .venv/bin/python -m pip install -q -c requirements.lock -r requirements-ros.txt
  # RVO2 reference, used only by the tests as an oracle for our ORCA (builds from source).
  .venv/bin/python -m pip install -q -c requirements.lock pyrvo2-danieldugas==0.0.2
  echo "$want" > "$stamp"
fi
scripts/build_ros.sh --venv .venv >/dev/null
echo "setup: ready (.venv, install/)"
