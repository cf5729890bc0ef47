#!/usr/bin/env bash
# Device job (one call, < 9.5 min): an end-to-end image ACT (the arms' pose and the six images; no state, no
# estimator at test time) on the default teleoperator-like demonstrator, its images rendered in the train step
# from render records. In-domain pretraining: the image backbone starts from the shipped camera estimator's
# (it reads the block off these renders), the transformer, queries, head and CVAE from the state policy of the
# same demonstrator (saved.transfer); an auxiliary state loss keeps the features on the block. The last
# checkpoint comes back as a float16 export (no checkpoint selection: no episode chooses it), then f = 0, 10, 20
# on evaluation seeds 0 and 1 (EPISODES each), the four conditions in turn.
#   carry: [".whl"];  R=results/e2e OUT=$OUT bash jobs/e2e_image.sh
set -uo pipefail
R=${R:-results/e2e}; . jobs/lib.sh
DEMOS=${DEMOS:-800}; STEPS=${STEPS:-16000}; EPISODES=${EPISODES:-200}; EVAL_S=${EVAL_S:-230}; SLACK=${SLACK:-0}; BATCH=${BATCH:-256}
export_policy() { [ -f $R/train/ckpt/ckpt.npz ] && [ ! -f $OUT/e2e_ckpt.npz ] && python -c "from ptejax.policies import saved; \
  saved.export('$R/train', '$OUT/e2e_ckpt.npz', half=True)" 2>&1 | tail -1; true; }
PACK_EXTRA=export_policy
run $(( 140 + SLACK )) python experiments/collect_demos.py --task single --episodes $DEMOS --batch $DEMOS \
  --render-state --seed 5 --out $R/demos
TRAIN_S=${TRAIN_S:-$(( DEADLINE - ($(date +%s) - T0) - 45 - EVAL_S ))}  # what the collection left
run $(( TRAIN_S + 25 + SLACK )) python experiments/train_act.py --data $R/demos --out $R/train --preset small \
  --images --no-state --image-size 64x48 --aux-state 1 --init-backbone assets/policy_camera/estimator.npz \
  --init-transformer assets/policy_teleop_state --bf16 --batch $BATCH --lr 3e-4 --warmup 300 --steps $STEPS \
  --steps-per-call 10 --max-seconds $TRAIN_S --no-progress
S="python experiments/sweep_f.py --policy $R/train --f 0 10 20 --episodes $EPISODES --condition all --variants pte --videos 0 --full"
run $(( EVAL_S - 70 + SLACK )) $S --seed 0 --out $R/sweep_s0
run $(( 70 + SLACK )) $S --seed 1 --out $R/sweep_s1  # the same shapes: the compilation cache's
log done
