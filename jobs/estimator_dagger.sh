#!/usr/bin/env bash
# Device job (one or more GPU calls of < 10 min; a later call on the same machine resumes): DAgger for the
# camera state estimator. Demonstrations (DEMOS teleoperator-like of seed 0, CLASSIC of the classic
# demonstrator, seed 1, the one the state policy learned from), then ITERS rounds of: the composed policy
# (state policy POLICY reading estimator i) rolls out ONPOLICY episodes whose frames and true states are
# recorded (experiments/collect_onpolicy.py, seed 100 + i), estimator i+1 is trained from estimator i on
# every frame so far (the newest on-policy set's last HELD episodes held out), composed, and measured at
# f = 0 over the four conditions (ALL_EPISODES). Round 0 also records the state policy's own episodes.
#   bash jobs/estimator_dagger.sh
# Back in $OUT: log.txt, results.tgz (errors, loss, sweeps), est_<i>.npz (each estimator, 0.75 MB).
set -u
OUT=${OUT:-runs/dagger_out}; R=${R:-runs/dagger}; DEMOS=${DEMOS:-1000}; CLASSIC=${CLASSIC:-400}
EST0=${EST0:-assets/estimator_single/estimator.npz}; POLICY=${POLICY:-assets/policy}; ITERS=${ITERS:-3}
ONPOLICY=${ONPOLICY:-256}; STATE_EPS=${STATE_EPS:-256}; RESETS=${RESETS:-8192}; STEPS=${STEPS:-30000}
TRAIN_S=${TRAIN_S:-100}; HELD=${HELD:-16}; ALL_EPISODES=${ALL_EPISODES:-200}; EPISODES=${EPISODES:-100}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
pack_estimators() { cp $R/est_*.npz $OUT/ 2>/dev/null; true; }
PACK_EXTRA=pack_estimators
source jobs/lib.sh
D=runs/demos_single_${DEMOS}_s0; DC=runs/demos_single_classic_${CLASSIC}_s1
[ -f $D/manifest.json ] || run 200 python experiments/collect_demos.py --task single --episodes $DEMOS --batch 500 --seed 0 --out $D
[ -f $DC/manifest.json ] || run 150 python experiments/collect_demos.py --task single --demonstrator classic \
  --episodes $CLASSIC --batch $CLASSIC --seed 1 --out $DC
[ -f $R/est_0.npz ] || cp $EST0 $R/est_0.npz
[ -f $R/onpolicy_state/manifest.json ] || run 150 python experiments/collect_onpolicy.py --policy $POLICY --image-size 64x48 \
  --episodes $STATE_EPS --batch $STATE_EPS --seed 99 --out $R/onpolicy_state
sets="$R/onpolicy_state $DC $D"
for i in $(seq 0 $(( ITERS - 1 ))); do
  j=$(( i + 1 ))
  [ -f $R/policy_$i/ckpt.npz ] || python -c "from ptejax import policy; policy.compose('$POLICY', '$R/est_$i.npz', '$R/policy_$i/ckpt.npz')"
  [ -f $R/onpolicy_$i/manifest.json ] || run 200 python experiments/collect_onpolicy.py --policy $R/policy_$i \
    --episodes $ONPOLICY --batch $ONPOLICY --seed $(( 100 + i )) --out $R/onpolicy_$i
  [ -f $R/onpolicy_$i/manifest.json ] || { log "no on-policy frames of round $i: stop"; exit 1; }
  sets="$sets $R/onpolicy_$i"
  if [ ! -f $R/est_$j.npz ]; then
    run $(( TRAIN_S + 150 )) python experiments/train_estimator.py --data $sets --held $HELD --resets $RESETS \
      --steps $STEPS --batch 128 --lr 5e-4 --steps-per-call 20 --max-seconds $TRAIN_S --init-from $R/est_$i.npz \
      --compose $POLICY --out $R/train_$j
    [ -f $R/train_$j/estimator.npz ] || { log "round $j trained nothing: stop"; exit 1; }
    cp $R/train_$j/estimator.npz $R/est_$j.npz; cp -r $R/train_$j/policy $R/policy_$j
  fi
  [ -f $R/all0_$j/results.json ] || run 200 python experiments/sweep_f.py --policy $R/policy_$j --f 0 \
    --episodes $ALL_EPISODES --condition all --videos 0 --full --out $R/all0_$j
done
[ -f $R/table1/results.json ] || run 250 python experiments/sweep_f.py --policy $R/policy_$ITERS --f 0 5 10 15 20 \
  --episodes $EPISODES --condition basic --videos 0 --full --out $R/table1
log done
