#!/usr/bin/env bash
# Device job (one GPU call, < 5 min): a single-block state policy trained longer on more demonstrations of
# the classic demonstrator (the one assets/policy learned from), then composed with the shipped camera
# estimator (assets/policy_camera/estimator.npz) and both measured at f = 0 over the four conditions on
# the same episodes as the shipped policies (ALL_EPISODES, seed 0). Checkpoints are chosen by closed-loop
# success (train_act.py --eval-every).
#   bash jobs/state_single.sh
#   DEMOS=8 STEPS=20 EVAL_EVERY=10 EVAL_EPISODES=4 ALL_EPISODES=4 TRAIN_S=300 SLACK=400 DEADLINE=2000 \
#     OUT=/tmp/ss R=/tmp/ss/r bash jobs/state_single.sh   (CPU check)
# Back in $OUT: log.txt, results.tgz (loss.csv, eval.csv, the sweeps), state_single.npz (the best checkpoint).
set -u
OUT=${OUT:-runs/state_single_out}; R=${R:-runs/state_single}; DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-3}
STEPS=${STEPS:-20000}; BATCH=${BATCH:-256}; LR=${LR:-5e-4}; TRAIN_S=${TRAIN_S:-100}; EVAL_EVERY=${EVAL_EVERY:-2000}
EVAL_EPISODES=${EVAL_EPISODES:-64}; ALL_EPISODES=${ALL_EPISODES:-200}; SLACK=${SLACK:-40}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
[ -f $R/demos/manifest.json ] || run 100 python experiments/collect_demos.py --task single --demonstrator classic --episodes $DEMOS --batch $DEMOS \
  --state-only --seed $DSEED --out $R/demos
[ -f $R/demos/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
run $(( TRAIN_S + SLACK )) python experiments/train_act.py --data $R/demos --out $R/train --preset small --state-only \
  --steps $STEPS --batch $BATCH --lr $LR --steps-per-call 10 --log-every 100 --ckpt-every 1000 \
  --eval-every $EVAL_EVERY --eval-episodes $EVAL_EPISODES --max-seconds $TRAIN_S --no-progress
best=$R/train/ckpt_best; [ -f $best/ckpt.npz ] || best=$R/train/ckpt
[ -f $best/ckpt.npz ] || { log "no checkpoint: stop"; exit 1; }
log "using $best"
python -c "from ptejax.policies import saved; saved.export('$best', '$OUT/state_single.npz')
policy.compose('$OUT/state_single.npz', 'assets/policy_camera/estimator.npz', '$R/composed/ckpt.npz')"
run $(( 80 + SLACK )) python experiments/sweep_f.py --policy $R/composed --f 0 --episodes $ALL_EPISODES --condition all \
  --videos 0 --full --out $R/composed_all0
run $(( 60 + SLACK )) python experiments/sweep_f.py --policy $OUT/state_single.npz --f 0 --episodes $ALL_EPISODES --condition all \
  --videos 0 --full --out $R/state_all0
log done
