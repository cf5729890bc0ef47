#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): where the `base` train step's time goes on a GPU. On an H100
# (2026-12-13, XLA autotuning off) a step at batch 256 took 3.2 s (bf16) / 4.1 s (f32): 79 samples/s,
# MFU 0.07 %, ~100x too slow. Each stage varies one thing; --trace prints the longest device ops of
# two profiled steps, --breakdown times sampling / loss forward / loss grad / image tokens apart.
#   DEADLINE=570 bash experiments/gpu_train_diag.sh       Back in $OUT: log.txt and results.tgz.
set -u
OUT=${OUT:-runs/gpu_train_diag}; R=runs/gpu_train_diag
source experiments/gpu_lib.sh
B="python experiments/bench_train.py --preset base --batch 256 --warmup 2 --bf16"
run 90 $B --steps 10 --state-only --breakdown --out $R/state_only.json             # no convolutions at all
XLA_FLAGS=--xla_gpu_autotune_level=0 run 120 $B --steps 5 --trace $R/trace_lax0 --out $R/lax_noautotune.json
XLA_FLAGS=--xla_gpu_autotune_level=0 run 150 $B --steps 10 --conv-impl im2col --trace $R/trace_im2col \
    --breakdown --out $R/im2col_noautotune.json
run 200 $B --steps 10 --trace $R/trace_lax4 --out $R/lax_autotune.json              # cuDNN, default autotuning
log done
