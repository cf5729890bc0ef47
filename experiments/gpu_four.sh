#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): issue 7's four-block experiments from one GPU: four-block
# demonstrations with images, an image policy (images + pose, no privileged state, as in the
# paper), then four_block.py at f = 0 and 19 with a small sweep around it, 100 episodes per f.
#   DEADLINE=570 bash experiments/gpu_four.sh          Back in $OUT: log.txt, results.tgz, policy.npz.part*
# INIT_FROM=policy.npz warm-starts from a carried-in policy of the same preset (e.g. the single-block
# `base` policy: PRESET=base LR=1e-4); SEND_POLICY=0 keeps the export out of $OUT; EVAL=0 stops after
# the export (evaluate it in a later call: gpu_eval.sh FOUR=1); HORIZON=55 collects 55 s episodes
# (the demonstrator takes ~34 s); TRAIN_EXTRA adds train_act.py flags.
# Dry run on a CPU: PRESET=tiny N_DEMOS=8 DEMO_BATCH=8 STEPS=20 BATCH=8 TRAIN_S=60 bash experiments/gpu_four.sh
set -u
OUT=${OUT:-runs/gpu_four}; R=runs/gpu_four
PRESET=${PRESET:-small}; N_DEMOS=${N_DEMOS:-512}; DEMO_BATCH=${DEMO_BATCH:-256}
STEPS=${STEPS:-4000}; BATCH=${BATCH:-256}; TRAIN_S=${TRAIN_S:-150}; LR=${LR:-3e-4}; SEED=${SEED:-0}
source experiments/gpu_lib.sh
P=$R/act_four_$PRESET
run 220 python experiments/collect_demos.py --task four --episodes $N_DEMOS --batch $DEMO_BATCH --seed $SEED \
    ${HORIZON:+--seconds $HORIZON} --out $R/demos_four
run $((TRAIN_S + 60)) python experiments/train_act.py --data $R/demos_four --out $P --preset $PRESET \
    --images --no-state --bf16 --steps $STEPS --batch $BATCH --lr $LR --ckpt-every 1000 --log-every 100 \
    --no-progress --max-seconds $TRAIN_S ${INIT_FROM:+--init-from $INIT_FROM} ${TRAIN_EXTRA:-}
python -c "from ptejax import train; train.export_policy('$P', '$R/policy_four.npz', half=True)" && \
    { [ "${SEND_POLICY:-1}" = 0 ] || split -b 15M -d $R/policy_four.npz $OUT/policy_four.npz.part; } && ls -l $OUT | tee -a $R/log.txt
[ "${EVAL:-1}" = 1 ] && run 250 python experiments/four_block.py --policy $P ${FOUR_F:---f 0 19 --sweep 15 23} --episodes 100 \
    --expert-episodes 0 --batch 400 --video-f --out $R/four_block
log done
