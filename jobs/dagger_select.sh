#!/usr/bin/env bash
# Device job (three or four calls of < 10 min on one warm machine; each call resumes where the last stopped):
# the single-block camera estimator's DAgger round chosen on selection episodes, and batch-size agreement with
# deterministic kernels on this one card.
#  1. det: assets/policy_camera at f = 0 over the four conditions, evaluation seed 0, batches 100 and 400
#     (episodes 0..b-1; deterministic GPU kernels, what sweep_f.py sets), for tools/outcome_agreement.py.
#  2. DAgger (jobs/estimator_dagger.sh, its single-block recipe of 2026-12-22) with every round measured on 200
#     selection episodes (keys.episode("select", 0, e)) instead of evaluation seed 0's, no Table 1.
#  3. The round with the most selection successes (the earliest on a tie), its estimator before
#     assets/policy_state_1000 (the composition assets/policy_camera ships), on clean evaluation seeds 0 and 1.
#   carry: [".whl"];  OUT=$OUT bash jobs/dagger_select.sh      (the same command again resumes; DETS="": no step 1)
set -uo pipefail
R=${R:-runs/dagger_select}; . jobs/lib.sh
SLACK=${SLACK:-0}; EVAL_EPISODES=${EVAL_EPISODES:-200}; DETS=${DETS-100 400}
for b in $DETS; do
  [ -f $R/det_b$b/results.json ] || run $(( 130 + SLACK )) python experiments/sweep_f.py --policy assets/policy_camera --f 0 \
    --condition all --videos 0 --full --seed 0 --episodes $b --out $R/det_b$b
done
left=$(( DEADLINE - ($(date +%s) - T0) ))
[ $left -gt 60 ] && R=$R/dagger OUT=$OUT/dagger DEADLINE=$left MEASURE0=0 TABLE1=0 bash jobs/estimator_dagger.sh
D=$R/dagger; ITERS=${ITERS:-3}
best=$(python - $D $ITERS <<'PY'
import json, sys
from pathlib import Path
d, n = Path(sys.argv[1]), int(sys.argv[2])
got = {j: json.loads((d / f"all0_{j}/results.json").read_text())["table"][0]["success"]
       for j in range(1, n + 1) if (d / f"all0_{j}/results.json").exists()}
print(max(got, key=lambda j: (got[j], -j)) if len(got) == n else "")
PY
)
[ -n "$best" ] || { log "not every round measured yet: stop"; exit 0; }
log "chosen on selection episodes: round $best"
C=$R/chosen_policy
[ -f $C/ckpt.npz ] || python -c "from ptejax.policies import saved; saved.compose('assets/policy_state_1000', '$D/est_$best.npz', '$C/ckpt.npz')"
for s in 0 1; do
  [ -f $R/chosen_eval_s$s/results.json ] || run $(( 130 + SLACK )) python experiments/sweep_f.py --policy $C --f 0 \
    --condition all --videos 0 --full --seed $s --episodes $EVAL_EPISODES --out $R/chosen_eval_s$s
done
log done
