#!/usr/bin/env bash
# The main job on a fresh machine: set up .venv, replay the shipped real Kinect v2 recording
# through the ROS 2 graph (driver, two chain filters, merger), then filter the same recording
# offline and draw the paper's figures into out/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/bootstrap.sh
rec=data/Ges01_wavehand.csv
exercise=${EXERCISE:-US}
mkdir -p out
# The numba kernels compiled once here (about 30 s of CPU the first time), not by three nodes at once.
.venv/bin/kinect-ukf warmup
echo "== ROS graph: replaying $rec (profile $exercise)"
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42} ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
.venv/bin/kinect-ukf launch --exercise "$exercise" --replay "$rec"
echo "== offline: kinect-ukf filter"
.venv/bin/kinect-ukf filter "$rec" --exercise "$exercise" -o out/Ges01_wavehand_filtered.csv
echo "== offline: kinect-ukf plot"
.venv/bin/kinect-ukf plot "$rec" --filtered out/Ges01_wavehand_filtered.csv -o out/plots --joint wrist_right --joint elbow_right \
    --angle elbow_right_flexion --link length_elbow_right_wrist_right
echo "outputs: out/Ges01_wavehand_filtered.csv, out/plots/"
