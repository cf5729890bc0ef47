#!/usr/bin/env bash
# Device job (one call, < 9.5 min): the slack study's policies. Demonstrators that differ only in the median
# grasp/release dwell (DWELLS), each moving at the speed that keeps the teleoperator-like default's mean task time
# (tools/equal_time.py's JSON, made on the CPU), DEMOS state-only demonstrations each on the same layouts (seed
# DSEED); merged into one dataset, one small state-only ACT per demonstrator trained as K replicas of one program
# (the same seed, one episode range each), each exported and swept over F (PTE, four conditions, EPISODES per f).
# Then the replica benchmark (K = 1, 2, 4, 8 small state policies) if time is left.
#   carry: [".whl", ".snap"];  R=results/slack OUT=$OUT bash jobs/slack.sh
#   DEMOS=8 STEPS=20 EPISODES=4 F="0 5" REP_KS=1,2 SLACK=600 DEADLINE=5000 OUT=/tmp/sl R=/tmp/sl/r bash jobs/slack.sh   (CPU check)
set -uo pipefail
R=${R:-results/slack}; . jobs/lib.sh
SPEEDS=${SPEEDS:-results/slack/h100_dwells_equal_time_2026-12-24/equal_time_single.json}; DEMOS=${DEMOS:-1000}; DSEED=${DSEED:-4}
STEPS=${STEPS:-8000}; TRAIN_S=${TRAIN_S:-150}; EPISODES=${EPISODES:-100}; F=${F:-0 5 10 15 20}; REP_KS=${REP_KS:-1,2,4,8}; SLACK=${SLACK:-0}
mapfile -t ROWS < <(python -c "import json; [print(r['dwell_s'], r['speed']) for r in json.load(open('$SPEEDS'))['dwells']]")
K=${#ROWS[@]}; srcs=(); ranges=(); seeds=()
for i in "${!ROWS[@]}"; do
  read d v <<< "${ROWS[$i]}"
  run $(( 75 + SLACK )) python experiments/collect_demos.py --task single --episodes $DEMOS --batch $DEMOS --state-only --seed $DSEED \
    --grasp-dwell $d --release-dwell $d --speed $v --out $R/demos_$i
  [ -f $R/demos_$i/manifest.json ] || { log "no demonstrations for dwell $d: stop"; exit 1; }
  srcs+=($R/demos_$i); ranges+=($(( i * DEMOS )):$(( (i + 1) * DEMOS ))); seeds+=(0)
done
run $(( 60 + SLACK )) python experiments/merge_datasets.py "${srcs[@]}" --out $R/demos_all
run $(( TRAIN_S + 60 + SLACK )) python experiments/train_act.py --data $R/demos_all --out $R/train --preset small --state-only \
  --steps $STEPS --batch 256 --lr 5e-4 --steps-per-call 10 --log-every 100 --ckpt-every 1000 --max-seconds $TRAIN_S \
  --no-progress --replicas $K --vary episodes=$(IFS=,; echo "${ranges[*]}") --vary seed=$(IFS=,; echo "${seeds[*]}")
for i in "${!ROWS[@]}"; do
  python -c "from ptejax.policies import saved; saved.export('$R/train/replica$i/ckpt', '$OUT/slack_policy_$i.npz', half=True)" \
    2>&1 | tee -a $R/log.txt
done
for i in "${!ROWS[@]}"; do
  run $(( 70 + SLACK )) python experiments/sweep_f.py --policy $OUT/slack_policy_$i.npz --f $F --episodes $EPISODES --condition all \
    --variants pte --videos 0 --full --out $R/sweep_$i
done
run $(( 120 + SLACK )) python benchmarks/bench_replicas.py --preset small --batch 256 --ks $REP_KS --steps 50 --out $R/bench_replicas.json
log done
