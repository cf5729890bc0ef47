#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): levers of the image policy (images + arm pose, no privileged
# state) side by side at the same budget, on one block (TASK=single) or four (TASK=four). One demonstration set (one program), then one image
# ACT per variant trained side by side on the one GPU for TRAIN_S s each (closed-loop f = 0 evaluations
# every EVAL_EVERY steps, eval.csv), the held-out open-loop check (with the auxiliary head's block-position
# error where there is one), and sweep_f.py at f = 0 over all four conditions for each variant's best
# checkpoint by success (four blocks: four_block.py at f = 0, 60 s episodes, no evaluations during
# training unless EVAL_EVERY_FOUR is set). Deadline-bounded, packed as it goes.
#   bash jobs/image_ablation.sh                                  # plain against the auxiliary state loss
#   VARIANTS="plain aux:--aux-state,1 shift:--aug-shift,4" bash jobs/image_ablation.sh
#   TASK=four DEMOS=200 VARIANTS="aux:--aux-state,1" bash jobs/image_ablation.sh   (four blocks: the head reads all four)
#   SIZE=128x96 COLLECT_S=300 VARIANTS="aux:--aux-state,1 aux5:--aux-state,1,--cnn-channels,16,32,64,64,64" \
#     bash jobs/image_ablation.sh          (twice the resolution per eye; a fifth stage keeps today's token count)
#   SS=4 VARIANTS="aux:--aux-state,1" bash jobs/image_ablation.sh   (4 x 4 rays a pixel, averaged: the same images' size)
#   DEMOS=1000 COLLECT_S=300 VARIANTS="aux:--aux-state,1 aux10:--aux-state,10" bash jobs/image_ablation.sh
#                                        (more layouts, a stronger localising signal: the perception probe's levers)
#   DEMOS=4 STEPS=4 BATCH=8 NPC=2 PRESET=tiny TRAIN_S=300 EVAL_EVERY=2 EVAL_EPISODES=4 EPISODES=4 HELD=4 \
#     DEADLINE=1500 OUT=/tmp/ia R=/tmp/ia/r bash jobs/image_ablation.sh                       (CPU check)
# Back in $OUT: log.txt, results.tgz (per variant: loss.csv, eval.csv, config.json, heldout.json (best checkpoint),
# heldout_last.json (last checkpoint), sweep/ or four_block/),
# image_<variant>.npz (float16 exports of the best checkpoints, when they fit the return limit).
set -u
OUT=${OUT:-runs/image_ablation_out}; R=${R:-runs/image_ablation}; PRESET=${PRESET:-small}
DEMOS=${DEMOS:-400}; DSEED=${DSEED:-0}; TRAIN_S=${TRAIN_S:-300}; STEPS=${STEPS:-40000}; BATCH=${BATCH:-256}
LR=${LR:-3e-4}; NPC=${NPC:-10}; EVAL_EVERY=${EVAL_EVERY:-2000}; EVAL_EPISODES=${EVAL_EPISODES:-32}
EPISODES=${EPISODES:-100}; HELD=${HELD:-16}; SIZE=${SIZE:-64x48}; SS=${SS:-1}; COLLECT_S=${COLLECT_S:-200}; VARIANTS=${VARIANTS:-plain aux:--aux-state,1}; TASK=${TASK:-single}
[ $TASK = four ] && { DEMO_S=${DEMO_S:-50}; EVAL_EVERY=${EVAL_EVERY_FOUR:-0}; }  # a four-block evaluation is 1,200 steps
SECONDS_ARG=${DEMO_S:+--seconds $DEMO_S}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
# Processes side by side on one GPU: each would take 75 % of its memory at start and the second fail (OOM).
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(python -c "print(round(0.9 / $(echo $VARIANTS | wc -w), 2))")}
source jobs/lib.sh
name() { echo ${1%%:*}; }
flags() { [[ $1 == *:* ]] && echo ${1#*:} | tr , ' '; true; }
best() { [ -f $R/$1/ckpt_best/ckpt.npz ] && echo $R/$1/ckpt_best || echo $R/$1/ckpt; }
ship() { [ -f $(best $1)/ckpt.npz ] && python -c \
  "from ptejax.policies import saved; saved.export('$(best $1)', '$OUT/image_$1.npz', half=True)" && log "exported $1"
  find $OUT -name 'image_*.npz' -size +15M -delete; true; }  # a base export (28 MB) cannot come back

run $COLLECT_S python experiments/collect_demos.py --task $TASK --episodes $DEMOS --batch $DEMOS --seed $DSEED $SECONDS_ARG \
    --image-size $SIZE --supersample $SS --out $R/demos
[ -f $R/demos/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
for v in $VARIANTS; do
  run $(( TRAIN_S + 60 )) python experiments/train_act.py --data $R/demos --out $R/$(name $v) --preset $PRESET --images \
      --no-state --bf16 $(flags $v) --steps $STEPS --batch $BATCH --lr $LR --steps-per-call $NPC --log-every 100 \
      --ckpt-every 1000 --eval-every $EVAL_EVERY --eval-episodes $EVAL_EPISODES --max-seconds $TRAIN_S --no-progress &
done
wait
for v in $VARIANTS; do ship $(name $v); done
run 90 python experiments/collect_demos.py --task $TASK --episodes $HELD --batch $HELD --seed $(( DSEED + 12345 )) $SECONDS_ARG \
    --image-size $SIZE --supersample $SS --out $R/held
for v in $VARIANTS; do
  n=$(name $v)
  [ -f $R/held/manifest.json ] && [ -f $(best $n)/ckpt.npz ] && run 60 python tools/heldout_l1.py --policy $(best $n) \
      --data $R/held --out $R/$n/heldout.json
done
for v in $VARIANTS; do  # the last checkpoints too: the best ones may come from different steps
  n=$(name $v)
  [ -f $R/held/manifest.json ] && [ -f $R/$n/ckpt/ckpt.npz ] && run 60 python tools/heldout_l1.py --policy $R/$n/ckpt \
      --data $R/held --out $R/$n/heldout_last.json
done
for v in $VARIANTS; do
  n=$(name $v)
  [ -f $(best $n)/ckpt.npz ] || continue
  if [ $TASK = four ]; then
    run 200 python experiments/four_block.py --policy $(best $n) --f 0 --episodes $EPISODES --seconds 60 --video-f --full \
        --out $R/$n/four_block &
  else
    run 150 python experiments/sweep_f.py --policy $(best $n) --f 0 --episodes $EPISODES --condition all --videos 0 --full \
        --out $R/$n/sweep &
  fi
done
wait
log done
