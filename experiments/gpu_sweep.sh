#!/usr/bin/env bash
# Device job (one short GPU call): the Table 1 sweep of a carried policy (paper PTE and the grip_now
# extension in ONE program, 100 episodes per f), then the demonstrator evaluation and the sweep
# benchmark with the time left.   POLICY=runs/policy DEADLINE=400 bash experiments/gpu_sweep.sh
# Back in $OUT: log.txt and results.tgz (json/csv/png).
set -u
OUT=${OUT:-runs/gpu_sweep}; R=runs/gpu_sweep
source experiments/gpu_lib.sh
run 220 python experiments/sweep_f.py --policy ${POLICY:-assets/policy} --episodes 100 --variants pte grip_now \
    --videos 0 --out $R/sweep
run 120 python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert_single
run 150 python experiments/bench_sweep.py --preset small --images --lanes 1000 --steps 300 --seq-steps 60 \
    --out $R/bench_sweep_images.json
run 100 python experiments/eval_expert.py --episodes 256 --tasks four --out $R/expert_four
log done
