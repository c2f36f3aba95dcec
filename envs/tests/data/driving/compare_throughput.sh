#!/usr/bin/env bash
# Paired throughput of highway-env 1.12.1 and hardline, env by env, on the same machine in the
# same run: python throughput.py (random actions, auto-reset) then driving_stats (200+ seeded
# random-policy episodes). Usage: compare_throughput.sh PYTHON   (a python with highway-env).
set -euo pipefail
cd "$(dirname "$0")"
py=${1:-python3}
bin=../../../../target/release/examples/driving_stats
for spec in "highway-v0 100 1000" "highway-fast-v0 400 4000" "racetrack-v0 1000 20000" \
            "intersection-v0 300 4000" "parking-v0 2000 10000"; do
  set -- $spec
  uptime
  "$py" throughput.py "$1" "$2" 2>/dev/null
  "$bin" "$1" "$3"
done
