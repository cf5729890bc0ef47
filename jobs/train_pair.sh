#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): the base image run, new train step against the old, at the same
# wall time in one call: one dataset (collected in the first leg), then a jobs/train_run.sh leg per step,
# each with closed-loop evaluations (eval.csv), then tools/compare_runs.py (curves against training time,
# evaluations excluded). The first leg's DEADLINE includes the collection (COLLECT_S s).
#   TRAIN_S=170 bash jobs/train_pair.sh
# Back in $OUT: new/ and old/ (train_run.sh's log.txt, results.tgz, run.tgz), compare.png, compare.json.
set -u
OUT=${OUT:-runs/train_pair}; TRAIN_S=${TRAIN_S:-170}; COLLECT_S=${COLLECT_S:-100}
export PRESET=${PRESET:-base} TASK=single EPISODES=${EPISODES:-400} DSEED=${DSEED:-0} STEPS=40000
export EVAL_EVERY=${EVAL_EVERY:-1000} EVAL_EPISODES=${EVAL_EPISODES:-32} DATA=runs/demos_pair
COMMON="--images --no-state --collect-batch $EPISODES"
O=$OUT; OUT=$O/new R=runs/pair_log_new RUN=runs/pair_new NPC=10 DEADLINE=$(( TRAIN_S + COLLECT_S + 60 )) \
  EXTRA="$COMMON --step fused" bash jobs/train_run.sh
OUT=$O/old R=runs/pair_log_old RUN=runs/pair_old NPC=1 DEADLINE=$(( TRAIN_S + 60 )) \
  EXTRA="$COMMON --step reference" bash jobs/train_run.sh
rm -f $O/*/best_f16.npz.part*  # short runs' policies: not worth the return size
python tools/compare_runs.py runs/pair_new runs/pair_old --labels "new step" "old step" --out $O/compare.png \
  > $O/compare.json 2>/dev/null; cat $O/compare.json
