#!/usr/bin/env bash
# Device job (one GPU call, < 10 min): train the state-only `small` policy on carried demonstrations,
# export it, run the Table 1 sweep (paper PTE and the grip_now extension in ONE program, 100 episodes
# per f), then (most important first, while time is left) the demonstrator evaluation and the
# sweep, render, train-step and env benchmarks.
#   DEMOS=runs/demos640.tgz bash experiments/gpu_table1.sh   (a collect_demos.py folder, tarred from runs/)
# Back in $OUT: log.txt, results.tgz (json/csv/png/loss), policy.tgz (the exported ckpt.npz/json).
set -u
OUT=${OUT:-runs/gpu_table1}; R=runs/gpu_table1
pack_policy() { [ -f $R/policy/ckpt.npz ] && tar czf $OUT/policy.tgz -C $R policy; }
PACK_EXTRA=pack_policy
source experiments/gpu_lib.sh
DEMOS=${DEMOS:-runs/demos640.tgz}; D=runs/$(basename $DEMOS .tgz)
tar xzf $DEMOS -C runs && log "demos unpacked: $(du -sh $D | cut -f1)"
run 220 python experiments/train_act.py --data $D --out $R/act_state --preset small --state-only \
    --steps 30000 --batch 512 --lr 5e-4 --warmup 500 --ckpt-every 5000 --log-every 500 --no-progress \
    --max-seconds 150
tail -2 $R/act_state/loss.csv | tee -a $R/log.txt
python -c "from ptejax import train; train.export_policy('$R/act_state/ckpt', '$R/policy/ckpt.npz')" 2>&1 | tail -2
pack
run 200 python experiments/sweep_f.py --policy $R/policy --episodes 100 --variants pte grip_now --videos 0 \
    --out $R/sweep
run 100 python experiments/eval_expert.py --episodes 256 --tasks single --out $R/expert_single
run 150 python experiments/eval_expert.py --episodes 256 --tasks four --out $R/expert_four
run 150 python experiments/bench_sweep.py --preset small --images --lanes 1000 --steps 300 --seq-steps 60 \
    --out $R/bench_sweep_images.json
run 60 python experiments/bench_render.py --batches 64 1024 4096 --layouts major --repeats 5 --out $R/bench_render.json
run 50 python experiments/bench_train.py --preset base --batch 256 --steps 30 --bf16 --out $R/bench_train_base_bf16.json
run 100 python experiments/bench_env.py --batches 1024 4096 --task single --out $R/bench_env_single.json
log done
