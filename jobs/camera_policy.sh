#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): one leg of the single-block camera policy (images + arm pose, no
# privileged state), then its tables. The leg is jobs/train_run.sh: the demonstrations collected from
# their seed when RUN's data folder has none, training resumed from RUN (first leg: warm-started from
# INIT, default the shipped assets/policy_image), stopped by TRAIN_DEADLINE. Then, for RUN's best
# checkpoint by closed-loop success: Table 1 (basic condition, f = 0 5 10 15 20, EPISODES each) and f = 0
# over all four conditions (ALL_EPISODES), side by side on the GPU (0: skip).
#   bash jobs/camera_policy.sh                                   # 1,000 demos (seed 0), warm start
#   DEMOS=1000 INIT= TRAIN_DEADLINE=560 EPISODES=0 ALL_EPISODES=0 bash jobs/camera_policy.sh   # from scratch, training only
#   INIT= BACKBONE=assets/probe_small/probe.npz bash jobs/camera_policy.sh       # image backbone from a perception probe
# The same command again continues the run (carry RUN back in if the machine changed: run.tgz).
# Back in $OUT: what train_run.sh returns (run.tgz, best_f16.npz.partNN), log.txt, table1/, all0/.
set -u
OUT=${OUT:-runs/camera_policy_out}; R=${R:-runs/camera_policy_log}; RUN=${RUN:-runs/camera_policy}
DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-0}; STEPS=${STEPS:-40000}; LR=${LR:-2e-4}; INIT=${INIT-assets/policy_image}; BACKBONE=${BACKBONE:-}
TRAIN_DEADLINE=${TRAIN_DEADLINE:-420}; EPISODES=${EPISODES:-100}; ALL_EPISODES=${ALL_EPISODES:-100}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
PRESET=small TASK=single EPISODES=$DEMOS DSEED=$DSEED STEPS=$STEPS LR=$LR EVAL_EVERY=2000 EVAL_EPISODES=64 \
  EXTRA="--images --no-state --aux-state 1 --collect-batch 1000 ${INIT:+--init-from $INIT} ${BACKBONE:+--init-backbone $BACKBONE}" RUN=$RUN OUT=$OUT \
  DATA=runs/demos_single_${DEMOS}_s$DSEED R=$R/train DEADLINE=$TRAIN_DEADLINE bash jobs/train_run.sh
P=$RUN/ckpt_best; [ -f $P/ckpt.npz ] || P=$RUN/ckpt
[ -f $P/ckpt.npz ] || { log "no checkpoint: stop"; exit 1; }
table1_and_all0 $P
log done
