#!/usr/bin/env bash
# Device job (one call, < 9.5 min): Table 1 from the cameras of the camera policy that learned from the
# teleoperator-like demonstrator (POLICY: the slack study's 0.35 s state policy composed with the shipped
# camera estimator) on two evaluation seeds, the shipped classic-trained camera policy on the same episodes,
# and the shipped four-block camera policy at f = 0 on evaluation seed 0.
#   carry: [".whl", ".snap"];  R=results/t1 OUT=$OUT bash jobs/teleop_table1.sh
set -uo pipefail
R=${R:-results/t1}; . jobs/lib.sh
POLICY=${POLICY:-assets/policy_camera_teleop}; EPISODES=${EPISODES:-100}; F=${F:-0 5 10 15 20}; SLACK=${SLACK:-0}
S="python experiments/sweep_f.py --f $F --episodes $EPISODES --condition all --variants pte --videos 0 --full"
run $(( 130 + SLACK )) $S --policy $POLICY --seed 0 --out $R/teleop_s0
run $(( 100 + SLACK )) $S --policy $POLICY --seed 1 --out $R/teleop_s1
run $(( 110 + SLACK )) python experiments/four_block.py --policy assets/policy_four_camera --f 0 --sweep --episodes 200 \
  --batch 200 --seconds 60 --video-f --full --seed 0 --expert-episodes 0 --out $R/four_s0
run $(( 100 + SLACK )) $S --policy assets/policy_camera --seed 0 --out $R/classic_s0
run $(( 100 + SLACK )) $S --policy assets/policy_camera --seed 1 --out $R/classic_s1
log done
