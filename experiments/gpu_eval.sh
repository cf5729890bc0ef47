#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): evaluate a policy trained by an earlier device call (its
# float16 export joined from parts, carried in as POLICY=path.npz). Stages, each on unless set to 0:
#   SWEEP   sweep_f.py at f = 0, 5, 10 (single block, EPISODES each)
#   BENCH   bench_env.py at batch 4096, 1024, 64, 1 (issue 2; BENCH_STEPS control steps from reset)
#   FOUR    four_block.py with FOUR_F (default f = 0, 19 and the sweep 15, 23), EPISODES per f (off by default)
#   UNSEEN  unseen_objects.py, UNSEEN episodes per object in OBJECTS (one compile per object, ~100 s each)
#   POLICY=runs/policy_base.npz DEADLINE=565 bash experiments/gpu_eval.sh   Back: log.txt, results.tgz
#   POLICY=four.npz SWEEP=0 FOUR=1 UNSEEN=0 bash experiments/gpu_eval.sh     (the four-block policy)
# A 28 MB policy, the snapshot and all of .whl (29 MB) pass the 64 MiB carry limit only just: carry
# a .whl without mujoco_studio and pyopengl (not imported by ptejax; 18 MB) instead.
set -u
OUT=${OUT:-runs/gpu_eval}; R=runs/gpu_eval; POLICY=${POLICY:?set POLICY to an exported policy .npz}
EPISODES=${EPISODES:-100}; BENCH_BATCHES=${BENCH_BATCHES:-4096 1024 64 1}; UNSEEN_EPS=${UNSEEN_EPS:-50}; BENCH_STEPS=${BENCH_STEPS:-200}
OBJECTS=${OBJECTS:-blue_4stud green_3stud purple_2stud yellow_green_square yellow_2stud blue_2stud}
source experiments/gpu_lib.sh
[ "${SWEEP:-1}" = 1 ] && run 150 python experiments/sweep_f.py --policy $POLICY --f 0 5 10 --episodes $EPISODES \
    --videos 0 --out $R/sweep
[ "${BENCH:-1}" = 1 ] && run 300 python experiments/bench_env.py --batches $BENCH_BATCHES --task single \
    --steps $BENCH_STEPS --repeats 2 --out $R/bench_env_single.json
[ "${FOUR:-0}" = 1 ] && run 300 python experiments/four_block.py --policy $POLICY ${FOUR_F:---f 0 19 --sweep 15 23} \
    --episodes $EPISODES --expert-episodes 0 --batch 400 --video-f --out $R/four_block
[ "${UNSEEN:-1}" = 1 ] && run 600 python experiments/unseen_objects.py --policy $POLICY --episodes $UNSEEN_EPS \
    --videos 1 --out $R/unseen --objects $OBJECTS
log done
