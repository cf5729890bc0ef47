"""Sum Nsight Compute's per-kernel DRAM counters (a `ncu --csv` log) into bytes per profiled window.

    ncu --profile-from-start off --metrics dram__bytes_read.sum,dram__bytes_write.sum --csv \
        --log-file R/ncu.csv python benchmarks/bench_train.py ... --profile-window
    python tools/ncu_dram.py R/ncu.csv --steps 10 --out R/dram.json
"""
import argparse
import csv
import io as _io
import json

from ptejax.util import cli, io

UNITS = {"byte": 1, "kbyte": 1e3, "mbyte": 1e6, "gbyte": 1e9, "tbyte": 1e12}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("csv")
    p.add_argument("--steps", type=cli.int_at_least(1), default=1, help="optimiser steps in the profiled window")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    text = open(args.csv).read()
    start = text.find('"ID"')
    if start < 0:
        raise ValueError(f"{args.csv}: no ncu CSV header (\"ID\", ...) found")
    totals, kernels = {}, set()
    for row in csv.DictReader(_io.StringIO(text[start:])):
        name, unit = row["Metric Name"], row["Metric Unit"].lower()
        if unit not in UNITS:
            raise ValueError(f"{args.csv}: metric {name} in unit {unit!r}; expected one of {sorted(UNITS)}")
        totals[name] = totals.get(name, 0.0) + float(row["Metric Value"].replace(",", "")) * UNITS[unit]
        kernels.add(row["ID"])
    res = {"kernels": len(kernels), "steps": args.steps, **{f"{k}_per_step": v / args.steps for k, v in totals.items()},
           "dram_gb_per_step": sum(totals.values()) / args.steps / 1e9}
    print(json.dumps(res, indent=1))
    if args.out:
        io.write_json(args.out, res)


if __name__ == "__main__":
    cli.run(main)
