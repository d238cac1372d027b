#!/usr/bin/env bash
# Regenerate the shipped robustness results: results/robustness/<plant>/ is
#   bench robust --plant <plant> --controllers <agents>,pid,place,lqr,mpc --scenario combined --episodes 100
# for every plant (seed 0), where <agents> puts the default preset's population agent of seed 0 trained
# on the nominal plant (td3@<preset>/population-seed0) beside the same agent trained under combined
# (td3@<preset>+combined/population-seed0, made by
#   bench train --plant <plant> --preset <preset> --scenario combined --trainer population --seed 0,1,2,3,4),
# and keeps the default td3 too where it is another agent (SB3 for table1-1 and table3-3, see
# models/defaults.json). Run it after an intended change of a plant, controller, metric, scenario or
# shipped TD3 policy, and commit the folders with the change. BENCH overrides the command (default
# .venv/bin/bench). A change of the statistics alone needs no loop run: the summaries are computed again
# from the stored metrics.csv, and the reports rendered again, by
#   python -m bench.resummarise results/robustness/first_order results/robustness/second_order results/robustness/pendulum
set -euo pipefail
cd "$(dirname "$0")/../.."

bench=${BENCH:-.venv/bin/bench}
declare -A agents=(
    [first_order]="td3,td3@table1-1/population-seed0,td3@table1-1+combined/population-seed0"
    [second_order]="td3@table2-2/population-seed0,td3@table2-2+combined/population-seed0"
    [pendulum]="td3,td3@table3-3/population-seed0,td3@table3-3+combined/population-seed0"
)
for plant in first_order second_order pendulum; do
    rm -rf "results/robustness/$plant"
    "$bench" robust --plant "$plant" --controllers "${agents[$plant]},pid,place,lqr,mpc" --scenario combined \
        --episodes 100 --seed 0 --out "results/robustness/$plant" --no-progress
done
