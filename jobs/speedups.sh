#!/usr/bin/env bash
# Device job (one GPU call, < 9.5 min): speed-up methods compared, then (as time allows) the dwell study
# and retraining on downsampled demonstrations. Each stage is deadline-bounded and packed as it goes.
#   bash jobs/speedups.sh                                  # STAGES="compare dwell downsample"
#   STAGES=dwell DWELLS="0 0.25" EVAL_DWELLS="" bash jobs/speedups.sh    # one stage (part) per call:
#   STAGES=dwell DWELLS="0.5 1.0" EVAL_DWELLS="0 0.25 0.5 1.0" POLICIES_IN=DIR bash jobs/speedups.sh
#     (DIR: the policies/ the first call brought back, copied into the tree)
# Stages:
#   compare     compare_speedups on the shipped policy: the gpu preset (PTE, grip_now, adaptive schedules,
#               chunked, naive) and the raised-controller ablation, EPISODES per setting
#   dwell       demos with a grasp dwell of each of DWELLS s, a small state policy per dwell (TRAIN_S s
#               each), then success vs f for each (compare_speedups --policies, EVAL_EPISODES)
#   downsample  x2, x3 and entropy-guided demos from the dwell-0 demos, a policy each, compared with
#               the shipped policy's PTE f = 0 on the same episodes
# Back: log.txt, results.tgz (every table, plot, loss curve), policies/*.npz (params-only exports).
# CPU test with tiny sizes: see tests (EPISODES=1 DEMOS=4 TRAIN_STEPS=2 HORIZON=1 PRESET=tiny ...).
set -u
OUT=${OUT:-runs/speedups_out}; R=${R:-runs/speedups}
STAGES=${STAGES:-compare dwell downsample}; EPISODES=${EPISODES:-100}; EVAL_EPISODES=${EVAL_EPISODES:-100}
DEMOS=${DEMOS:-640}; DWELLS=${DWELLS:-0 0.25 0.5 1.0}; TRAIN_STEPS=${TRAIN_STEPS:-8000}; TRAIN_S=${TRAIN_S:-75}
PRESET=${PRESET:-small}; HORIZON_ARG=${HORIZON:+--seconds $HORIZON}; METHODS=${METHODS:-}
CONTROL=${CONTROL:-v_max=2,w_max=6,qd_max=6.28}; CONTROL_METHODS=${CONTROL_METHODS:-}; PY=${PY:-python}
LIMIT_SCALE=${LIMIT_SCALE:-1}  # the CPU test's compiles are slower: scale every stage's limit
EVAL_DWELLS=${EVAL_DWELLS-$DWELLS}  # the dwell policies evaluated (some may come from POLICIES_IN)
source jobs/lib.sh
mkdir -p $OUT/policies
[ -n "${POLICIES_IN:-}" ] && cp $POLICIES_IN/*.npz $OUT/policies/  # exports of an earlier call (policies/)
F_SWEEP=${F_SWEEP:-pte:f=0 pte:f=5 pte:f=10 pte:f=15 pte:f=20 adaptive:caps=grip,fmax=20 adaptive:caps=grip,fmax=24,fmin=3}
DS_METHODS=${DS_METHODS:-pte:f=0 pte:f=3 pte:f=5}

collect() {  # collect DWELL DIR
  [ -f $2/manifest.json ] || run $(lim 150) $PY experiments/collect_demos.py --task single --episodes $DEMOS --batch $DEMOS \
      --state-only --seed 1 --demonstrator classic --grasp-pause $1 --out $2; }  # the shipped policies' demonstrator
fit() {  # fit DATA RUN NAME: a brief state-only policy, exported params-only into $OUT/policies
  [ -f $1/manifest.json ] || { log "no dataset $1: $3 not trained"; return; }
  run $(lim $(( TRAIN_S + 90 ))) $PY experiments/train_act.py --data $1 --out $2 --preset $PRESET --state-only \
      --steps $TRAIN_STEPS --batch 128 --lr 5e-4 --ckpt-every 1000 --log-every 100 --no-progress --max-seconds $TRAIN_S
  [ -f $2/ckpt/ckpt.npz ] && $PY -c "from ptejax.policies import saved; saved.export('$2/ckpt', '$OUT/policies/$3.npz')"; }
trained() { for n in "$@"; do [ -f $OUT/policies/$n.npz ] && echo -n "$OUT/policies/$n.npz "; done; }
lim() { echo $(( $1 * LIMIT_SCALE )); }

for stage in $STAGES; do
  case $stage in
    compare)
      run $(lim 330) $PY experiments/compare_speedups.py --episodes $EPISODES ${METHODS:+--methods $METHODS} \
          --control $CONTROL ${CONTROL_METHODS:+--control-methods $CONTROL_METHODS} $HORIZON_ARG --out $R/compare ;;
    dwell)
      for d in $DWELLS; do collect $d $R/demos_d$d; fit $R/demos_d$d $R/act_d$d dwell$d; done
      pols=$(trained $(for d in $EVAL_DWELLS; do echo dwell$d; done))
      first=${pols%% *}; rest=${pols#"$first"}
      [ -n "$first" ] && run $(lim 200) $PY experiments/compare_speedups.py --policy $first --methods $F_SWEEP \
          --policies $rest --policy-methods $F_SWEEP --episodes $EVAL_EPISODES $HORIZON_ARG --out $R/dwell ;;
    downsample)
      collect 0 $R/demos_d0
      [ -f $OUT/policies/dwell0.npz ] || fit $R/demos_d0 $R/act_d0 dwell0  # the same recipe at normal speed
      proxy=$(trained dwell0); proxy=${proxy:-assets/policy}
      for r in 2 3; do
        [ -f $R/demos_x$r/manifest.json ] || run $(lim 60) $PY experiments/downsample_demos.py --data $R/demos_d0 --rate $r --out $R/demos_x$r
        fit $R/demos_x$r $R/act_x$r x$r; done
      [ -f $R/demos_ent/manifest.json ] || run $(lim 120) $PY experiments/downsample_demos.py --data $R/demos_d0 --entropy \
          --proxy $proxy --precise-rate 1 --casual-rate 3 --quantile 0.3 --out $R/demos_ent
      fit $R/demos_ent $R/act_ent entropy
      pols=$(trained dwell0 x2 x3 entropy)
      [ -n "$pols" ] && run $(lim 150) $PY experiments/compare_speedups.py --methods pte:f=0 --policies $pols \
          --policy-methods $DS_METHODS --episodes $EVAL_EPISODES $HORIZON_ARG --out $R/downsample ;;
    *) log "unknown stage $stage (allowed: compare dwell downsample)" ;;
  esac
done
log done
