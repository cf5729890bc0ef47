#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): where the `base` train step's time goes on a GPU. On an H100
# (2026-12-13, XLA autotuning off) a step at batch 256 took 3.2 s (bf16) / 4.1 s (f32): 79 samples/s,
# MFU 0.07 %, ~100x too slow. Each stage times the step and its parts apart (--breakdown: sampling,
# loss forward, loss grad, image tokens forward/grad), varying one thing at a time.
#   DEADLINE=570 bash experiments/gpu_train_diag.sh       Back in $OUT: log.txt and results.tgz.
set -u
OUT=${OUT:-runs/gpu_train_diag}; R=runs/gpu_train_diag
source experiments/gpu_lib.sh
B="python experiments/bench_train.py --preset base --batch 256 --steps 10 --warmup 2 --bf16 --breakdown"
run 90 $B --state-only --out $R/state_only.json                                   # no convolutions at all
XLA_FLAGS=--xla_gpu_autotune_level=0 run 150 $B --conv-impl im2col --out $R/im2col_noautotune.json
run 240 $B --out $R/lax_autotune.json                                              # cuDNN with autotuning
log done
