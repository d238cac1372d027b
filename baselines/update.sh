#!/usr/bin/env bash
# Regenerate the committed baselines: baselines/<plant>.csv is the metrics.csv of
#   bench run --plant <plant> --controllers td3,pid,place,lqr,mpc
# for every plant. Run it after an intended change of a plant, controller, metric or shipped TD3
# policy, read `git diff baselines/` (only the step_ms_* timing columns move on a rerun without a
# change), and commit the tables with the change. BENCH overrides the command (default .venv/bin/bench).
set -euo pipefail
cd "$(dirname "$0")/.."

bench=${BENCH:-.venv/bin/bench}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for plant in first_order second_order pendulum; do
    "$bench" run --plant "$plant" --controllers td3,pid,place,lqr,mpc --out "$work/$plant" --no-progress >/dev/null
    cp "$work/$plant/metrics.csv" "baselines/$plant.csv"
    echo "wrote baselines/$plant.csv"
done
