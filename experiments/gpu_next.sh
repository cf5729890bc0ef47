#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): the GPU figures still missing after 2026-12-13, with the stage
# limits that session's H200 run showed they need: the `base` train step (XLA autotuning took > 90 s),
# the four-block demonstrator at 256 per condition (1,024 episodes x 1,500 steps), env throughput.
#   DEADLINE=570 bash experiments/gpu_next.sh       Back in $OUT: log.txt and results.tgz.
set -u
OUT=${OUT:-runs/gpu_next}; R=runs/gpu_next
source experiments/gpu_lib.sh
run 170 python experiments/bench_train.py --preset base --batch 256 --steps 20 --bf16 --out $R/bench_train_base_bf16.json
run 250 python experiments/eval_expert.py --episodes 256 --tasks four --out $R/expert_four
run 150 python experiments/bench_env.py --batches 4096 1024 64 1 --task single --repeats 1 --out $R/bench_env_single.json
log done
