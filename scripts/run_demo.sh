#!/usr/bin/env bash
# The main job: set-up (if needed), then the simulator and the shipped policy as ROS 2 nodes in
# lock-step for a few test-2 episodes, recorded to bags/latest/ (MCAP) with its evaluation
# bags/latest.json and a trajectory plot bags/latest.png. Extra arguments go to scripts/demo.py.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
scripts/setup.sh
set +u
source install/setup.bash
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$((1 + $$ % 101))}"
exec .venv/bin/python scripts/demo.py --name latest --force "$@"
