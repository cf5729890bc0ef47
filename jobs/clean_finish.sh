#!/usr/bin/env bash
# Device job (one call, < 9.5 min): what the clean-seed headline still lacked. The shipped four-block camera
# policy at f = 0 on two evaluation seeds (200 episodes each; the teleoperator-like demonstrator on the same
# resets, seed 0), the single-block camera policy's outcome agreement across batch sizes with deterministic
# kernels (the evaluation default now: 100 and 400 lanes beside the 200 of the night before), and bench_sweep's
# four ratios for the state policy and a camera-shaped policy.
#   carry: [".whl"];  R=results/clean OUT=$OUT bash jobs/clean_finish.sh
set -uo pipefail
R=${R:-results/clean}; . jobs/lib.sh
FB="python experiments/four_block.py --policy assets/policy_four_camera --f 0 --sweep --episodes 200 --batch 200 --seconds 60 --video-f --full"
run 170 $FB --seed 0 --expert-episodes 200 --out $R/four_s0
run 110 $FB --seed 1 --expert-episodes 0 --out $R/four_s1
S="python experiments/sweep_f.py --f 0 --condition all --videos 0 --full --policy assets/policy_camera --seed 0"
run 100 $S --episodes 400 --out $R/cam_s0_b400_det
run 60 $S --episodes 100 --out $R/cam_s0_b100_det
BS="python benchmarks/bench_sweep.py --lanes 1000 --steps 300 --seq-steps 300"
run 90 $BS --policy assets/policy --out $R/bench_sweep_state.json
run 110 $BS --preset small --images --out $R/bench_sweep_images.json
log done
