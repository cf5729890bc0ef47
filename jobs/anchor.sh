#!/usr/bin/env bash
# Device job (one call, < 9.5 min): the base train step against the PyTorch anchor, same card, same job.
# Ours: base cnn and resnet18 at batch 256 (fused bf16 step, 10 steps a call), the flat AdamW beside the
# per-leaf one, each row's cold compile timed alone (one compile at a time); the bytes its kernels must
# move (hlo_bytes) and the bound max(compute, memory) against this card's measured peak and copy rate.
# PyTorch: the original ACT (detr folder of tonyzhaozh/act, set up by shared/anchors/setup_act.sh into
# .actref/, with torch_act_bench.py beside it) at the same shapes: eager fp32, eager bf16, torch.compile.
#   carry: [".whl", ".actref"];  R=results/anchor OUT=$OUT bash jobs/anchor.sh
set -uo pipefail
R=${R:-results/anchor}; . jobs/lib.sh
B="python benchmarks/bench_train.py --preset base --batch 256 --bf16 --step fused --steps-per-call 10 --steps 20"
run 40 python benchmarks/bench_train.py --peak --out $R/peak.json
run 150 $B --backbone cnn --peak-json $R/peak.json --name base-cnn-256 --out $R/base-cnn-256.json
run 150 $B --backbone resnet18 --peak-json $R/peak.json --name base-rn18-256 --out $R/base-rn18-256.json
cp .actref/torch_act_bench.py . 2>/dev/null
run 200 python torch_act_bench.py --batch 256 --steps 20 --compile   # eager fp32, eager bf16, torch.compile bf16
run 150 $B --backbone cnn --flat-adamw --peak-json $R/peak.json --name base-cnn-256-flat --out $R/base-cnn-256-flat.json
log done
