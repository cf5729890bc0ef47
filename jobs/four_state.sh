#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): the four-block state-only policy for fast studies. Demonstrations
# as one program, a small state-only ACT trained for TRAIN_S s (the wall budget includes nothing else),
# its float16 export, then four_block.py (f = 0, 19 and a sweep; the demonstrator beside) and, as time
# allows, compare_speedups.py on four blocks. Every stage is deadline-bounded and packed as it goes.
#   bash jobs/four_state.sh
#   DEMOS=4 DEMO_S=40 STEPS=4 BATCH=8 NPC=2 TRAIN_S=200 EPISODES=2 F="0" SWEEP="" CMP_EPISODES=2 \
#     CMP_METHODS="pte:f=0" EVAL_S=2 DEADLINE=1500 OUT=/tmp/fs R=/tmp/fs/r bash jobs/four_state.sh   (CPU check)
# Back in $OUT: log.txt, results.tgz (loss.csv, config.json, the evaluations' tables), four_state.npz.
set -u
OUT=${OUT:-runs/four_state_out}; R=${R:-runs/four_state}
DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-0}; DEMO_S=${DEMO_S:-50}; TRAIN_S=${TRAIN_S:-240}; STEPS=${STEPS:-30000}
BATCH=${BATCH:-256}; LR=${LR:-5e-4}; NPC=${NPC:-10}; EPISODES=${EPISODES:-100}; EVAL_S=${EVAL_S:-60}
F=${F:-0 19}; SWEEP=${SWEEP-13 16 22}; CMP_EPISODES=${CMP_EPISODES:-100}
CMP_METHODS=${CMP_METHODS:-pte:f=0 pte:f=10 pte:f=19 grip_now:f=19 adaptive:caps=grip,fmax=20 adaptive:caps=grip,fmax=24,fmin=3 chunked:n=25 naive:r=2}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
ship() { [ -f $R/act/ckpt/ckpt.npz ] && python -c \
  "from ptejax import policy; policy.export('$R/act/ckpt', '$OUT/four_state.npz', half=True)" && log "exported"; }

run 240 python experiments/collect_demos.py --task four --episodes $DEMOS --batch $DEMOS --state-only \
    --seed $DSEED --seconds $DEMO_S --out $R/demos
[ -f $R/demos/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
run $(( TRAIN_S + 60 )) python experiments/train_act.py --data $R/demos --out $R/act --preset small --state-only \
    --steps $STEPS --batch $BATCH --lr $LR --steps-per-call $NPC --log-every 100 --ckpt-every 1000 \
    --max-seconds $TRAIN_S --no-progress
ship
[ -f $OUT/four_state.npz ] || { log "no policy: stop"; exit 1; }
run 300 python experiments/four_block.py --policy $OUT/four_state.npz --f $F ${SWEEP:+--sweep $SWEEP} \
    --episodes $EPISODES --seconds $EVAL_S --video-f --full --out $R/four_block
run 300 python experiments/compare_speedups.py --policy $OUT/four_state.npz --task four --methods $CMP_METHODS \
    --episodes $CMP_EPISODES --seconds $EVAL_S --out $R/compare
log done
