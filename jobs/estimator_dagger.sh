#!/usr/bin/env bash
# Device job (one or more GPU calls of < 10 min; a later call on the same machine resumes): DAgger for the
# camera state estimator. Demonstrations (DEMOS teleoperator-like of seed 0; single block: also CLASSIC of
# the classic demonstrator, seed 1, the one assets/policy learned from), then ITERS rounds of: the composed
# policy (state policy POLICY reading estimator i) rolls out ONPOLICY episodes whose frames and true states
# are recorded (experiments/collect_onpolicy.py, seed 100 + i), estimator i+1 is trained from estimator i on
# every frame so far (the newest on-policy set's last HELD episodes held out), composed, and measured at
# f = 0 over the four conditions (ALL_EPISODES; sweep_f.py, or four_block.py for TASK=four). Round 0 also
# records the state policy's own episodes; with EST0 empty, estimator 0 is first trained on those frames.
#   bash jobs/estimator_dagger.sh
#   TASK=four bash jobs/estimator_dagger.sh      # assets/policy_four_state; every EVERY-th frame of 60 s episodes
#   TASK=four DEMOS=0 STATE_EPS=320 ITERS=2 bash jobs/estimator_dagger.sh   # no demonstrations: the state policy's own
#                                                episodes (over calls on one warm machine; ~0.45 s an episode on an H200)
#   TASK=four DEMOS=0 STATE_EPS=1280 POSED=16384 ITERS=2 bash jobs/estimator_dagger.sh   # the next four-block run:
#                                                more episode scenes, and resets with the arms posed (RESULTS.md)
#   TASK=four DEMOS=4 DEMO_S=50 ONPOLICY=4 STATE_EPS=4 RESETS=8 STEPS=4 HELD=1 ALL_EPISODES=4 ITERS=1 EP_S=3 BATCH=8 NPC=1 SLACK=900 \
#     DEADLINE=5000 OUT=/tmp/dg R=/tmp/dg/r bash jobs/estimator_dagger.sh   (CPU check)
# STATE_CHUNK: the state policy's episodes a collection (seeds 99, 1099, ...; 640 take ~300 s on an H200).
# OBATCH: on-policy episodes a batch (480 at once ran an H100 out of memory, a 29.9 GiB allocation; 160 take 70 s).
# PURPOSE / SELECT_SEED (single block): whose resets each round is measured on, select (default: apart from every
#   evaluation seed, so the round chosen on them leaves the evaluation seeds clean) or eval. MEASURE0=0: round 0
#   (the starting estimator) is not measured; TABLE1=0: no Table 1 of the last round; ROUNDS_MEASURED=0: no round
#   is measured here (the estimators come back: measure them elsewhere, or call again without it on the warm machine).
# HIDDEN: the estimator readout's hidden units (0: linear). KEYPOINTS: K spatial-softmax keypoints an eye
#   read instead of the flattened grid (0: the grid; ptejax/nn/keypoints.py). POS_STD: one normalisation scale (m) for block positions.
# POSED: more resets with the arms posed at random about home (on four blocks, for untouched blocks with the arms
#   elsewhere in view: 29 mm against 75 mm from plain resets alone, dev CPU); 0 by default, not yet run on a GPU.
#   ONLY_DATA=1 stops once the demonstrations and the state policy's episodes are made (a call of their own).
# Back in $OUT: log.txt, results.tgz (errors, loss, sweeps), est_<i>.npz (each estimator: 0.75 MB, ~10 MB with 512 hidden units).
set -u
TASK=${TASK:-single}; OUT=${OUT:-runs/dagger_${TASK}_out}; R=${R:-runs/dagger_$TASK}
if [ $TASK = four ]; then
  POLICY=${POLICY:-assets/policy_four_state}; EST0=${EST0-}; DEMOS=${DEMOS:-200}; CLASSIC=0; DEMO_S=${DEMO_S:-50}
  EVERY=${EVERY:-4}; EP_S=${EP_S:-60}; ONPOLICY=${ONPOLICY:-128}; STATE_EPS=${STATE_EPS:-128}
  ALL_EPISODES=${ALL_EPISODES:-100}; HELD=${HELD:-8}
  # A hidden readout and one position scale: on four blocks at rest each read closer (dev CPU, RESULTS.md).
  # 20,000 steps at batch 128: 57 s on an H200 (loss 0.051); a 91,000-step schedule diverged at step ~22,000.
  HIDDEN=${HIDDEN:-512}; POS_STD=${POS_STD-0.05}; STEPS=${STEPS:-20000}; TRAIN_S=${TRAIN_S:-150}
  # More layouts: on resets alone 4,096 / 8,192 / 16,384 of them read 6.5 / 5.5 / 4.3 mm (dev CPU, RESULTS.md).
  RESETS=${RESETS:-32768}
else
  POLICY=${POLICY:-assets/policy}; EST0=${EST0-assets/estimator_single/estimator.npz}; DEMOS=${DEMOS:-1000}
  CLASSIC=${CLASSIC:-400}; DEMO_S=${DEMO_S:-}; EVERY=${EVERY:-1}; EP_S=${EP_S:-}; ONPOLICY=${ONPOLICY:-256}
  STATE_EPS=${STATE_EPS:-256}; ALL_EPISODES=${ALL_EPISODES:-200}; HELD=${HELD:-16}
fi
PURPOSE=${PURPOSE:-select}; SELECT_SEED=${SELECT_SEED:-0}; POSED=${POSED:-0}; KEYPOINTS=${KEYPOINTS:-0}; ITERS=${ITERS:-3}; RESETS=${RESETS:-8192}; STEPS=${STEPS:-30000}; TRAIN_S=${TRAIN_S:-100}; SLACK=${SLACK:-150}
BATCH=${BATCH:-128}; HIDDEN=${HIDDEN:-0}; POS_STD=${POS_STD-}; OBATCH=${OBATCH:-160}; STATE_CHUNK=${STATE_CHUNK:-640}; NPC=${NPC:-20}; IMAGE_SIZE=${IMAGE_SIZE:-64x48}
EPISODES=${EPISODES:-100}; TABLE1=${TABLE1:-1}; MEASURE0=${MEASURE0:-1}; PROBE=${PROBE:-assets/probe_small/probe.npz}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
pack_estimators() { cp $R/est_*.npz $OUT/ 2>/dev/null; true; }
PACK_EXTRA=pack_estimators
source jobs/lib.sh
D=runs/demos_${TASK}_${DEMOS}_s0; DC=runs/demos_${TASK}_classic_${CLASSIC}_s1
onpolicy() {  # onpolicy POLICY EPISODES SEED OUT [flags]
  [ -f $4/manifest.json ] || run $(( 50 + SLACK + $2 / 2 )) python experiments/collect_onpolicy.py --policy $1 --episodes $2 \
    --batch $(( $2 < OBATCH ? $2 : OBATCH )) --seed $3 --every $EVERY ${EP_S:+--seconds $EP_S} --out $4 "${@:5}"; }
train() {  # train OUT INIT_FLAGS...: the estimator on every set so far (not begun unless its whole limit is left)
  fits $(( TRAIN_S + SLACK )) || { log "the estimator's training does not fit before the deadline: next call"; exit 0; }
  run $(( TRAIN_S + SLACK )) python experiments/train_estimator.py --data $sets --held $HELD --resets $RESETS --posed-resets $POSED \
    --every $EVERY --steps $STEPS --batch $BATCH --lr 5e-4 --steps-per-call $NPC --max-seconds $TRAIN_S --hidden $HIDDEN --keypoints $KEYPOINTS ${POS_STD:+--position-std $POS_STD} "${@:2}" \
    --compose $POLICY --out $1; }
measure() {  # measure POLICY OUT: f = 0 over the four conditions (ROUNDS_MEASURED=0: left for later, e.g. the CPU)
  [ -f $2/results.json ] || [ "${ROUNDS_MEASURED:-1}" = 0 ] && return
  if [ $TASK = four ]; then run $(( 100 + SLACK )) python experiments/four_block.py --policy $1 --f 0 --sweep \
      --episodes $ALL_EPISODES --batch $ALL_EPISODES --expert-episodes 0 ${EP_S:+--seconds $EP_S} --video-f --full --out $2
  else run $(( 50 + SLACK )) python experiments/sweep_f.py --policy $1 --f 0 --episodes $ALL_EPISODES \
      --condition all --videos 0 --full --purpose $PURPOSE --seed $SELECT_SEED --out $2; fi; }
[ $DEMOS -eq 0 ] || [ -f $D/manifest.json ] || run $(( 100 + SLACK )) python experiments/collect_demos.py --task $TASK --episodes $DEMOS \
  --batch $(( DEMOS < 500 ? DEMOS : 500 )) --seed 0 ${DEMO_S:+--seconds $DEMO_S} --out $D
[ $CLASSIC -gt 0 ] && { [ -f $DC/manifest.json ] || run $(( 50 + SLACK )) python experiments/collect_demos.py \
  --task $TASK --demonstrator classic --episodes $CLASSIC --batch $CLASSIC --seed 1 --out $DC; }
[ $DEMOS -eq 0 ] || [ -f $D/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
hw=$IMAGE_SIZE; [ $DEMOS -eq 0 ] || \
  hw=$(python -c "import json; c = json.load(open('$D/manifest.json'))['config']; print('%dx%d' % tuple(c['image_hw'][::-1]))")
state_sets=""  # the state policy's episodes, STATE_CHUNK a collection (each one a call's work at most)
for k in $(seq 0 $(( (STATE_EPS - 1) / STATE_CHUNK ))); do
  n=$(( STATE_EPS - k * STATE_CHUNK )); [ $n -gt $STATE_CHUNK ] && n=$STATE_CHUNK
  d=$R/onpolicy_state$( [ $k -gt 0 ] && echo _$k ); state_sets="$state_sets $d"
  onpolicy $POLICY $n $(( 99 + 1000 * k )) $d --image-size $hw
done
for d in $state_sets; do [ -f $d/manifest.json ] || { log "$d not made yet (deadline): stop"; exit 0; }; done
[ "${ONLY_DATA:-0}" = 1 ] && { log "ONLY_DATA=1: the data is made, stop"; exit 0; }
sets="$state_sets $( [ $CLASSIC -gt 0 ] && echo $DC ) $( [ $DEMOS -gt 0 ] && echo $D )"
if [ ! -f $R/est_0.npz ]; then
  if [ -n "$EST0" ]; then cp $EST0 $R/est_0.npz
  else train $R/train_0 --init-backbone $PROBE; cp $R/train_0/estimator.npz $R/est_0.npz 2>/dev/null
       [ -f $R/est_0.npz ] || { log "round 0 trained nothing: stop"; exit 1; }; fi
fi
for i in $(seq 0 $(( ITERS - 1 ))); do
  j=$(( i + 1 ))
  [ -f $R/policy_$i/ckpt.npz ] || python -c "from ptejax.policies import saved; saved.compose('$POLICY', '$R/est_$i.npz', '$R/policy_$i/ckpt.npz')"
  [ $i -eq 0 ] && [ $MEASURE0 = 1 ] && measure $R/policy_0 $R/all0_0
  onpolicy $R/policy_$i $ONPOLICY $(( 100 + i )) $R/onpolicy_$i
  [ -f $R/onpolicy_$i/manifest.json ] || { log "no on-policy frames of round $i: stop"; exit 1; }
  sets="$sets $R/onpolicy_$i"
  if [ ! -f $R/est_$j.npz ]; then
    train $R/train_$j --init-from $R/est_$i.npz
    [ -f $R/train_$j/estimator.npz ] || { log "round $j trained nothing: stop"; exit 1; }
    cp $R/train_$j/estimator.npz $R/est_$j.npz; cp -r $R/train_$j/policy $R/policy_$j
  fi
  measure $R/policy_$j $R/all0_$j
done
[ $TASK = single ] && [ $TABLE1 = 1 ] && { [ -f $R/table1/results.json ] || run $(( 100 + SLACK )) python experiments/sweep_f.py \
  --policy $R/policy_$ITERS --f 0 5 10 15 20 --episodes $EPISODES --condition basic --videos 0 --full --out $R/table1; }
log done
