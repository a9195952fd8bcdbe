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
# Every ROS process we start stays on this machine's loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
