#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): train the state-only `small` policy on carried demonstrations,
# export it, run the Table 1 sweep (paper PTE and the grip_now extension in ONE program, 100 episodes
# per f), then the demonstrator evaluation with what time is left.
#   DEMOS=runs/demos640.tgz bash experiments/gpu_table1.sh       (demos made by collect_demos.py, tarred)
# Everything lands in $OUT: log.txt, results.tgz (json/csv/png), policy.tgz (exported ckpt.npz/json).
set -u
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
OUT=${OUT:-runs/gpu_table1}; R=runs/gpu_table1; mkdir -p $R $OUT
T0=$(date +%s)
log() { echo "== $(date +%T) +$(( $(date +%s) - T0 ))s $*" | tee -a $R/log.txt; }
run() { local t=$1; shift; log "$*"; timeout $t "$@" 2>&1 | grep -v -i 'warp\|it/s\]' | tee -a $R/log.txt; }
pack() { cp $R/log.txt $OUT/; tar czf $OUT/results.tgz --exclude='*.npz' --exclude='demos*' $R 2>/dev/null
         [ -f $R/policy/ckpt.npz ] && tar czf $OUT/policy.tgz -C $R policy; true; }
trap pack EXIT
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $R/log.txt
tar xzf ${DEMOS:-runs/demos640.tgz} -C runs && log "demos unpacked: $(du -sh runs/demos640 | cut -f1)"
run 270 python experiments/train_act.py --data runs/demos640 --out $R/act_state --preset small --state-only \
    --steps 30000 --batch 512 --lr 5e-4 --warmup 500 --ckpt-every 5000 --log-every 500 --no-progress \
    --max-seconds 200
tail -2 $R/act_state/loss.csv | tee -a $R/log.txt
python -c "from ptejax import train; train.export_policy('$R/act_state/ckpt', '$R/policy/ckpt.npz')" 2>&1 | tail -2
pack
run 200 python experiments/sweep_f.py --policy $R/policy --episodes 100 --variants pte grip_now --videos 0 \
    --out $R/sweep
pack
left=$(( 560 - ($(date +%s) - T0) ))
[ $left -gt 60 ] && run $left python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert
log done
