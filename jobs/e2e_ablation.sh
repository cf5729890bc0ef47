#!/usr/bin/env bash
# Device job (one call, < 9.5 min): the end-to-end image ACT's levers, one closed-loop row each. The same 800
# render-record demonstrations as jobs/e2e_image.sh (seed 5), then for each ROW a run of STEPS steps and f = 0 on
# the same EPISODES selection episodes (keys.episode("select", 0, e): apart from every evaluation seed, so a
# recipe chosen on them leaves the evaluation seeds clean; the four conditions in turn; from the second row on
# the evaluation program is the compilation cache's). A row already made is skipped: the same command again on
# a warm machine resumes. Rows (default: three, what one call holds):
#   full      backbone from the camera estimator, transformer from the state policy, auxiliary state loss
#   no_tf     the same without the transformer's start      no_bb   without the backbone's start
#   no_aux    without the auxiliary state loss              scratch neither start (auxiliary loss kept)
#   carry: [".whl"];  ROWS="full no_tf no_bb" R=results/e2e_abl OUT=$OUT bash jobs/e2e_ablation.sh
#   DATA=runs/e2e_smoke/demos STEPS=20 BATCH=8 EPISODES=4 SLACK=400 ROWS="full scratch" DEADLINE=3000 OUT=/tmp/abl R=/tmp/abl/r bash jobs/e2e_ablation.sh  (CPU check)
set -uo pipefail
R=${R:-results/e2e_abl}; . jobs/lib.sh
ROWS=${ROWS:-full no_tf no_bb}; STEPS=${STEPS:-6000}; BATCH=${BATCH:-256}; EPISODES=${EPISODES:-200}; SLACK=${SLACK:-0}
BB="--init-backbone assets/policy_camera/estimator.npz"; TF="--init-transformer assets/policy_teleop_state"; AUX="--aux-state 1"
DATA=${DATA:-$R/demos}
[ -f $DATA/manifest.json ] || run $(( 140 + SLACK )) python experiments/collect_demos.py --task single --episodes 800 --batch 800 \
  --render-state --seed 5 --out $DATA
for row in $ROWS; do
  [ -f $R/${row}_f0/results.json ] && continue
  case $row in
    full) flags="$BB $TF $AUX" ;;  no_tf) flags="$BB $AUX" ;;  no_bb) flags="$TF $AUX" ;;
    no_aux) flags="$BB $TF" ;;  scratch) flags="$AUX" ;;
    *) log "unknown row $row (allowed: full no_tf no_bb no_aux scratch)"; continue ;;
  esac
  grep -qs "\"step\": $STEPS," $R/$row/ckpt/ckpt.json || run $(( 230 + SLACK )) python experiments/train_act.py --data $DATA --out $R/$row --preset small --images --no-state \
    --image-size 64x48 $flags --bf16 --batch $BATCH --lr 3e-4 --warmup 300 --steps $STEPS --steps-per-call 10 --no-progress --resume
  grep -qs "\"step\": $STEPS," $R/$row/ckpt/ckpt.json || { log "$row is not trained to $STEPS steps: stop"; exit 0; }
  run $(( 110 + SLACK )) python experiments/sweep_f.py --policy $R/$row --f 0 --episodes $EPISODES --condition all \
    --variants pte --videos 0 --full --purpose select --seed 0 --out $R/${row}_f0
done
log done
