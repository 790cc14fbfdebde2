#!/usr/bin/env bash
# The main job: set-up (if needed), then the simulator and the shipped policy as ROS 2 nodes in
# lock-step for the first six test-2 episodes, recorded to bags/latest/ (MCAP) with its evaluation
# bags/latest.json, a plot bags/latest.png (one panel per episode, two rows) and a line beside them
# with the policy's success rate on the whole set. Extra arguments go to scripts/demo.py:
#   scripts/run_demo.sh --policy mpc          (any method, or a checkpoint directory)
#   scripts/run_demo.sh --shield mpc          (the default policy under the MPC's shield)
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
