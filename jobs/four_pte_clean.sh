#!/usr/bin/env bash
# Device job (one call, < 9.5 min): the four-block camera policy's PTE on the clean evaluation seeds. f = 0, 10 and
# 19 as one program of 3 x EPISODES lanes on seed 0, then seed 1 (episodes 0..EPISODES-1 of each: the resets its
# 200-episode f = 0 runs and the demonstrator's runs started from); then, while time is left, the single-block
# camera policy's outcome agreement across batch sizes on this one card with deterministic kernels.
#   carry: [".whl"];  R=results/four_pte OUT=$OUT bash jobs/four_pte_clean.sh
#   EPISODES=2 SLACK=900 DEADLINE=5000 STAGES="four" OUT=/tmp/fp R=/tmp/fp/r bash jobs/four_pte_clean.sh   (CPU check)
set -uo pipefail
R=${R:-results/four_pte}; . jobs/lib.sh
EPISODES=${EPISODES:-100}; SLACK=${SLACK:-0}; STAGES=${STAGES:-four det}; F=${F:-0 10 19}
n=$(( $(echo $F | wc -w) * EPISODES ))
for stage in $STAGES; do
  case $stage in
    four) for s in 0 1; do
            run $(( 200 + SLACK )) python experiments/four_block.py --policy assets/policy_four_camera --f $F --episodes $EPISODES \
              --batch $n --seconds 60 --seed $s --expert-episodes 0 --video-f --full --out $R/four_s$s; done ;;
    det) for b in 100 400; do
           run $(( 110 + SLACK )) python experiments/sweep_f.py --policy assets/policy_camera --f 0 --condition all --videos 0 \
             --full --seed 0 --episodes $b --out $R/cam_s0_b${b}_det; done ;;
    *) log "unknown stage $stage (allowed: four det)" ;;
  esac
done
log done
