#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): time the two candidate fixes of the slow `base` train step
# (3.2 s a step at batch 256 on an H100 with cuDNN convolutions and XLA autotuning off), then train
# the base image policy with the faster one if it is fast enough; else time bench_env instead.
#   DEADLINE=565 bash experiments/gpu_auto.sh     Back in $OUT: log.txt, results.tgz, policy.npz.part*
# Dry run on a CPU: PRESET=tiny BATCH=8 N_DEMOS=8 SLOW_MS=100000 DEADLINE=400 bash experiments/gpu_auto.sh
set -u
OUT=${OUT:-runs/gpu_auto}; R=runs/gpu_auto
source experiments/gpu_lib.sh
PRESET=${PRESET:-base}; BATCH=${BATCH:-256}; N_DEMOS=${N_DEMOS:-400}; SLOW_MS=${SLOW_MS:-400}
B="python experiments/bench_train.py --preset $PRESET --batch $BATCH --warmup 2 --bf16 --steps 5"
XLA_FLAGS=--xla_gpu_autotune_level=0 run 110 $B --conv-impl im2col --trace $R/trace_im2col --out $R/im2col_at0.json
run 170 $B --trace $R/trace_lax --out $R/lax_autotune.json
best=$(SLOW_MS=$SLOW_MS python - <<'PY'
import json, os
ms = {}
for name, f in (("im2col", "runs/gpu_auto/im2col_at0.json"), ("lax", "runs/gpu_auto/lax_autotune.json")):
    if os.path.exists(f):
        ms[name] = json.load(open(f))["step_ms"]
name = min(ms, key=ms.get) if ms else "none"
print(name if ms and ms[name] < float(os.environ.get("SLOW_MS", 400)) else "slow")
PY
)
log "best variant: $best"
if [ "$best" = im2col ] || [ "$best" = lax ]; then
  [ "$best" = im2col ] && export XLA_FLAGS=--xla_gpu_autotune_level=0
  P=$R/act_base; left=$(( DEADLINE - ($(date +%s) - T0) - 110 - 40 ))
  run 100 python experiments/collect_demos.py --task single --episodes $N_DEMOS --batch $N_DEMOS --out $R/demos_single
  run $((left + 30)) python experiments/train_act.py --data $R/demos_single --out $P --preset $PRESET --images \
      --no-state --bf16 --steps 20000 --batch $BATCH --lr 1e-4 --ckpt-every 500 --log-every 100 --no-progress \
      --max-seconds $left --conv-impl $best
  python -c "from ptejax import train; train.export_policy('$P', '$R/policy.npz', half=True)" && \
      split -b 15M -d $R/policy.npz $OUT/policy.npz.part && ls -l $OUT | tee -a $R/log.txt
else
  run 80 $B --state-only --breakdown --out $R/state_only.json
  run 200 python experiments/bench_env.py --batches 4096 1024 64 1 --task single --repeats 1 --out $R/bench_env_single.json
fi
log done
