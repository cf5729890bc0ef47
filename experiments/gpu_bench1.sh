#!/usr/bin/env bash
# One device call: env benchmark, demonstrator success, ensembler and renderer benchmarks.
set -u
export PYTHONUNBUFFERED=1 XLA_FLAGS=--xla_gpu_triton_gemm_any=true
OUT=${OUT:-runs/gpu1}; mkdir -p $OUT
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
python -c "import jax; print(jax.__version__, jax.devices())" | tee -a $OUT/gpu.txt
python experiments/bench_env.py --batches 1 64 1024 4096 --task single --out $OUT/bench_env_single.json 2>&1 | grep -v -i warp | tee $OUT/log.txt
python experiments/bench_env.py --batches 1024 4096 --task four --out $OUT/bench_env_four.json 2>&1 | grep -v -i warp | tee -a $OUT/log.txt
python experiments/bench_ensemble.py --batches 1 1024 8192 --out $OUT/bench_ensemble.json 2>&1 | grep -v -i warp | tail -12 | tee -a $OUT/log.txt
python experiments/bench_render.py --batches 64 1024 4096 --out $OUT/bench_render.json 2>&1 | grep -v -i warp | tail -15 | tee -a $OUT/log.txt
python experiments/eval_expert.py --episodes 256 --tasks single --out $OUT/single 2>&1 | grep -v -i warp | tee -a $OUT/log.txt
python experiments/eval_expert.py --episodes 256 --tasks four --out $OUT/four 2>&1 | grep -v -i warp | tee -a $OUT/log.txt
