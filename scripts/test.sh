#!/usr/bin/env bash
# Bootstrap .venv if needed, then run the whole test suite (headless, loopback-only DDS).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/bootstrap.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
# Each test run gets its own DDS domain unless the caller chose one.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 80) + 10 ))}"
exec .venv/bin/python -m pytest "$@"
