#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): two trainings side by side on one GPU, which one alone
# leaves mostly idle (the base step is launch-bound: MFU ~6 %): the single-block `base` policy
# warm-started from a carried-in one (gpu_base.sh: new demos, more steps, then f = 0/5/10) and a
# four-block `base` policy warm-started from the same one (gpu_four.sh; FOUR_EVAL=1 also runs
# four_block.py with FOUR_F, default f = 0, 19 and the sweep 15, 23). KEEP=dir copies both policies there.
#   INIT_FROM=../.policy/base.npz DEADLINE=565 bash experiments/gpu_dual.sh
# Back in $OUT/single, $OUT/four (and $OUT/unseen): log.txt, results.tgz, policy parts. Timings of a shared GPU
# are not benchmark figures (bench_train.py is).
set -u
: ${INIT_FROM:?set INIT_FROM to a carried-in base policy .npz}
OUT=${OUT:-runs/gpu_dual}; export DEADLINE=${DEADLINE:-565} INIT_FROM XLA_PYTHON_CLIENT_PREALLOCATE=false
mkdir -p $OUT/single $OUT/four $OUT/unseen
unseen() {  # UNSEEN_FIRST=1: the unseen objects with the carried-in policy, before the single branch
  [ "${UNSEEN_FIRST:-0}" = 1 ] || return 0
  timeout ${UNSEEN_S:-200} python experiments/unseen_objects.py --policy $INIT_FROM --episodes 50 --videos 1 \
      --out runs/unseen_first > $OUT/unseen/log.txt 2>&1; tar czf $OUT/unseen/results.tgz runs/unseen_first; }
{ t0=$(date +%s); unseen; DEADLINE=$(( DEADLINE - $(date +%s) + t0 )) OUT=$OUT/single SEED=${SEED:-1} N_DEMOS=${N_DEMOS:-400} STEPS=${STEPS:-12000} TRAIN_S=${TRAIN_S:-250} UNSEEN=0 \
    bash experiments/gpu_base.sh > /dev/null 2>&1; } &
OUT=$OUT/four PRESET=base LR=1e-4 N_DEMOS=${FOUR_DEMOS:-120} DEMO_BATCH=${FOUR_DEMOS:-120} STEPS=12000 \
    TRAIN_S=${FOUR_TRAIN_S:-180} EVAL=${FOUR_EVAL:-0} SEND_POLICY=${FOUR_SEND:-1} bash experiments/gpu_four.sh > /dev/null 2>&1 &
wait
[ -n "${KEEP:-}" ] && mkdir -p $KEEP && cp runs/gpu_base/policy.npz runs/gpu_four/policy_four.npz $KEEP/ 2>/dev/null
tail -n 30 $OUT/*/log.txt
