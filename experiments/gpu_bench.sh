#!/usr/bin/env bash
# Device job: GPU benchmarks (env, demonstrator, sweep, renderer, ensembler). On the H100 of 2026-12-13 the
# first four stages ran past 40-130 s limits while compiling: these limits are now generous.
set -u
export PYTHONUNBUFFERED=1 XLA_FLAGS=--xla_gpu_triton_gemm_any=true
OUT=${OUT:-runs/gpu_bench}; R=runs/gpu_bench; mkdir -p $R $OUT
log() { echo "== $(date +%T) $*" | tee -a $R/log.txt; }
run() { local t=$1; shift; log "$*"; timeout $t "$@" 2>&1 | grep -v -i 'warp\|it/s\]' | tee -a $R/log.txt; }
pack() { cp $R/log.txt $OUT/ 2>/dev/null; tar czf $OUT/results.tgz $R 2>/dev/null; }
trap pack EXIT
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $R/gpu.txt
run 240 python experiments/bench_env.py --batches 1 64 1024 4096 --task single --steps 40 --out $R/bench_env_single.json
pack
run 180 python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert_single
pack
run 240 python experiments/bench_sweep.py --preset small --images --lanes 1000 --steps 300 --seq-steps 60 --out $R/bench_sweep_images.json
pack
run 120 python experiments/bench_render.py --batches 64 1024 4096 --layouts major --repeats 5 --out $R/bench_render.json
pack
run 60 python experiments/bench_ensemble.py --batches 1 1024 8192 --out $R/bench_ensemble.json
log done
