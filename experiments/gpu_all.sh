#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): every GPU figure that needs no training, most important first:
# env throughput, the Table 1 sweep of the shipped policy (paper PTE + grip_now, 100 episodes per f),
# the sweep benchmark with images, the renderer, the train step of `base`, the four-block demonstrator.
#   DEADLINE=570 bash experiments/gpu_all.sh       Back in $OUT: log.txt and results.tgz.
set -u
OUT=${OUT:-runs/gpu_all}; R=runs/gpu_all
source experiments/gpu_lib.sh
run 100 python experiments/bench_env.py --batches 1024 4096 --task single --out $R/bench_env_single.json
run 180 python experiments/sweep_f.py --policy ${POLICY:-assets/policy} --episodes 100 --variants pte grip_now \
    --videos 0 --out $R/sweep
run 120 python experiments/bench_sweep.py --preset small --images --lanes 1000 --steps 300 --seq-steps 60 \
    --out $R/bench_sweep_images.json
run 60 python experiments/bench_render.py --batches 64 1024 4096 --layouts major --repeats 5 --out $R/bench_render.json
run 50 python experiments/bench_train.py --preset base --batch 256 --steps 30 --bf16 --out $R/bench_train_base_bf16.json
run 120 python experiments/eval_expert.py --episodes 256 --tasks four --out $R/expert_four
log done
