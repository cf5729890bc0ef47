#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): a shipped four-block policy evaluated without retraining: four_block.py
# (f = 0, 5, 10, 19 and a sweep around 19, with the demonstrator's row and the failure breakdown) as one
# program, then compare_speedups.py --task four (PTE, grip_now, adaptive, chunked, naive) on the same
# episode keys. Deadline-bounded, packed after each stage.
#   bash jobs/four_eval.sh                                   # assets/policy_four_state, 100 episodes a setting
#   POLICY=P EPISODES=4 EVAL_S=4 F="0" SWEEP="" EXPERT=0 VIDEO_F="" METHODS="pte:f=0" DEADLINE=900 OUT=/tmp/fe R=/tmp/fe/r bash jobs/four_eval.sh
# Back in $OUT: log.txt, results.tgz (four_block/ and compare/: results.json, table.csv, episodes.csv, plots).
set -u
OUT=${OUT:-runs/four_eval_out}; R=${R:-runs/four_eval}; POLICY=${POLICY:-assets/policy_four_state}
EPISODES=${EPISODES:-100}; EVAL_S=${EVAL_S:-60}; SEED=${SEED:-0}; F=${F:-0 5 10 19}; SWEEP=${SWEEP-13 16 22}
EXPERT=${EXPERT:-$EPISODES}; VIDEO_F=${VIDEO_F-0 10}  # the demonstrator's episodes; the f of the videos (none: "")
METHODS=${METHODS:-pte:f=0 pte:f=10 pte:f=19 grip_now:f=10 adaptive:caps=grip,fmax=10 adaptive:caps=grip,fmax=20 chunked:n=25 naive:r=2}
STAGES=${STAGES:-four compare}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
n_f=$(( $(echo $F $SWEEP | wc -w) * EPISODES ))
for stage in $STAGES; do
  case $stage in
    four) run 330 python experiments/four_block.py --policy $POLICY --f $F ${SWEEP:+--sweep $SWEEP} --episodes $EPISODES \
            --batch $n_f --seconds $EVAL_S --seed $SEED --expert-episodes $EXPERT --video-f $VIDEO_F --full --out $R/four_block ;;
    compare) run 330 python experiments/compare_speedups.py --policy $POLICY --task four --condition all --methods $METHODS \
            --episodes $EPISODES --seconds $EVAL_S --seed $SEED --out $R/compare ;;
    *) log "unknown stage $stage (allowed: four compare)" ;;
  esac
done
log done
