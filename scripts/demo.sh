#!/usr/bin/env bash
# The main job: bootstrap .venv if needed, then run a whole teleoperation session with no device
# (sim_node + probe_node + the closed-loop virtual_device + recorder on a loopback-only DDS graph),
# print its summary, re-simulate its bag, and redraw the paper's figures headlessly.
#   bash scripts/demo.sh                 # the recommended FEM sphere (sphere_fem), 10 s
#   bash scripts/demo.sh --scene sphere  # the paper's Navier sphere; --scene flag: the flag
#                                        # (any demo_session option passes through)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/bootstrap.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 80) + 10 ))}"
export MPLBACKEND=Agg
out="${DEMO_OUT:-out/demo_$(date -u +%Y%m%dT%H%M%SZ)}"
mkdir -p "$out"
echo "[demo] session (ROS_DOMAIN_ID=$ROS_DOMAIN_ID, loopback only) -> $out/session"
.venv/bin/demo_session --out "$out/session" "$@"
echo "[demo] paper figures -> $out/figures"
.venv/bin/deform-sim run sphere_fig3 --seconds 0.02 --png "$out/figures" --out "$out/figures/sphere_fig3.npz"
.venv/bin/deform-sim run flag --seconds 4 --png "$out/figures"
.venv/bin/deform-sim run flag_wind --seconds 4 --png "$out/figures"
if [ -f "$out/session/metadata.yaml" ]; then
  .venv/bin/deform-sim bag info "$out/session"
  echo "[demo] re-simulating the recorded session"
  .venv/bin/deform-sim bag resim "$out/session"
fi
echo "[demo] done: $out"
