#!/usr/bin/env bash
# The test command: set-up (if needed), lint, type-check the core and the ROS packages, run the default test suite.
# Extra arguments go to pytest (e.g. scripts/test.sh -m slow). The suite runs on two pytest-xdist workers, a
# test file to a worker (its module fixtures are set up once); `-n 0` runs it in this one process. -rR names
# each ROS test that was run again (tests/ros/conftest.py).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
scripts/setup.sh
.venv/bin/ruff check src tests bench scripts marine_msgs_py marine_sim marine_nav
.venv/bin/mypy src/marineformer marine_msgs_py/marine_msgs_py marine_sim/marine_sim marine_nav/marine_nav
set +u
source install/setup.bash
set -u
export PATH="$repo/.venv/bin:$PATH"
.venv/bin/python -m pytest -q -rR --durations=10 -n 2 --dist loadfile "$@"
