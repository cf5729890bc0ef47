#!/usr/bin/env bash
# Device job: collect demonstrations, train the state and image policies, benchmarks.
# Results are packed into $OUT/results.tgz (json, csv, logs) and $OUT/policies.tgz (checkpoints).
set -u
export PYTHONUNBUFFERED=1 XLA_FLAGS=--xla_gpu_triton_gemm_any=true
OUT=${OUT:-runs/gpu_train}; R=runs/gpu_train; mkdir -p $R $OUT
log() { echo "== $(date +%T) $*" | tee -a $R/log.txt; }
run() { local t=$1; shift; log "$*"; timeout $t "$@" 2>&1 | grep -v -i 'warp\|it/s\]' | tee -a $R/log.txt; }
pack() { tar czf $OUT/results.tgz --exclude='*.npz' --exclude='demos_*' $R 2>/dev/null;
         tar czf $OUT/policies.tgz $R/act_*/ckpt $R/act_*/loss.csv $R/act_*/config.json 2>/dev/null; }
trap pack EXIT
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee $R/gpu.txt
python -c "import jax; print(jax.__version__, jax.devices())" | tee -a $R/gpu.txt
run 170 python experiments/collect_demos.py --task single --episodes 800 --batch 400 --out $R/demos_single
du -sh $R/demos_single | tee -a $R/log.txt
run 100 python experiments/train_act.py --data $R/demos_single --out $R/act_state --preset small --state-only \
    --steps 6000 --batch 256 --lr 3e-4 --ckpt-every 500 --no-progress
run 150 python experiments/train_act.py --data $R/demos_single --out $R/act_image --preset small --images --no-state \
    --steps 6000 --batch 256 --lr 3e-4 --ckpt-every 500 --no-progress
log done
