#!/usr/bin/env bash
# Short device call: state-only demos + a small state policy, then the GPU benchmarks.
set -u
export PYTHONUNBUFFERED=1 XLA_FLAGS=--xla_gpu_triton_gemm_any=true
OUT=${OUT:-runs/gpu2}; R=runs/gpu2; mkdir -p $R $OUT
log() { echo "== $(date +%T) $*" | tee -a $R/log.txt; }
run() { local t=$1; shift; log "$*"; timeout $t "$@" 2>&1 | grep -v -i 'warp\|it/s\]' | tee -a $R/log.txt; }
pack() { cp $R/log.txt $OUT/ 2>/dev/null; tar czf $OUT/results.tgz --exclude='*.npz' --exclude='demos_*' $R 2>/dev/null;
         tar czf $OUT/policies.tgz $R/act_*/ckpt $R/act_*/loss.csv $R/act_*/config.json 2>/dev/null; }
trap pack EXIT
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $R/gpu.txt
run 90 python experiments/collect_demos.py --task single --episodes 1000 --batch 1000 --state-only --out $R/demos_state
run 150 python experiments/train_act.py --data $R/demos_state --out $R/act_state --preset small --state-only \
    --steps 10000 --batch 256 --lr 5e-4 --ckpt-every 1000 --no-progress
pack
run 45 python experiments/bench_env.py --batches 1 64 1024 4096 --task single --steps 40 --out $R/bench_env_single.json
pack
run 60 python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert_single
pack
log done
