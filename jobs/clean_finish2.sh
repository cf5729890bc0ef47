#!/usr/bin/env bash
# Device job (< 9.5 min a call; on a fresh machine, with no compilation cache, two stages a call at most): the rest of the clean-seed record. The four-block camera policy at f = 0 on
# evaluation seed 0 (200 episodes) and, in a run of its own, the teleoperator-like demonstrator on the same resets;
# bench_sweep's four ratios (state policy; C loop in one process and in one per core) with room for sixteen
# processes' compiles; and the single-block camera policy's outcome agreement across batch sizes on ONE card with
# deterministic kernels (100 and 400 lanes; 200 comes from the four-block-free part of the same call); with
# STAGES="bench benchimg" the same four ratios for the end-to-end image policy (the C loop's images by ptejax's renderer).
#   carry: [".whl"];  R=results/clean2 OUT=$OUT bash jobs/clean_finish2.sh
#   STAGES="det" SLACK=900 DEADLINE=4000 EPISODES=4 OUT=/tmp/cf R=/tmp/cf/r bash jobs/clean_finish2.sh   (CPU check)
set -uo pipefail
R=${R:-results/clean2}; . jobs/lib.sh
STAGES=${STAGES:-four det expert bench}; SLACK=${SLACK:-0}; EPISODES=${EPISODES:-200}
FB="python experiments/four_block.py --policy assets/policy_four_camera --f 0 --sweep --batch $EPISODES --seconds 60 --video-f --full --seed 0"
S="python experiments/sweep_f.py --f 0 --condition all --videos 0 --full --policy assets/policy_camera --seed 0"
for stage in $STAGES; do
  case $stage in
    four) run $(( 280 + SLACK )) $FB --episodes $EPISODES --expert-episodes 0 --out $R/four_s0 ;;
    expert) run $(( 260 + SLACK )) $FB --episodes 1 --expert-episodes $EPISODES --out $R/four_s0_expert ;;
    det) for b in $(( EPISODES / 2 )) $EPISODES $(( 2 * EPISODES )); do
           run $(( 110 + SLACK )) $S --episodes $b --out $R/cam_s0_b${b}_det; done ;;
    bench) run $(( 420 + SLACK )) python benchmarks/bench_sweep.py --policy assets/policy --lanes 1000 --steps 300 \
             --seq-steps 300 --out $R/bench_sweep_state.json ;;
    benchimg) run $(( 360 + SLACK )) python benchmarks/bench_sweep.py --policy assets/policy_e2e --lanes 1000 --steps 300 \
             --seq-steps 300 --out $R/bench_sweep_image.json ;;
    *) log "unknown stage $stage (allowed: four det expert bench benchimg)" ;;
  esac
done
log done
