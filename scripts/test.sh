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
# Two pytest-xdist workers where the machine has a core to spare: the tests on a DDS graph in one,
# one after another as in a serial run, the ROS-free ones beside them in the other
# (test/conftest.py). Where other processes keep the CPUs busy, one worker: the ROS-free tests
# would take from the nodes' CPU what the neighbours leave them. DEFORM_SIM_TEST_WORKERS=N chooses.
if [ -z "${DEFORM_SIM_TEST_WORKERS:-}" ]; then
  DEFORM_SIM_TEST_WORKERS="$(.venv/bin/python scripts/spare_cpus.py --workers)"
fi
workers="$DEFORM_SIM_TEST_WORKERS"
if [ "$workers" -gt 1 ] 2>/dev/null; then
  exec .venv/bin/python -m pytest -n "$workers" --dist loadgroup "$@"
fi
exec .venv/bin/python -m pytest "$@"
