#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): train the state-only `small` policy on carried demonstrations,
# export it, run the Table 1 sweep (paper PTE and the grip_now extension in ONE program, 100 episodes
# per f), then the demonstrator evaluation and env benchmark with the time left.
#   DEMOS=runs/demos640.tgz bash experiments/gpu_table1.sh   (a collect_demos.py folder, tarred from runs/)
# Back in $OUT: log.txt, results.tgz (json/csv/png/loss), policy.tgz (the exported ckpt.npz/json).
set -u
OUT=${OUT:-runs/gpu_table1}; R=runs/gpu_table1
pack_policy() { [ -f $R/policy/ckpt.npz ] && tar czf $OUT/policy.tgz -C $R policy; }
PACK_EXTRA=pack_policy
source experiments/gpu_lib.sh
DEMOS=${DEMOS:-runs/demos640.tgz}; D=runs/$(basename $DEMOS .tgz)
tar xzf $DEMOS -C runs && log "demos unpacked: $(du -sh $D | cut -f1)"
run 260 python experiments/train_act.py --data $D --out $R/act_state --preset small --state-only \
    --steps 30000 --batch 512 --lr 5e-4 --warmup 500 --ckpt-every 5000 --log-every 500 --no-progress \
    --max-seconds 190
tail -2 $R/act_state/loss.csv | tee -a $R/log.txt
python -c "from ptejax import train; train.export_policy('$R/act_state/ckpt', '$R/policy/ckpt.npz')" 2>&1 | tail -2
pack
run 200 python experiments/sweep_f.py --policy $R/policy --episodes 100 --variants pte grip_now --videos 0 \
    --out $R/sweep
run 150 python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert
run 200 python experiments/bench_env.py --batches 1024 4096 --task single --out $R/bench_env_single.json
log done
