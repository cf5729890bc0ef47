#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): the environment figures of issue 2 still missing after
# 2026-12-13: bench_env at batch 4096, 1024, 64, 1 (each row is written as soon as it is measured),
# then the four-block demonstrator at 256 per condition as ONE GPU program (1,024 episodes x 1,500
# steps; done on the CPU in eight runs: 1,013/1,024). The train-step fix: gpu_auto.sh.
#   DEADLINE=570 bash experiments/gpu_next.sh       Back in $OUT: log.txt and results.tgz.
set -u
OUT=${OUT:-runs/gpu_next}; R=runs/gpu_next
source experiments/gpu_lib.sh
run 280 python experiments/bench_env.py --batches 4096 1024 64 1 --task single --repeats 1 --out $R/bench_env_single.json
run 280 python experiments/eval_expert.py --episodes 256 --tasks four --out $R/expert_four
log done
