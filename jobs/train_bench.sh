#!/usr/bin/env bash
# Device job (one H100 call, < 9 min): the ACT train step, old against new, at the card's speed.
# A row is preset:backbone:batch:step[:opt...]; opts: nN (N optimiser steps per jitted call, a lax.scan),
#   lax|im2col|mixed (the convolutions), f32act (float32 activations), nofuse (separate q, k, v matmuls),
#   scan (each transformer stack as one lax.scan over its layers; the new step unrolls them: the scan's
#   carry copies cost it 10 ms of 38 on an H100), noscan (unrolled, the default),
#   cudnn|xla (attention by jax.nn.dot_product_attention: cuDNN's fused kernel, or its XLA form),
#   nodrop (dropout 0: what the dropout masks cost), flatopt (AdamW as one update over the concatenated leaves), rbg (JAX_DEFAULT_PRNG_IMPL=rbg: the masks' random bits
#   by XLA's RngBitGenerator instead of threefry), f32 (float32 matmuls; rows are bf16 otherwise), state (no images), cublas (XLA_FLAGS: GEMMs by cuBLAS, no
#   Triton GEMM autotuning: a compile-time lever). "reference" is the original step (f32
#   activations, cuDNN convs, one step a call), "fused" act.runtime("fused", bf16=True).
# Phases: (1) this card's bf16 matmul peak (MFU's denominator); (2) every row lowered and compiled into
#   JAX's persistent cache, J at a time (one cold compile of a base step takes ~1.5 min, 16 of them one
#   after another would not fit a call), RESERVE s kept back for (3); SOLO=1 compiles the first row
#   alone first, for an undisturbed compile time; (3) every row timed in its own bounded process, its
#   program loaded from the cache (compile_s: the load; compile_s_cold: phase 2's compile, J sharing the
#   CPUs and the GPU's autotuning; TRACE=N: the first N rows also profile 2 calls, keeping their top device ops
#   and their device time by the model's named scopes (trace_by_scope); BREAKDOWN=1: the first row also times
#   sampling, loss and gradient apart, three more compiles); (4) R/table.md and R/table.csv.
# The rows come in priority order; a row that would pass DEADLINE is skipped (the log says which).
#   bash jobs/train_bench.sh                                                    (~9 min on an H100)
#   ROWS="tiny:cnn:8:fused:n2:state tiny:cnn:8:reference:state" STEPS=4 PEAK_N=128 EXTRA="--episodes 4 --t-max 30" \
#     DEADLINE=1500 OUT=/tmp/tb R=/tmp/tb/r bash jobs/train_bench.sh               (the CPU check)
# Back in $OUT: log.txt and results.tgz (R/*.json, R/*.log, table.md, table.csv).
set -u
OUT=${OUT:-runs/train_bench}; R=${R:-runs/train_bench}; DEADLINE=${DEADLINE:-530}
ROWS=${ROWS:-"base:cnn:256:fused:n10 base:cnn:256:reference small:cnn:256:fused:n10 small:cnn:256:reference
  base:cnn:1024:fused:n10 base:cnn:1024:reference base:resnet18:256:fused:n10 base:resnet18:256:reference
  small:cnn:1024:fused:n10 small:cnn:1024:reference base:resnet18:1024:fused:n10 base:resnet18:1024:reference
  base:cnn:256:fused:n1 base:cnn:256:fused:f32act:n10 base:cnn:256:fused:lax:n10 base:cnn:256:fused:nofuse:n10
  base:cnn:256:fused:scan:n10 base:cnn:256:fused:n10:cublas"}
J=${J:-16}; SOLO=${SOLO:-0}; TRACE=${TRACE:-1}; BREAKDOWN=${BREAKDOWN:-0}; RESERVE=${RESERVE:-230}; STEPS=${STEPS:-30}; PEAK_N=${PEAK_N:-8192}; LIMIT=${LIMIT:-200}
EXTRA=${EXTRA:---episodes 16 --warmup 1}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
source jobs/lib.sh
BENCH="python benchmarks/bench_train.py"

flags() {  # row -> bench_train.py flags
  local preset bb batch step opts o bf16="--bf16"; IFS=: read -r preset bb batch step opts <<< "$1"
  local f="--preset $preset --backbone $bb --batch $batch --step $step --steps $STEPS --name ${1//:/-} $EXTRA"
  for o in ${opts//:/ }; do
    case $o in
      n[0-9]*) f="$f --steps-per-call ${o#n}" ;;
      lax|im2col|mixed) f="$f --conv-impl $o" ;;
      cudnn|xla) f="$f --attn-impl $o" ;;
      nodrop) f="$f --dropout 0" ;;
      flatopt) f="$f --flat-adamw" ;;
      rbg) ;;  # an environment variable: row_env
      f32act) f="$f --act-dtype float32" ;;
      nofuse) f="$f --fuse-qkv 0" ;;
      noscan) f="$f --scan-layers 0" ;;
      scan) f="$f --scan-layers 1" ;;
      f32) bf16="" ;;
      state) f="$f --state-only" ;;
      cublas) ;;  # an XLA flag: xla_flags
      *) echo "unknown row option $o in $1" >&2; return 1 ;;
    esac
  done
  echo "$f $bf16"
}
xla_flags() {  # row -> XLA_FLAGS: the caller's and the row's (no stray space: XLA takes " " for a flag file)
  local e=""; case $1 in *:cublas*) e="--xla_gpu_enable_triton_gemm=false" ;; esac
  echo "${XLA_FLAGS:-}${XLA_FLAGS:+${e:+ }}$e"; }
row_env() { case $1 in *:rbg*) echo JAX_DEFAULT_PRNG_IMPL=rbg ;; *) echo JAX_DEFAULT_PRNG_IMPL=threefry2x32 ;; esac; }
left() { echo $(( DEADLINE - ($(date +%s) - T0) )); }
compile_row() {  # compile_row ROW: lower + compile into the cache, bounded by LIMIT and the deadline less RESERVE
  local n=${1//:/-} t=$LIMIT; [ $(( $(left) - RESERVE )) -lt $t ] && t=$(( $(left) - RESERVE ))
  XLA_PYTHON_CLIENT_PREALLOCATE=false XLA_FLAGS="$(xla_flags $1)" env $(row_env $1) timeout $t $BENCH $(flags $1) --compile-only \
    --out $R/$n.compile.json \
    > $R/$n.compile.log 2>&1; log "compiled $n: exit $? ($(grep -o '"compile_s": [0-9.]*' $R/$n.compile.json 2>/dev/null))"
}

for row in $ROWS; do flags $row > /dev/null || exit 2; done  # a typo fails now, not after minutes
# The compiles get what the deadline leaves after the peak (90 s) and RESERVE; a cold base compile takes 70-90 s
# even three at a time, so a budget under MIN_COMPILE would compile nothing and time nothing: refuse now.
MIN_COMPILE=${MIN_COMPILE:-100}
[ $(( DEADLINE - 90 - RESERVE )) -lt $MIN_COMPILE ] && { log "compile budget $(( DEADLINE - 90 - RESERVE )) s < $MIN_COMPILE s (DEADLINE=$DEADLINE, RESERVE=$RESERVE): raise DEADLINE or lower RESERVE"; exit 2; }
run 90 $BENCH --peak --peak-n $PEAK_N --out $R/peak.json
set -- $ROWS
[ $SOLO = 1 ] && { compile_row $1; shift; }
for row in "$@"; do
  [ $(( $(left) - RESERVE )) -lt 30 ] && { log "skipped compile (deadline): $row"; continue; }
  while [ $(jobs -rp | wc -l) -ge $J ]; do wait -n; done
  compile_row $row &
done
wait
pack
traced=0
for row in $ROWS; do
  n=${row//:/-}
  [ -f $R/$n.compile.json ] || { log "skipped $n: not compiled"; continue; }
  more=""; [ $traced -lt $TRACE ] && more="--trace $R/trace-$n"; [ $traced = 0 ] && [ $BREAKDOWN = 1 ] && more="$more --breakdown"
  traced=$(( traced + 1 ))
  run $LIMIT env XLA_FLAGS="$(xla_flags $row)" $(row_env $row) $BENCH $(flags $row) --peak-json $R/peak.json --out $R/$n.json $more
done
run 60 $BENCH --table $R
log done
