# Shared helpers of the device jobs (source it): log, pack and a deadline-bounded run.
# Needs R (a results folder) and OUT (what comes back); PACK_EXTRA may name a function run after each pack.
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jax_cache}
mkdir -p $R $OUT
T0=$(date +%s); DEADLINE=${DEADLINE:-580}
log() { echo "== $(date +%T) +$(( $(date +%s) - T0 ))s $*" | tee -a $R/log.txt; }
pack() { cp $R/log.txt $OUT/; tar czf $OUT/results.tgz --exclude='*.npz' --exclude='demos*' --exclude='*.xplane.pb' --exclude='*.trace.json.gz' $R 2>/dev/null
         [ -n "${PACK_EXTRA:-}" ] && $PACK_EXTRA; true; }
run() {  # run LIMIT CMD...: at most LIMIT s and never past the deadline; packs afterwards
  local t=$1; shift; local left=$(( DEADLINE - ($(date +%s) - T0) ))
  [ $left -lt 20 ] && { log "skipped (deadline): $*"; return; }
  [ $t -gt $left ] && t=$left
  log "[${t}s] $*"; timeout -k 15 $t "$@" 2>&1 | grep -v -i 'warp\|it/s\]' | tee -a $R/log.txt; pack; }
fits() {  # fits N: N s are left before the deadline (a step that a cut would waste: start it in the next call)
  [ $(( DEADLINE - ($(date +%s) - T0) )) -ge $1 ]; }
trap pack EXIT
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a $R/log.txt
table1_and_all0() {  # table1_and_all0 POLICY: Table 1 (basic, EPISODES a f) and f = 0 over the four conditions
  # (ALL_EPISODES) into $OUT/table1 and $OUT/all0, as two programs on one GPU at once; 0 episodes skips either
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
  [ $EPISODES -gt 0 ] && run 200 python experiments/sweep_f.py --policy $1 --f 0 5 10 15 20 --episodes $EPISODES \
      --condition basic --videos 0 --full --out $OUT/table1 &
  [ $ALL_EPISODES -gt 0 ] && run 200 python experiments/sweep_f.py --policy $1 --f 0 --episodes $ALL_EPISODES \
      --condition all --videos 0 --full --out $OUT/all0 &
  wait; }
