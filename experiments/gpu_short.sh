#!/usr/bin/env bash
# Device job for a short remaining budget: the train-step benchmark of `base`, the sweep benchmark with
# images (fewer steps), then env throughput.   DEADLINE=240 bash experiments/gpu_short.sh
set -u
OUT=${OUT:-runs/gpu_short}; R=runs/gpu_short
source experiments/gpu_lib.sh
run 90 python experiments/bench_train.py --preset base --batch 256 --steps 20 --bf16 --out $R/bench_train_base_bf16.json
run 150 python experiments/bench_sweep.py --preset small --images --lanes 1000 --steps 100 --seq-steps 30 \
    --out $R/bench_sweep_images.json
run 150 python experiments/bench_env.py --batches 1024 --task single --repeats 1 --out $R/bench_env_single.json
log done
