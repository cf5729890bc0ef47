#!/usr/bin/env bash
# Device job (one call, < 9.5 min): many policies in one program. (1) bench_replicas: aggregate samples/s of
# K = 1, 2, 4, 8 small state policies as one vmapped step against one policy's step, compile apart; (2) one
# collection of DEMOS state-only demonstrations, then K = 8 small state ACTs trained as replicas of one program
# (seeds 0-7) and SINGLES separate runs of the same recipe (seeds 0..), for tools/replica_match.py: each
# replica's loss curve against its twin's and against the spread over seeds.
#   carry: [".whl"];  R=results/replicas OUT=$OUT bash jobs/replicas.sh
#   DEMOS=8 STEPS=20 KS=1,2 BSTEPS=4 K=2 SINGLES=1 SLACK=900 DEADLINE=5000 OUT=/tmp/rp R=/tmp/rp/r bash jobs/replicas.sh   (CPU check)
set -uo pipefail
R=${R:-results/replicas}; . jobs/lib.sh
DEMOS=${DEMOS:-800}; DSEED=${DSEED:-6}; STEPS=${STEPS:-2000}; KS=${KS:-1,2,4,8}; BSTEPS=${BSTEPS:-50}
K=${K:-8}; SINGLES=${SINGLES:-4}; SLACK=${SLACK:-0}
run $(( 150 + SLACK )) python benchmarks/bench_replicas.py --preset small --batch 256 --ks $KS --steps $BSTEPS \
  --steps-per-call $(( BSTEPS < 10 ? 1 : 10 )) --out $R/bench_replicas.json
run $(( 80 + SLACK )) python experiments/collect_demos.py --task single --episodes $DEMOS --batch $DEMOS --state-only \
  --seed $DSEED --out $R/demos
[ -f $R/demos/manifest.json ] || { log "no demonstrations: stop"; exit 1; }
T="python experiments/train_act.py --data $R/demos --preset small --state-only --steps $STEPS --batch 256 --lr 5e-4
   --steps-per-call 10 --log-every 50 --ckpt-every $STEPS --no-progress"
run $(( 120 + SLACK )) $T --out $R/rep --replicas $K --seed 0
for s in $(seq 0 $(( SINGLES - 1 ))); do run $(( 60 + SLACK )) $T --out $R/single$s --seed $s; done
log done
