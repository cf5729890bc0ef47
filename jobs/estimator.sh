#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): a perceive-then-act camera policy. The single-block demonstrations
# (DEMOS of seed DSEED, collected here unless DATA holds them), the camera state estimator trained on their
# frames and RESETS fresh resets (its backbone from the shipped probe), composed with the state policy
# POLICY (experiments/train_estimator.py), then for the composed policy Table 1 (basic, f = 0 5 10 15 20,
# EPISODES each) and f = 0 over all four conditions (ALL_EPISODES), side by side on the GPU (0: skip).
#   bash jobs/estimator.sh
#   TRAIN_S=120 RESETS=0 INIT= bash jobs/estimator.sh             # the estimator alone on demo frames, from scratch
# Back in $OUT: log.txt, results.tgz, estimator/ (estimator.npz, errors.json, loss.csv, policy/ckpt.npz), table1/, all0/.
set -u
OUT=${OUT:-runs/estimator_out}; R=${R:-runs/estimator_log}; DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-0}
DATA=${DATA:-runs/demos_single_${DEMOS}_s$DSEED}; RESETS=${RESETS:-8192}; STEPS=${STEPS:-40000}; BATCH=${BATCH:-128}
LR=${LR:-1e-3}; TRAIN_S=${TRAIN_S:-200}; INIT=${INIT-assets/probe_small/probe.npz}; POLICY=${POLICY:-assets/policy}
EPISODES=${EPISODES:-100}; ALL_EPISODES=${ALL_EPISODES:-200}; HELD=${HELD:-16}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
[ -f $DATA/manifest.json ] || run 300 python experiments/collect_demos.py --task single --episodes $DEMOS \
  --batch $(( DEMOS < 1000 ? DEMOS : 1000 )) --seed $DSEED --out $DATA
run $(( TRAIN_S + 150 )) python experiments/train_estimator.py --data $DATA --held $HELD --resets $RESETS \
  --steps $STEPS --batch $BATCH --lr $LR --steps-per-call 20 --max-seconds $TRAIN_S ${INIT:+--init-backbone $INIT} \
  --compose $POLICY --half --out $OUT/estimator
P=$OUT/estimator/policy
[ -f $P/ckpt.npz ] || { log "no composed policy: stop"; exit 1; }
table1_and_all0 $P
log done
