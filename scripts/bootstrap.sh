#!/usr/bin/env bash
# Create (if missing) and fill the project's virtual environment in .venv.
# Idempotent: a second run only checks that the pinned requirements are present.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "[bootstrap] creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
stamp=.venv/.deform_sim_ros.stamp
want="$(sha256sum requirements.txt setup.py | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[bootstrap] installing requirements into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r requirements.txt
  .venv/bin/python -m pip install -q --no-deps -e .
  echo "$want" > "$stamp"
fi
# Compile the kernels of the shipped scenes into numba's on-disk cache now, not at the first start
# of a node (deform_sim_ros/core/warm.py). Skipped when the core, the scenes and numba are those
# of the last warm-up (its stamp lives beside the cache, in the core's __pycache__).
warm_stamp=deform_sim_ros/core/__pycache__/.warm.stamp
warm_want="$( (cat deform_sim_ros/core/*.py config/*.yaml; .venv/bin/python -c 'import numba, sys; print(numba.__version__, sys.version)') | sha256sum | cut -c1-16)"
if [ ! -f "$warm_stamp" ] || [ "$(cat "$warm_stamp")" != "$warm_want" ]; then
  echo "[bootstrap] compiling the kernels of the shipped scenes (numba cache; once)"
  PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}" .venv/bin/python -m deform_sim_ros.cli warm
  mkdir -p "$(dirname "$warm_stamp")"
  echo "$warm_want" > "$warm_stamp"
fi
# Every ROS process we start stays on this machine's loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
