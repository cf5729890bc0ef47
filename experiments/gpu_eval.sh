#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): evaluate a policy trained by an earlier device call (its
# float16 export joined from parts, carried in as POLICY=path.npz): closed-loop single-block success
# at f = 0, 5, 10 (sweep_f, 100 episodes each), then bench_env (issue 2), then the unseen objects.
#   POLICY=runs/policy_base.npz DEADLINE=565 bash experiments/gpu_eval.sh   Back: log.txt, results.tgz
# A 28 MB policy, the snapshot and all of .whl (29 MB) pass the 64 MiB carry limit only just: carry
# a .whl without mujoco_studio and pyopengl (not imported by ptejax; 18 MB) instead.
set -u
OUT=${OUT:-runs/gpu_eval}; R=runs/gpu_eval; POLICY=${POLICY:?set POLICY to an exported policy .npz}
EPISODES=${EPISODES:-100}; UNSEEN=${UNSEEN:-50}
source experiments/gpu_lib.sh
run 150 python experiments/sweep_f.py --policy $POLICY --f 0 5 10 --episodes $EPISODES --videos 0 --out $R/sweep
run 150 python experiments/bench_env.py --batches 4096 1024 64 1 --task single --repeats 1 --out $R/bench_env_single.json
run 300 python experiments/unseen_objects.py --policy $POLICY --episodes $UNSEEN --videos 0 --out $R/unseen \
    --objects purple_2stud yellow_2stud blue_2stud blue_4stud green_3stud yellow_green_square
log done
