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
# Two pytest-xdist workers where the machine has a core to spare (the tests on a DDS graph in one,
# one after another as in a serial run, the ROS-free ones beside them in the other at niceness 5,
# test/conftest.py), one (serial) where other processes keep the CPUs busy: scripts/spare_cpus.py.
# DEFORM_SIM_TEST_WORKERS=N chooses N (1: serial).
DEFORM_SIM_TEST_WORKERS="${DEFORM_SIM_TEST_WORKERS:-auto}"
if [ "$DEFORM_SIM_TEST_WORKERS" = "auto" ]; then
  DEFORM_SIM_TEST_WORKERS="$(.venv/bin/python scripts/spare_cpus.py --workers)"
fi
workers="$DEFORM_SIM_TEST_WORKERS"
if [ "$workers" -gt 1 ] 2>/dev/null; then
  exec .venv/bin/python -m pytest -n "$workers" --dist loadgroup "$@"
fi
exec .venv/bin/python -m pytest "$@"
