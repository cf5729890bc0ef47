#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): env, demonstrator, sweep, renderer, train-step and stress benchmarks,
# most important first, under one deadline (a stage gets min(its limit, the time left)). A persistent
# compilation cache lets eval_expert reuse the 4 x 256-episode program bench_env compiled.
# Results: $OUT/log.txt and $OUT/results.tgz (one JSON per stage), packed after every stage.
set -u
OUT=${OUT:-runs/gpu_bench}; R=runs/gpu_bench
source experiments/gpu_lib.sh
run 200 python experiments/bench_env.py --batches 1024 4096 --task single --out $R/bench_env_single.json
run 60 python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert_single
run 170 python experiments/eval_expert.py --episodes 256 --tasks four --out $R/expert_four
run 150 python experiments/bench_sweep.py --preset small --images --lanes 1000 --steps 300 --seq-steps 60 \
    --out $R/bench_sweep_images.json
run 60 python experiments/bench_render.py --batches 64 1024 4096 --layouts major --repeats 5 --out $R/bench_render.json
run 60 python experiments/bench_train.py --preset base --batch 256 --steps 30 --out $R/bench_train_base.json
run 40 python experiments/bench_train.py --preset base --batch 256 --steps 30 --bf16 --out $R/bench_train_base_bf16.json
run 60 python experiments/random_actions.py --task single --batch 4096 --steps 300 --out $R/random_single.json
run 120 python experiments/bench_env.py --batches 64 1 --task single --out $R/bench_env_small.json
log done
