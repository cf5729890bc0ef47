#!/usr/bin/env bash
# Device job (three GPU calls of < 10 min on one warm machine; each call resumes where the last stopped): the
# four-block camera policy. Side by side on the one GPU:
#   state: the shipped four-block state policy continued on 2,000 demonstrations, best checkpoint by closed-loop
#          success (jobs/four_state.sh), measured at f = 0 (100 episodes);
#   dagger: the four-block camera estimator by DAgger (jobs/estimator_dagger.sh TASK=four) on the composed
#          policy's own frames, each round measured at f = 0 (100 episodes).
# With STAGE=final: the state policy with the better f = 0 (the shipped one's 57 % on the H100, or the new one)
# composed with the newest estimator, its f = 0 measured beside the DAgger rounds', and the best composition
# evaluated as the paper's tables (jobs/four_eval.sh: f = 0, 5, 10, 19 and a sweep; the speed-up methods) and on
# the unseen objects (50 episodes each); it comes back as four_camera.npz.
#   DEADLINE=565 bash jobs/four_camera.sh; DEADLINE=565 bash jobs/four_camera.sh; STAGE=final DEADLINE=480 bash jobs/four_camera.sh
# Back in $OUT: state/ and dagger/ (each job's log.txt, results.tgz, policies), final/ (log.txt, results.tgz).
set -u
OUT=${OUT:-runs/four_camera_out}; R=${R:-runs/four_camera}; DEADLINE=${DEADLINE:-565}; STAGE=${STAGE:-train}
V1=${V1:-assets/policy_four_state}; V1_SUCCESS=${V1_SUCCESS:-0.57}; ITERS=${ITERS:-4}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
ROOT=$R; mkdir -p $R $OUT
success() { python -c "import json, sys; print(json.load(open(sys.argv[1]))['table'][0]['success'])" $1 2>/dev/null || echo 0; }
better() { python -c "import sys; sys.exit(not float(sys.argv[1]) > float(sys.argv[2]))" $1 $2; }
# The state policy the DAgger rounds compose with: the new one once it measures better than the shipped one.
state_policy() {
  local v2=$ROOT/state_out/four_state_blocks.npz s2=$(success $ROOT/state/blocks/four_block/results.json)
  if [ -f $v2 ] && better $s2 $V1_SUCCESS; then echo $v2; else echo $V1; fi; }
pack_out() { mkdir -p $OUT/state; cp $ROOT/state_out/*.npz $ROOT/state_out/log.txt $ROOT/state_out/results.tgz $OUT/state/ 2>/dev/null; true; }

if [ $STAGE = train ]; then
  ( XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 OUT=$ROOT/state_out R=$ROOT/state DEADLINE=$DEADLINE DEMOS=2000 TRAIN_S=${TRAIN_S:-290} \
      STEPS=40000 LR=3e-4 INIT=$V1 VARIANTS="blocks:--block-tokens,--eval-every,10000" HELD=0 CMP_EPISODES=0 F=0 SWEEP= \
      EXPERT_EPISODES=0 bash jobs/four_state.sh > /dev/null 2>&1; pack_out ) &
  ( XLA_PYTHON_CLIENT_MEM_FRACTION=0.45 OUT=$OUT/dagger R=$ROOT/dagger TASK=four DEADLINE=$DEADLINE ITERS=$ITERS \
      POLICY=$(state_policy) bash jobs/estimator_dagger.sh > /dev/null 2>&1 ) &
  wait
  pack_out
  tail -n 4 $OUT/state/log.txt; tail -n 25 $OUT/dagger/log.txt
  exit
fi

# STAGE=final: the best composition, then its tables.
R=$ROOT/final; OUT=$OUT/final; F=$R; source jobs/lib.sh  # lib.sh logs and packs under final/
last=""; for i in $(seq 0 20); do [ -f $ROOT/dagger/est_$i.npz ] && last=$ROOT/dagger/est_$i.npz; done
[ -n "$last" ] || { log "no estimator: stop"; exit 1; }
P=$(state_policy); log "state policy $P, estimator $last"
best=""; best_s=-1
for d in $ROOT/dagger/all0_*; do  # the DAgger rounds' own f = 0 measurements
  s=$(success $d/results.json); i=${d##*_}; log "round $i: f = 0 success $s"
  better $s $best_s && { best=$ROOT/dagger/policy_$i; best_s=$s; }
done
if [ $P != $V1 ]; then  # the newest estimator with the better state policy
  python -c "from ptejax import policy; policy.compose('$P', '$last', '$F/v2/ckpt.npz')"
  [ -f $F/v2_all0/results.json ] || run 200 python experiments/four_block.py --policy $F/v2 --f 0 --sweep --episodes 100 \
      --batch 100 --expert-episodes 0 --seconds 60 --video-f --full --out $F/v2_all0
  s=$(success $F/v2_all0/results.json); log "v2 + $last: f = 0 success $s"
  better $s $best_s && { best=$F/v2; best_s=$s; }
fi
[ -n "$best" ] || { log "nothing measured: stop"; exit 1; }
log "best: $best ($best_s)"; cp $best/ckpt.npz $OUT/four_camera.npz; cp $last $OUT/four_estimator.npz
XLA_PYTHON_CLIENT_MEM_FRACTION=0.45 OUT=$OUT/eval R=$F/eval POLICY=$best DEADLINE=$(( DEADLINE - ($(date +%s) - T0) )) \
  bash jobs/four_eval.sh > /dev/null 2>&1 &
[ -f $F/unseen/results.json ] || XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 run 300 python experiments/unseen_objects.py --policy $best \
  --episodes 50 --seconds 60 --videos 2 --full --out $F/unseen
wait
log done
