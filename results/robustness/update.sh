#!/usr/bin/env bash
# Regenerate the shipped robustness results: results/robustness/<plant>/ is
#   bench robust --plant <plant> --controllers td3,pid,place,lqr,mpc --scenario combined --episodes 100
# for every plant (seed 0). Run it after an intended change of a plant, controller, metric, scenario
# or shipped TD3 policy, and commit the folders with the change. BENCH overrides the command (default
# .venv/bin/bench).
set -euo pipefail
cd "$(dirname "$0")/../.."

bench=${BENCH:-.venv/bin/bench}
for plant in first_order second_order pendulum; do
    rm -rf "results/robustness/$plant"
    "$bench" robust --plant "$plant" --controllers td3,pid,place,lqr,mpc --scenario combined \
        --episodes 100 --seed 0 --out "results/robustness/$plant" --no-progress
done
