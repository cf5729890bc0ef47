#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): the four-block state-only policy for fast studies. Demonstrations
# as one program, then one small state-only ACT per variant trained side by side for TRAIN_S s each, their
# float16 exports, the open-loop start check (tools/heldout_l1.py on held-out demos) and four_block.py
# (f = 0, 19 and a sweep), and, as time allows, compare_speedups.py with the first variant. Every stage is
# deadline-bounded and packed as it goes.
#   bash jobs/four_state.sh
#   VARIANTS="one blocks:--block-tokens" bash jobs/four_state.sh      (one state token against one per block)
#   DEMOS=2000 INIT=assets/policy_four_state LR=3e-4 VARIANTS="blocks:--block-tokens,--eval-every,10000" \
#     HELD=0 CMP_EPISODES=0 bash jobs/four_state.sh   (continue the shipped policy on more demos; best by success)
#   DEMOS=4 DEMO_S=40 STEPS=4 BATCH=8 NPC=2 TRAIN_S=200 EPISODES=2 F="0" SWEEP="" CMP_EPISODES=2 HELD=2 \
#     CMP_METHODS="pte:f=0" EVAL_S=2 DEADLINE=1500 OUT=/tmp/fs R=/tmp/fs/r bash jobs/four_state.sh   (CPU check)
# Each stage is skipped when its output is there, so a second call on the same machine resumes.
# Back in $OUT: log.txt, results.tgz (per variant: loss.csv, config.json, start.json, the evaluations' tables),
# four_state_<variant>.npz (the best checkpoint by closed-loop success when --eval-every is among the flags).
set -u
OUT=${OUT:-runs/four_state_out}; R=${R:-runs/four_state}
DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-0}; DEMO_S=${DEMO_S:-50}; TRAIN_S=${TRAIN_S:-240}; STEPS=${STEPS:-30000}
BATCH=${BATCH:-256}; LR=${LR:-5e-4}; NPC=${NPC:-10}; INIT=${INIT:-}; EVAL_EPISODES=${EVAL_EPISODES:-100}; EPISODES=${EPISODES:-100}; EVAL_S=${EVAL_S:-60}; HELD=${HELD:-32}
F=${F:-0 19}; SWEEP=${SWEEP-13 16 22}; CMP_EPISODES=${CMP_EPISODES:-100}; VARIANTS=${VARIANTS:-one}
CMP_METHODS=${CMP_METHODS:-pte:f=0 pte:f=10 pte:f=19 grip_now:f=19 adaptive:caps=grip,fmax=20 adaptive:caps=grip,fmax=24,fmin=3 chunked:n=25 naive:r=2}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
# Processes side by side on one GPU: each would take 75 % of its memory at start and the second fail (OOM).
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.3}
source jobs/lib.sh
name() { echo ${1%%:*}; }
flags() { [[ $1 == *:* ]] && echo ${1#*:} | tr , ' '; true; }
ship() { local c=$R/$1/ckpt_best; [ -f $c/ckpt.npz ] || c=$R/$1/ckpt; [ -f $c/ckpt.npz ] && python -c \
  "from ptejax.policies import saved; saved.export('$c', '$OUT/four_state_$1.npz', half=True)" && log "exported $c"; }

[ -f $R/demos/manifest.json ] || run 240 python experiments/collect_demos.py --task four --episodes $DEMOS --batch $(( DEMOS < 1000 ? DEMOS : 1000 )) --state-only \
    --seed $DSEED --seconds $DEMO_S --out $R/demos
[ -f $R/demos/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
for v in $VARIANTS; do  # side by side on the one GPU: the small models leave it mostly idle
  [ -f $OUT/four_state_$(name $v).npz ] || run $(( TRAIN_S + 60 )) python experiments/train_act.py --data $R/demos --out $R/$(name $v) --preset small \
      --state-only $(flags $v) --steps $STEPS --batch $BATCH --lr $LR --steps-per-call $NPC --log-every 100 \
      --ckpt-every 1000 --max-seconds $TRAIN_S ${INIT:+--init-from $INIT} --eval-episodes $EVAL_EPISODES \
      --eval-seconds $EVAL_S --resume --no-progress &
done
wait
for v in $VARIANTS; do [ -f $OUT/four_state_$(name $v).npz ] || ship $(name $v); done
ls $OUT/four_state_*.npz >/dev/null 2>&1 || { log "no policy: stop"; exit 1; }
[ $HELD -gt 0 ] && run 120 python experiments/collect_demos.py --task four --episodes $HELD --batch $HELD --state-only \
    --seed $(( DSEED + 12345 )) --seconds $DEMO_S --out $R/held
for v in $VARIANTS; do
  n=$(name $v)
  [ -f $R/held/manifest.json ] && [ $HELD -gt 0 ] && run 60 python tools/heldout_l1.py --policy $OUT/four_state_$n.npz --data $R/held \
      --first-seconds 2.5 --out $R/$n/start.json
  [ -f $R/$n/four_block/results.json ] || run 300 python experiments/four_block.py --policy $OUT/four_state_$n.npz --f $F ${SWEEP:+--sweep $SWEEP} \
      --episodes $EPISODES --seconds $EVAL_S ${EXPERT_EPISODES:+--expert-episodes $EXPERT_EPISODES} --video-f --full \
      --out $R/$n/four_block &
done
wait
first=$(name ${VARIANTS%% *})
[ $CMP_EPISODES -gt 0 ] && run 300 python experiments/compare_speedups.py --policy $OUT/four_state_$first.npz --task four --methods $CMP_METHODS \
    --episodes $CMP_EPISODES --seconds $EVAL_S --out $R/$first/compare
log done
