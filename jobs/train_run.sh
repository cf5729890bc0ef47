#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): one leg of a training run that spans jobs. The SAME command every
# leg: experiments/train_act.py --collect ... --resume --max-seconds (its docstring). The dataset is
# regenerated from its seeds on the device (DATA need not travel; the resume checks its fingerprint);
# the run folder RUN must: carry it in for the next leg (first leg: none, the run starts afresh).
#   PRESET=small TASK=single EPISODES=400 DSEED=0 STEPS=20000 RUN=runs/act_small bash jobs/train_run.sh
#   then: tar xzf $files_at/run.tgz -C runs/   and carry runs/act_small in the next call.
# Back in $OUT: log.txt, results.tgz (the log), run.tgz (RUN: loss.csv, eval.csv, config.json, loss.png, and
# ckpt/ + ckpt_best/ when they fit the 16 MiB a returned file may hold), best_f16.npz.partNN (ckpt_best as a
# float16 export, in 15 MiB parts: `cat best_f16.npz.part* > best.npz`). The full state is 12 bytes a
# parameter (params + Adam moments): ~12 MB for small, ~170 MB for base: a base run cannot come back
# through the device's 64 MiB limit, so it must finish within one call (its best policy still returns).
set -u
OUT=${OUT:-runs/train_run}; R=${R:-runs/train_run_log}; RUN=${RUN:-runs/act}; DATA=${DATA:-runs/demos_${TASK:-single}}
TASK=${TASK:-single}; EPISODES=${EPISODES:-400}; DSEED=${DSEED:-0}; PRESET=${PRESET:-small}; STEPS=${STEPS:-20000}
BATCH=${BATCH:-256}; LR=${LR:-1e-4}; NPC=${NPC:-10}; LOG_EVERY=${LOG_EVERY:-100}; CKPT_EVERY=${CKPT_EVERY:-1000}
EVAL_EVERY=${EVAL_EVERY:-1000}; EVAL_EPISODES=${EVAL_EPISODES:-32}; EXTRA=${EXTRA:-}; DEADLINE=${DEADLINE:-570}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
pack_run() {  # RUN as run.tgz (checkpoints only if each fits a returned file) and ckpt_best as float16 parts
  local big=$(find $RUN -name '*.npz' -size +15M 2>/dev/null)
  [ -n "$big" ] && log "too big to return (left out of run.tgz): $big"
  tar czf $OUT/run.tgz -C $(dirname $RUN) $(for f in $big; do echo --exclude=$(basename $RUN)/${f#$RUN/}; done) \
    $(basename $RUN) 2>/dev/null
  if [ -f $RUN/ckpt_best/ckpt.npz ]; then
    python -c "from ptejax.policies import saved; saved.export('$RUN/ckpt_best', '$R/best_f16.npz', half=True)" &&
      split -b 15m -d $R/best_f16.npz $OUT/best_f16.npz.part
  fi
}
BUDGET=$(( DEADLINE - ($(date +%s) - T0) - 50 ))  # 50 s for the last checkpoint, the export and the packing
run $(( BUDGET + 40 )) python experiments/train_act.py --data $DATA --collect $TASK $EPISODES $DSEED --out $RUN \
  --preset $PRESET --bf16 --steps $STEPS --batch $BATCH --lr $LR --steps-per-call $NPC --log-every $LOG_EVERY \
  --ckpt-every $CKPT_EVERY --eval-every $EVAL_EVERY --eval-episodes $EVAL_EPISODES --max-seconds $BUDGET \
  --resume --no-progress $EXTRA
pack_run
log done
