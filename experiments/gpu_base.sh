#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): issue 5's `base` image policy (images + pose, no privileged
# state) trained on the GPU from fresh demonstrations, its closed-loop single-block success at
# f = 0, 5, 10, and issue 7's unseen-object table with the same policy (it needs an image policy).
#   DEADLINE=570 bash experiments/gpu_base.sh
# Back in $OUT: log.txt, results.tgz, and the policy as float16 params split into policy.npz.part*
# (join: cat policy.npz.part* > policy.npz; train.load_policy reads it).
# TRAIN_EXTRA adds train_act.py flags (e.g. "--conv-impl im2col"); INIT_FROM=policy.npz warm-starts
# the params from an earlier call's policy (carry it in), SEED picks other demonstrations; SWEEP=0 or
# UNSEEN=0 skips that stage.
# Dry run on a CPU: PRESET=tiny N_DEMOS=8 DEMO_BATCH=8 STEPS=20 BATCH=8 TRAIN_S=60 bash experiments/gpu_base.sh
set -u
OUT=${OUT:-runs/gpu_base}; R=runs/gpu_base
PRESET=${PRESET:-base}; N_DEMOS=${N_DEMOS:-800}; DEMO_BATCH=${DEMO_BATCH:-400}
STEPS=${STEPS:-5000}; BATCH=${BATCH:-256}; TRAIN_S=${TRAIN_S:-260}; SEED=${SEED:-0}
source experiments/gpu_lib.sh
P=$R/act_$PRESET
run 170 python experiments/collect_demos.py --task single --episodes $N_DEMOS --batch $DEMO_BATCH --seed $SEED --out $R/demos_single
run $((TRAIN_S + 60)) python experiments/train_act.py --data $R/demos_single --out $P --preset $PRESET \
    --images --no-state --bf16 --steps $STEPS --batch $BATCH --lr 1e-4 --ckpt-every 1000 --log-every 100 \
    --no-progress --max-seconds $TRAIN_S ${INIT_FROM:+--init-from $INIT_FROM} ${TRAIN_EXTRA:-}
python -c "from ptejax import train; train.export_policy('$P', '$R/policy.npz', half=True)" && \
    split -b 15M -d $R/policy.npz $OUT/policy.npz.part && ls -l $OUT | tee -a $R/log.txt
[ "${SWEEP:-1}" = 1 ] && run 130 python experiments/sweep_f.py --policy $P --f 0 5 10 --episodes 100 --videos 0 --out $R/sweep
[ "${UNSEEN:-1}" = 1 ] && run 300 python experiments/unseen_objects.py --policy $P --episodes 50 --videos 0 --out $R/unseen \
    --objects purple_2stud yellow_2stud blue_2stud blue_4stud green_3stud yellow_green_square
log done
