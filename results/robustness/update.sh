#!/usr/bin/env bash
# Regenerate the shipped robustness results, for every plant (seed 0, 100 episodes each):
#   results/robustness/<plant>/              bench robust --scenario combined     (spec SSE<=2, the default)
#   results/robustness/<plant>-load-random/  bench robust --scenario load-random  --spec "SSE<=0.5"
# both with --controllers <agents>,pid,place,lqr,mpc,lqi,ofmpc, where <agents> is, for the plant's
# default preset:
# - td3@<preset>/population-seed0: the population agent of seed 0 trained on the nominal plant;
# - td3@<preset>+combined/population-seed0: the same agent trained under combined, made by
#     bench train --plant <plant> --preset <preset> --scenario combined --trainer population --seed 0,1,2,3,4
# - td3@<integral>+load-random/population-seed0: the same preset with the error's integral observed,
#   trained under load-random, made by
#     bench train --plant <plant> --preset <preset> --scenario load-random --trainer population \
#         --seed 0,1,2,3,4 --set observation=integral
#   (the integral makes it another agent, so its label is k<K>-<hash>: see models/<plant>/);
# - td3@<increment>+load-random/population-seed0: the same preset moving its command instead of
#   setting it (the previous command observed), trained under load-random, made by
#     bench train --plant <plant> --preset <preset> --scenario load-random --trainer population \
#         --seed 0,1,2,3,4 --set observation=increment   (pendulum: --steps 200000, as its integral agent)
#   and on second_order also at twice the budget (--steps 300000, ...-steps300000), where the paper's
#   budget leaves seed 0 settling 0.5 % off the reference;
# and the default td3 too where it is another agent (SB3 for table1-1 and table3-3, see
# models/defaults.json). On second_order also pid@place, the PID of pole placement
# (--set pid@place.rule=place): the default PID cancels the plant's lightly damped poles
# (-0.5 +- 0.87j), which then set its recovery from a load (controllers/pid.py). Run it after an intended change of a plant, controller, metric, scenario or
# shipped TD3 policy, and commit the folders with the change. BENCH overrides the command (default
# .venv/bin/bench). A change of the statistics alone needs no loop run: the summaries are computed again
# from the stored metrics.csv, and the reports rendered again, by
#   python -m bench.workflows.resummarise results/robustness/*/
set -euo pipefail
cd "$(dirname "$0")/../.."

bench=${BENCH:-.venv/bin/bench}
declare -A agents=(
    [first_order]="td3,td3@table1-1/population-seed0,td3@table1-1+combined/population-seed0,td3@k4-df544fda+load-random/population-seed0,td3@k4-e9cf88a1+load-random/population-seed0"
    [second_order]="td3@table2-2/population-seed0,td3@table2-2+combined/population-seed0,td3@k1-d860406a+load-random/population-seed0,td3@k1-c5d36f03+load-random/population-seed0,td3@k1-c5d36f03+load-random/population-seed0-steps300000"
    [pendulum]="td3,td3@table3-3/population-seed0,td3@table3-3+combined/population-seed0,td3@k2-d9a028a6+load-random/population-seed0-steps200000,td3@k2-78702efe+load-random/population-seed0-steps200000"
)
plants=${PLANTS:-first_order second_order pendulum}
for plant in $plants; do
    for scenario in combined load-random; do
        if [ "$scenario" = combined ]; then out="results/robustness/$plant" spec="SSE<=2"
        else out="results/robustness/$plant-$scenario" spec="SSE<=0.5"; fi
        rm -rf "$out"
        classical="pid,place,lqr,mpc,lqi,ofmpc" variant=()
        if [ "$plant" = second_order ]; then classical="pid,pid@place,place,lqr,mpc,lqi,ofmpc" variant=(--set pid@place.rule=place); fi
        "$bench" robust --plant "$plant" --controllers "${agents[$plant]},$classical" "${variant[@]}" \
            --scenario "$scenario" --spec "$spec" --episodes 100 --seed 0 --out "$out" --no-progress
    done
done
