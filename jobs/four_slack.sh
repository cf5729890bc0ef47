#!/usr/bin/env bash
# Device job (one call, < 9.5 min): four blocks with more slack at the same mean task time. DEMOS state-only
# demonstrations of a demonstrator whose median grasp/release dwell is DWELL s, moving at SPEED (the equal-time
# speed of results/slack/cpu_equal_time_four_2026-12-24/equal_time_four.json: 0.6 s -> 0.4728 m/s, the largest dwell
# whose moves stay under the controller's 1 m/s), the four-block state policy continued on them (block tokens,
# warm start from assets/policy_four_state, best checkpoint by closed-loop success), exported, composed with the
# shipped four-block estimator and its track, and four_block.py at F (with the default teleoperator-like
# demonstrator on the same resets for the speed-up), evaluation seed SEED.
#   carry: [".whl"];  R=results/four_slack OUT=$OUT bash jobs/four_slack.sh
#   DEMOS=4 DEMO_S=30 STEPS=20 BATCH=8 TRAIN_S=30 EVAL_EVERY=10 EVAL_EPISODES=4 EPISODES=2 F="0" EXPERT=2 EVAL_S=3 \
#     SLACK=900 DEADLINE=5000 OUT=/tmp/fsl R=/tmp/fsl/r bash jobs/four_slack.sh   (CPU check)
set -uo pipefail
R=${R:-results/four_slack}; . jobs/lib.sh
DWELL=${DWELL:-0.6}; SPEED=${SPEED:-0.4728}; DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-5}; DEMO_S=${DEMO_S:-50}
STEPS=${STEPS:-20000}; BATCH=${BATCH:-256}; TRAIN_S=${TRAIN_S:-200}; EVAL_EVERY=${EVAL_EVERY:-5000}
EVAL_EPISODES=${EVAL_EPISODES:-64}; EPISODES=${EPISODES:-100}; F=${F:-0 10 13 16 19}; EXPERT=${EXPERT:-$EPISODES}
EVAL_S=${EVAL_S:-60}; SEED=${SEED:-0}; SLACK=${SLACK:-0}
[ -f $R/demos/manifest.json ] || run $(( 200 + SLACK )) python experiments/collect_demos.py --task four --episodes $DEMOS --batch $DEMOS --state-only \
  --seed $DSEED --seconds $DEMO_S --grasp-dwell $DWELL --release-dwell $DWELL --speed $SPEED --out $R/demos
[ -f $R/demos/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
run $(( TRAIN_S + 60 + SLACK )) python experiments/train_act.py --data $R/demos --out $R/train --preset small --state-only \
  --block-tokens --init-from assets/policy_four_state --steps $STEPS --batch $BATCH --lr 3e-4 --steps-per-call 10 \
  --log-every 100 --ckpt-every 1000 --eval-every $EVAL_EVERY --eval-episodes $EVAL_EPISODES --eval-seconds $EVAL_S \
  --max-seconds $TRAIN_S --no-progress
best=$R/train/ckpt_best; [ -f $best/ckpt.npz ] || best=$R/train/ckpt
[ -f $best/ckpt.npz ] || { log "no checkpoint: stop"; exit 1; }
python -c "from ptejax.policies import saved, track
saved.export('$best', '$OUT/four_state_slack.npz', half=True)
saved.compose('$OUT/four_state_slack.npz', 'assets/policy_four_camera/estimator.npz', '$OUT/four_camera_slack.npz',
              half=True, tracking=track.TrackConfig())" 2>&1 | tee -a $R/log.txt
run $(( 330 + SLACK )) python experiments/four_block.py --policy $OUT/four_camera_slack.npz --f $F --sweep --episodes $EPISODES \
  --batch 512 --seconds $EVAL_S --seed $SEED --expert-episodes $EXPERT --video-f --full --out $R/four_block
log done
