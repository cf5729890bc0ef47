#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): a reset specialist for the four-block camera policy. Its reader (the
# track) reads each block once, off the reset frame, so only the reset reading matters: the shipped estimator
# is fine-tuned on TRAIN fresh resets alone (tools/estimator_resets.py --fit --init-from), both are read on
# 1,024 other resets (position and yaw), the new one is composed with the track, and four_block.py measures it
# at f = 0 over the four conditions on the seeds of SEEDS (the shipped policy's H200 rows: seed 1, 64 %),
# then the shipped policy on the episodes of OLD_SEEDS. Deadline-bounded, packed after each stage.
#   bash jobs/four_reset_estimator.sh
#   TRAIN=64 STEPS=40 EVAL_RESETS=64 FB=32 EPISODES=4 EVAL_S=4 SEEDS=1 OLD_SEEDS= DEADLINE=1500 OUT=/tmp/fr R=/tmp/fr/r bash jobs/four_reset_estimator.sh  (CPU check)
# Back in $OUT: log.txt, results.tgz (the reset reports, four_block results), estimator.npz (the new one, float16).
set -u
OUT=${OUT:-runs/four_reset_out}; R=${R:-runs/four_reset}; EST=${EST:-assets/policy_four_camera/estimator.npz}
TRAIN=${TRAIN:-65536}; STEPS=${STEPS:-40000}; BATCH=${BATCH:-128}; LR=${LR:-2e-4}; FIT_S=${FIT_S:-150}
EPISODES=${EPISODES:-200}; EVAL_S=${EVAL_S:-60}; SEEDS=${SEEDS:-1 0}; OLD_SEEDS=${OLD_SEEDS-0}; FB=${FB:-256}; EVAL_RESETS=${EVAL_RESETS:-1024}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
pack_estimator() { cp $R/estimator.npz $OUT/ 2>/dev/null; true; }
PACK_EXTRA=pack_estimator
source jobs/lib.sh
four() {  # four POLICY SEED OUT
  [ -f $3/results.json ] || run 200 python experiments/four_block.py --policy $1 --f 0 --sweep --episodes $EPISODES \
    --seconds $EVAL_S --seed $2 --expert-episodes 0 --video-f --full --out $3; }
[ -f $R/old_resets.json ] || run 100 python tools/estimator_resets.py --estimator $EST --resets $EVAL_RESETS --frames-batch $FB --out $R/old_resets.json
[ -f $R/new_resets.json ] || run $(( FIT_S + 150 )) python tools/estimator_resets.py --fit $STEPS --init-from $EST \
  --train-resets $TRAIN --batch $BATCH --lr $LR --max-seconds $FIT_S --frames-batch $FB --save $R/estimator_f32.npz \
  --resets $EVAL_RESETS --out $R/new_resets.json
[ -f $R/estimator_f32.npz ] || { log "no estimator: stop"; exit 1; }
[ -f $R/policy/ckpt.npz ] || python -c "
from ptejax.policies import estimator, saved, track
params, cfg, norm, meta = estimator.load('$R/estimator_f32.npz')
estimator.save('$R/estimator.npz', params, cfg, norm, meta['report'], half=True)
saved.compose('assets/policy_four_state', '$R/estimator_f32.npz', '$R/policy/ckpt.npz', half=True, tracking=track.TrackConfig())"
pack
for s in $SEEDS; do four $R/policy $s $R/new_seed$s; done
for s in $OLD_SEEDS; do four assets/policy_four_camera $s $R/old_seed$s; done
log done
