#!/usr/bin/env bash
# Device job (one call, < 9.5 min): where the K = 8 replica step's time goes. bench_replicas for one policy and
# K = 8 small state policies (batch 256 each), fp32 then bf16, each row profiled for 2 calls after its timing
# (--trace: device time by kernel and by the model's named scopes), for which kernels grow with K.
#   carry: [".whl"];  R=results/replicas_profile OUT=$OUT bash jobs/replicas_profile.sh
#   STEPS=2 NPC=1 PRESET=tiny BATCH=8 SLACK=300 DEADLINE=2000 OUT=/tmp/rpp R=/tmp/rpp/r bash jobs/replicas_profile.sh   (CPU check)
set -uo pipefail
R=${R:-results/replicas_profile}; . jobs/lib.sh
KS=${KS:-8}; STEPS=${STEPS:-50}; NPC=${NPC:-10}; PRESET=${PRESET:-small}; BATCH=${BATCH:-256}; SLACK=${SLACK:-0}
B="python benchmarks/bench_replicas.py --preset $PRESET --batch $BATCH --ks $KS --steps $STEPS --steps-per-call $NPC"
run $(( 200 + SLACK )) $B --trace /tmp/trace_fp32 --out $R/fp32.json
run $(( 200 + SLACK )) $B --bf16 --trace /tmp/trace_bf16 --out $R/bf16.json
cp $R/*.json $OUT/ 2>/dev/null
log done
