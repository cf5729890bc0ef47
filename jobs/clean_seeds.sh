#!/usr/bin/env bash
# Device job (one call, < 9.5 min): the camera policy's f = 0 headline on evaluation resets no training saw
# (key namespaces: the estimator's resets live in another purpose's subtree), and how much an episode's
# outcome depends on its batch: the same episodes of seed 0 at 100, 200 and 400 lanes, 200 again with
# XLA's deterministic GPU ops, and the state policy's 200 for the CPU-against-GPU comparison. Then the
# bytes the base train step's kernels must move at batch 256 and 1,024 (compile only).
#   carry: [".whl"];  R=results/clean OUT=$OUT bash jobs/clean_seeds.sh
set -uo pipefail
R=${R:-results/clean}; . jobs/lib.sh
S="python experiments/sweep_f.py --f 0 --condition all --videos 0 --full"
CAM=${CAM:-assets/policy_camera}
run 110 $S --policy $CAM --seed 0 --episodes 400 --out $R/cam_s0_b400
run 90 $S --policy $CAM --seed 1 --episodes 200 --out $R/cam_s1_b200
run 90 $S --policy $CAM --seed 0 --episodes 200 --out $R/cam_s0_b200
run 80 $S --policy $CAM --seed 0 --episodes 100 --out $R/cam_s0_b100
XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_deterministic_ops=true" run 90 $S --policy $CAM --seed 0 --episodes 200 --out $R/cam_s0_b200_det
run 60 $S --policy assets/policy --seed 0 --episodes 200 --out $R/state_s0_b200
B="python benchmarks/bench_train.py --preset base --bf16 --step fused --backbone cnn --compile-only --steps-per-call 1"
run 110 $B --batch 256 --name base-cnn-256-n1 --out $R/bytes-base-cnn-256.json
run 120 $B --batch 1024 --name base-cnn-1024-n1 --out $R/bytes-base-cnn-1024.json
log done
