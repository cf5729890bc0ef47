#!/usr/bin/env bash
# Device job (one call, < 9.5 min): the four-block camera policy's PTE on the clean evaluation seeds. F (default
# f = 10 and 19; `--sweep` with no values: no extra f) as one program of |F| x EPISODES lanes on each of SEEDS
# (episodes 0..EPISODES-1: the resets its 200-episode f = 0 runs and the demonstrator's runs started from); then,
# while time is left, the single-block camera policy's outcome agreement across batch sizes on this one card with
# deterministic kernels. A cold 600-lane four-block program took 193 s on a fresh H200 (2026-12-25).
#   carry: [".whl"];  R=results/four_pte OUT=$OUT bash jobs/four_pte_clean.sh
#   EPISODES=2 SLACK=900 DEADLINE=5000 STAGES="four" OUT=/tmp/fp R=/tmp/fp/r bash jobs/four_pte_clean.sh   (CPU check)
set -uo pipefail
R=${R:-results/four_pte}; . jobs/lib.sh
EPISODES=${EPISODES:-100}; SLACK=${SLACK:-0}; STAGES=${STAGES:-four det}; F=${F:-10 19}; SEEDS=${SEEDS:-1 0}
n=$(( $(echo $F | wc -w) * EPISODES ))
for stage in $STAGES; do
  case $stage in
    four) for s in $SEEDS; do
            run $(( 240 + SLACK )) python experiments/four_block.py --policy assets/policy_four_camera --f $F --episodes $EPISODES \
              --sweep --batch $n --seconds 60 --seed $s --expert-episodes 0 --video-f --full --out $R/four_s$s; done ;;
    det) for b in 100 400; do
           run $(( 110 + SLACK )) python experiments/sweep_f.py --policy assets/policy_camera --f 0 --condition all --videos 0 \
             --full --seed 0 --episodes $b --out $R/cam_s0_b${b}_det; done ;;
    *) log "unknown stage $stage (allowed: four det)" ;;
  esac
done
log done
