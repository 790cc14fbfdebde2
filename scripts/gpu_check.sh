#!/usr/bin/env bash
# The project's checks on a CUDA machine in one command (at most 8 minutes) and one JSON: the
# CUDA-marked tests, bench/distill.py --device cuda (the fit eager and compiled against the same
# run's CPU figure) and a short DAgger fit on the GPU of labels made here (scripts/gpu_check.py).
# It runs with a Python that already has a CUDA build of torch (no virtual environment is built):
#
#   scripts/gpu_check.sh                              # python3, or $PYTHON
#   scripts/gpu_check.sh --python /opt/conda/bin/python --wheels wheels/ --out results/gpu-check.json
#   scripts/gpu_check.sh --requirements               # the pinned packages it needs besides torch
#   scripts/gpu_check.sh --cpu                        # the same steps on the CPU (a dry run)
#
# The pinned packages a Python lacks come from --wheels DIR into .gpu_check/site (that Python's own
# packages stay as they are); fetch them on a machine with the internet and the same Python with
#   python -m pip download -d wheels -c requirements.lock $(scripts/gpu_check.sh --requirements)
# What is missing is one line on stderr, exit status 2 (3: torch sees no CUDA device).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${PYTHON:-python3}"
args=()
while (($#)); do
  case "$1" in
    --python)
      if (($# < 2)); then
        echo "gpu_check: --python needs an interpreter, e.g. --python /usr/bin/python3" >&2
        exit 2
      fi
      py="$2"
      shift 2
      ;;
    --python=*)
      py="${1#--python=}"
      shift
      ;;
    *)
      args+=("$1")
      shift
      ;;
  esac
done
if ! command -v "$py" >/dev/null 2>&1; then
  echo "gpu_check: no Python '$py': pass --python PY (a Python with a CUDA build of torch)" >&2
  exit 2
fi
exec "$py" "$repo/scripts/gpu_check.py" ${args[@]+"${args[@]}"}
